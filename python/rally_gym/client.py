"""A blocking rally.game.v1 client: one TCP connection, one game session.

    with GameClient("127.0.0.1:7001", stage="coast", seed=7) as game:
        obs = game.reset()
        while not obs.done:
            obs = game.step(14, repeat=4)      # a control class, held for 4 frames

Every answer is the generated `game_pb2.Observation`; a Step's answer always has `frames`
filled (a server from before `Step.repeat` sends none: its one frame is then copied there).
See docs/game-bridge-protocol.md for the protocol.
"""

from __future__ import annotations

import math
import operator
import socket
import time
from typing import Optional, Sequence, Tuple, Union

from . import framing
from . import game_pb2 as pb
from .errors import GameConnectionError, GameError, GameTimeout, ProtocolError, RallyError

PROTOCOL_VERSION = 1
# A rally server's cap on Step.repeat (rally_game_bridge::MAX_STEP_REPEAT).
MAX_STEP_REPEAT = 64

RESPAWN = {
    "start": pb.RESPAWN_STRATEGY_START,
    "random-checkpoint": pb.RESPAWN_STRATEGY_RANDOM_CHECKPOINT,
}
RESET_KINDS = {
    "default": pb.RESET_KIND_DEFAULT,
    "start": pb.RESET_KIND_START,
    "random-checkpoint": pb.RESET_KIND_RANDOM_CHECKPOINT,
    "checkpoint": pb.RESET_KIND_CHECKPOINT,
}

Address = Union[str, Tuple[str, int]]
Action = Union[int, Sequence[float], "pb.Controls"]


def parse_address(address: Address) -> Tuple[str, int]:
    """("host", port) from "host:port", "[v6]:port" or a (host, port) pair."""
    if isinstance(address, tuple):
        host, port = address
        return str(host), int(port)
    text = str(address).strip()
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"game address {text!r} is not HOST:PORT (e.g. 127.0.0.1:7001)")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    return host, int(port)


def format_address(address: Address) -> str:
    host, port = parse_address(address)
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def error_code_name(code: int) -> str:
    """The ErrorCode's name; a code this client does not know reads as INTERNAL (the docs'
    rule for unknown codes)."""
    try:
        return pb.ErrorCode.Name(code)
    except ValueError:
        return "ERROR_CODE_INTERNAL"


