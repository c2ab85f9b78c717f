"""Framing and the client's error handling, against socket pairs and a scripted fake server
(no rally binary needed)."""

from __future__ import annotations

import socket
import struct
import threading

import pytest

from rally_gym import framing
from rally_gym import game_pb2 as pb
from rally_gym.client import GameClient
from rally_gym.errors import GameConnectionError, GameError, GameTimeout, ProtocolError


@pytest.fixture
def pair():
    a, b = socket.socketpair()
    a.settimeout(5)
    b.settimeout(5)
    yield a, b
    a.close()
    b.close()


def test_the_documented_hello_frame():
    hello = pb.ClientMessage(hello=pb.Hello(protocol_version=1, seed=7))
    assert framing.encode(hello) == bytes.fromhex("00000006 0a04 0801 3007")


def test_round_trip_and_clean_eof(pair):
    a, b = pair
    message = pb.ClientMessage(step=pb.Step(action_class=14, repeat=4))
    framing.send(a, message)
    framing.send(a, pb.ClientMessage(close=pb.Close()))
    a.shutdown(socket.SHUT_WR)
    assert framing.recv(b, pb.ClientMessage, framing.MAX_CLIENT_FRAME) == message
    assert framing.recv(b, pb.ClientMessage, framing.MAX_CLIENT_FRAME).WhichOneof("body") == "close"
    assert framing.recv(b, pb.ClientMessage, framing.MAX_CLIENT_FRAME) is None


def test_over_limit_prefix_is_refused_before_the_body(pair):
    a, b = pair
    # Only the prefix is sent: reading the body would block until the timeout.
    a.sendall(struct.pack(">I", framing.MAX_CLIENT_FRAME + 1))
    b.settimeout(30)
    with pytest.raises(ProtocolError, match=r"65537 bytes is over the limit of 65536"):
        framing.recv(b, pb.ClientMessage, framing.MAX_CLIENT_FRAME)
    # An HTTP request read as a prefix: about 1.2 GB.
    a.sendall(b"GET / HTTP/1.1\r\n")
    with pytest.raises(ProtocolError, match="over the limit"):
        framing.recv(b, pb.ServerMessage, framing.MAX_SERVER_FRAME)


def test_exactly_the_limit_is_accepted(pair):
    a, b = pair
    body = pb.ClientMessage(hello=pb.Hello(stage="x" * 100)).SerializeToString()
    a.sendall(struct.pack(">I", len(body)) + body)
    assert framing.recv(b, pb.ClientMessage, len(body)).hello.stage == "x" * 100


def test_eof_mid_frame(pair):
    a, b = pair
    a.sendall(struct.pack(">I", 10) + b"abc")
    a.shutdown(socket.SHUT_WR)
    with pytest.raises(ProtocolError, match=r"3 of 10 bytes"):
        framing.recv(b, pb.ClientMessage, framing.MAX_CLIENT_FRAME)


def test_eof_mid_prefix(pair):
    a, b = pair
    a.sendall(b"\x00\x00")
    a.shutdown(socket.SHUT_WR)
    with pytest.raises(ProtocolError, match="length prefix: 2 of 4 bytes"):
        framing.recv(b, pb.ClientMessage, framing.MAX_CLIENT_FRAME)


def test_bad_bytes(pair):
    a, b = pair
    a.sendall(struct.pack(">I", 3) + b"\xff\xff\xff")
    with pytest.raises(ProtocolError, match="does not decode"):
        framing.recv(b, pb.ClientMessage, framing.MAX_CLIENT_FRAME)


def test_send_refuses_over_its_limit(pair):
    a, _ = pair
    big = pb.ClientMessage(hello=pb.Hello(stage="x" * framing.MAX_CLIENT_FRAME))
    with pytest.raises(ProtocolError, match="over the limit"):
        framing.send(a, big, max_len=framing.MAX_CLIENT_FRAME)


class FakeServer:
    """Accepts one connection, reads the Hello, then runs `script(conn)`."""

    def __init__(self, script):
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.address = "127.0.0.1:%d" % self.listener.getsockname()[1]
        self.script = script
        self.nodelay = None
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        conn, _ = self.listener.accept()
        with conn:
            conn.settimeout(5)
            hello = framing.recv(conn, pb.ClientMessage, framing.MAX_CLIENT_FRAME)
            assert hello.WhichOneof("body") == "hello"
            self.script(conn)

    def close(self):
        self.thread.join(5)
        self.listener.close()


def welcome(width=16, height=16):
    return pb.ServerMessage(
        welcome=pb.Welcome(
            protocol_version=1, stage="fake", image_format=pb.IMAGE_FORMAT_RGB8,
            image_width=width, image_height=height, frame_rate_hz=30, action_classes=32,
        )
    )


def test_server_error_raises_game_error_with_code_and_message():
    def script(conn):
        framing.send(conn, pb.ServerMessage(error=pb.Error(code=pb.ERROR_CODE_UNKNOWN_STAGE, message="no stage 'moon'")))

    server = FakeServer(script)
    with pytest.raises(GameError) as err:
        GameClient(server.address, stage="moon")
    server.close()
    assert err.value.code == "ERROR_CODE_UNKNOWN_STAGE"
    assert err.value.message == "no stage 'moon'"
    assert server.address in str(err.value) and not err.value.retryable


def test_unknown_error_code_reads_as_internal():
    def script(conn):
        framing.send(conn, pb.ServerMessage(error=pb.Error(code=99, message="new")))

    server = FakeServer(script)
    with pytest.raises(GameError) as err:
        GameClient(server.address)
    server.close()
    assert err.value.code == "ERROR_CODE_INTERNAL"


def test_over_limit_answer_is_a_protocol_error():
    def script(conn):
        conn.sendall(struct.pack(">I", framing.MAX_SERVER_FRAME + 1))

    server = FakeServer(script)
    with pytest.raises(ProtocolError, match="over the limit"):
        GameClient(server.address)
    server.close()


def test_wrong_image_size_and_missing_frames_are_protocol_errors():
    def script(conn):
        framing.send(conn, welcome())
        framing.recv(conn, pb.ClientMessage, framing.MAX_CLIENT_FRAME)  # Reset
        framing.send(conn, pb.ServerMessage(observation=pb.Observation(image=b"\0" * 10)))

    server = FakeServer(script)
    client = GameClient(server.address)
    with pytest.raises(ProtocolError, match="image of 10 bytes, not 768"):
        client.reset()
    server.close()

    def old_server(conn):
        framing.send(conn, welcome())
        for _ in range(3):
            framing.recv(conn, pb.ClientMessage, framing.MAX_CLIENT_FRAME)
            framing.send(conn, pb.ServerMessage(observation=pb.Observation(image=b"\0" * 768)))

    server = FakeServer(old_server)
    client = GameClient(server.address)
    client.reset()
    # A server from before Step.repeat: its one frame is the telemetry.
    assert len(client.step(3).frames) == 1
    with pytest.raises(ProtocolError, match="without `frames`"):
        client.step(3, repeat=4)
    server.close()


def test_close_without_answer_and_timeouts_name_the_address():
    def closes(conn):
        pass

    server = FakeServer(closes)
    with pytest.raises(GameConnectionError, match="closed the connection"):
        GameClient(server.address)
    server.close()

    done = threading.Event()

    def silent(conn):
        done.wait(5)

    server = FakeServer(silent)
    with pytest.raises(GameTimeout, match=r"no answer from the game server at 127\.0\.0\.1:\d+ within 0\.3 s"):
        GameClient(server.address, timeout=0.3)
    done.set()
    server.close()


def test_nothing_listening_names_the_address():
    port = socket.create_server(("127.0.0.1", 0))
    address = "127.0.0.1:%d" % port.getsockname()[1]
    port.close()
    with pytest.raises(GameConnectionError, match=f"cannot connect to the game server at {address}"):
        GameClient(address)