class GameClient:
    """One game session over TCP: the Hello is sent and the Welcome read on construction.

    `stage`: "" for the server's default, a built-in name, or "generated:SEED[:THEME]";
    `width`/`height`: image size (0: the server's default, 84); `respawn`: "start" or
    "random-checkpoint" (what `reset()` does by default); `seed`: seeds the session;
    `timeout`: seconds for the connect and for every read and write (a timeout makes the
    connection unusable); `retry_s`: keep trying to connect this long while the server
    refuses the connection or answers busy or shutting down (0: one try)."""

    def __init__(
        self,
        address: Address,
        *,
        stage: str = "",
        width: int = 0,
        height: int = 0,
        respawn: str = "start",
        seed: int = 0,
        client_name: str = "rally-gym",
        timeout: float = 30.0,
        retry_s: float = 0.0,
    ):
        self.address = format_address(address)
        self._host, self._port = parse_address(address)
        if respawn not in RESPAWN:
            raise ValueError(f"respawn {respawn!r}: expected one of {', '.join(RESPAWN)}")
        if not 0 <= int(seed) < 2**64:
            raise ValueError(f"seed {seed} is not in 0..2^64-1")
        self.timeout = timeout
        self._sock: Optional[socket.socket] = None
        self._broken: Optional[str] = None
        self.welcome: pb.Welcome
        hello = pb.Hello(
            protocol_version=PROTOCOL_VERSION,
            stage=stage or "",
            image_width=int(width),
            image_height=int(height),
            respawn=RESPAWN[respawn],
            seed=int(seed),
            client_name=client_name,
        )
        deadline = time.monotonic() + max(0.0, retry_s)
        wait = 0.05
        while True:
            try:
                self._connect()
                self.welcome = self._hello(hello)
                return
            except (GameError, GameConnectionError) as err:
                self._drop()
                retry = isinstance(err, GameConnectionError) or err.retryable
                if not retry or time.monotonic() + wait > deadline:
                    raise
                time.sleep(wait)
                wait = min(wait * 2, 2.0)

    # --- the session ---------------------------------------------------------------------

    def reset(self, kind: str = "default", checkpoint: int = 0) -> pb.Observation:
        """Starts a new run (also mid-run): kind "default" (the Hello's respawn), "start",
        "random-checkpoint" or "checkpoint" (at index `checkpoint` of the Welcome's list)."""
        if kind not in RESET_KINDS:
            raise ValueError(f"reset kind {kind!r}: expected one of {', '.join(RESET_KINDS)}")
        message = pb.ClientMessage(reset=pb.Reset(kind=RESET_KINDS[kind], checkpoint=int(checkpoint)))
        return self._observation(self._request(message), repeat=0)

    def step(self, action: Action, repeat: int = 1) -> pb.Observation:
        """Holds `action` for `repeat` frames (1..64): an int is a control class (0..31), four
        numbers or a game_pb2.Controls are continuous controls (steering, gas, brake,
        hand_brake). The answer's `frames` holds the telemetry of every frame run."""
        repeat = int(repeat)
        if not 1 <= repeat <= MAX_STEP_REPEAT:
            raise ValueError(f"repeat {repeat} is not in 1..{MAX_STEP_REPEAT}")
        step = pb.Step(repeat=repeat if repeat > 1 else 0)
        if isinstance(action, pb.Controls):
            step.controls.CopyFrom(action)
        else:
            try:
                values = [float(v) for v in action]
            except TypeError:
                values = None
            if values is None:
                index = operator.index(action)
                if index < 0:
                    raise ValueError(f"action class {index} is negative")
                step.action_class = index
            else:
                if len(values) != 4:
                    raise ValueError(
                        "controls need 4 values (steering, gas, brake, hand_brake), "
                        f"got {len(values)}"
                    )
                if not all(math.isfinite(v) for v in values):
                    raise ValueError(f"controls {values} are not all finite")
                step.controls.CopyFrom(
                    pb.Controls(
                        steering=values[0], gas=values[1], brake=values[2], hand_brake=values[3]
                    )
                )
        return self._observation(self._request(pb.ClientMessage(step=step)), repeat=repeat)

    def close(self) -> None:
        """Sends Close (when the connection is still good) and closes the socket."""
        if self._sock is None:
            return
        if self._broken is None:
            try:
                framing.send(self._sock, pb.ClientMessage(close=pb.Close()))
            except OSError:
                pass
        self._drop()

    @property
    def closed(self) -> bool:
        return self._sock is None

    def __enter__(self) -> "GameClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self._drop()
        except Exception:
            pass

    # --- the wire ------------------------------------------------------------------------

    def _connect(self) -> None:
        try:
            sock = socket.create_connection((self._host, self._port), timeout=self.timeout)
        except socket.timeout as err:
            raise GameTimeout(
                f"no connection to the game server at {self.address} within {self.timeout} s"
            ) from err
        except OSError as err:
            raise GameConnectionError(
                f"cannot connect to the game server at {self.address}: {err.strerror or err}"
            ) from err
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(self.timeout)
        self._sock = sock
        self._broken = None

    def _drop(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.close()
            except OSError:
                pass

    def _hello(self, hello: "pb.Hello") -> "pb.Welcome":
        answer = self._request(pb.ClientMessage(hello=hello))
        if answer.WhichOneof("body") != "welcome":
            self._fail(f"the server answered a Hello with {answer.WhichOneof('body')}, not a Welcome")
        welcome = answer.welcome
        if welcome.protocol_version != PROTOCOL_VERSION:
            self._fail(
                f"the server speaks rally.game protocol version {welcome.protocol_version}, "
                f"this client {PROTOCOL_VERSION}"
            )
        if welcome.image_format not in (pb.IMAGE_FORMAT_RGB8, pb.IMAGE_FORMAT_UNSPECIFIED):
            self._fail(f"unsupported image format {welcome.image_format}")
        return welcome

    def _fail(self, why: str):
        self._broken = why
        self._drop()
        raise ProtocolError(f"game server at {self.address}: {why}")

    def _request(self, message: "pb.ClientMessage") -> "pb.ServerMessage":
        """Sends one request and reads its one answer; an Error answer raises GameError."""
        if self._sock is None:
            raise GameConnectionError(
                f"the connection to {self.address} is closed"
                + (f" ({self._broken})" if self._broken else "")
            )
        if self._broken is not None:
            raise GameConnectionError(f"the connection to {self.address} is broken: {self._broken}")
        sock = self._sock
        try:
            framing.send(sock, message, max_len=framing.MAX_CLIENT_FRAME)
        except socket.timeout as err:
            self._broken = "a send timed out"
            raise GameTimeout(
                f"sending to the game server at {self.address} timed out after {self.timeout} s"
            ) from err
        except OSError as err:
            # The server may have sent an Error and closed: read it if it is there.
            answer = self._read(sock, quick=True)
            if answer is not None and answer.WhichOneof("body") == "error":
                self._raise_error(answer.error)
            self._broken = f"send failed: {err}"
            self._drop()
            raise GameConnectionError(
                f"the connection to the game server at {self.address} failed: {err}"
            ) from err
        answer = self._read(sock)
        if answer is None:
            self._broken = "the server closed the connection"
            self._drop()
            raise GameConnectionError(
                f"the game server at {self.address} closed the connection without an answer"
            )
        body = answer.WhichOneof("body")
        if body == "error":
            self._raise_error(answer.error)
        if body is None:
            self._fail("a ServerMessage with no body (a message type this client does not know?)")
        return answer

    def _read(self, sock: socket.socket, quick: bool = False) -> Optional["pb.ServerMessage"]:
        try:
            if quick:
                sock.settimeout(min(self.timeout, 0.5))
            return framing.recv(sock, pb.ServerMessage, framing.MAX_SERVER_FRAME)
        except socket.timeout as err:
            if quick:
                return None
            self._broken = "a read timed out"
            raise GameTimeout(
                f"no answer from the game server at {self.address} within {self.timeout} s"
            ) from err
        except ProtocolError as err:
            self._broken = str(err)
            self._drop()
            raise ProtocolError(f"game server at {self.address}: {err}") from err
        except OSError as err:
            if quick:
                return None
            self._broken = f"read failed: {err}"
            self._drop()
            raise GameConnectionError(
                f"the connection to the game server at {self.address} failed: {err}"
            ) from err

    def _raise_error(self, error: "pb.Error"):
        self._broken = "the server sent an Error"
        self._drop()
        raise GameError(error_code_name(error.code), error.message, self.address)

    def _observation(self, answer: "pb.ServerMessage", repeat: int) -> "pb.Observation":
        if answer.WhichOneof("body") != "observation":
            self._fail(f"expected an Observation, got a {answer.WhichOneof('body')}")
        obs = answer.observation
        expected = self.welcome.image_width * self.welcome.image_height * 3
        if len(obs.image) != expected:
            self._fail(
                f"an image of {len(obs.image)} bytes, not {expected} "
                f"({self.welcome.image_width} x {self.welcome.image_height} RGB8)"
            )
        if repeat >= 1 and len(obs.frames) == 0:
            if repeat > 1:
                self._fail(
                    f"a Step of repeat {repeat} was answered without `frames` (a server from "
                    "before Step.repeat runs one frame per Step): use repeat 1 with it"
                )
            obs.frames.add().CopyFrom(obs.telemetry)
        return obs


__all__ = ["GameClient", "MAX_STEP_REPEAT", "parse_address", "format_address", "RallyError"]
