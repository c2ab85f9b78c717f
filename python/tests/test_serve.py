"""Tests of rally_gym.serve (a Gymnasium env over rally.game.v1), rally_gym.tiny and
rally_gym.controls. Each server runs on a thread of this process (one test runs the CLI in a
subprocess) and listens on a free loopback port."""

from __future__ import annotations

import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rally_gym import framing
from rally_gym import game_pb2 as pb
from rally_gym import serve, tiny
from rally_gym.controls import ACTION_CLASSES, NUM_CLASSES, Controls, check_controls, controls_of, nearest_class

REPO = Path(__file__).resolve().parents[2]
TINY = tiny.ENV_ID
GAME_OVER = getattr(pb, "END_REASON_GAME_OVER", 6)


# --- controls --------------------------------------------------------------------------------


def _rust_floats(source: str, name: str) -> list[float]:
    match = re.search(rf"let {name} = \[([^\]]*)\];", source)
    assert match, f"controls/src/lib.rs no longer has `let {name} = [...]`"
    return [float(v) for v in match.group(1).split(",") if v.strip()]


def rust_control_table() -> list[tuple[float, float, float, float]]:
    """The table as controls/src/lib.rs builds it, read from the source's literals."""
    source = (REPO / "controls" / "src" / "lib.rs").read_text()
    steering, gas = _rust_floats(source, "steering"), _rust_floats(source, "gas")
    hand = _rust_floats(source, "hand_brake_steering")
    # The construction this reading assumes: steering-major, then hand brake, then brake.
    assert "classes[i] = Controls::new(steering[i / 3], gas[i % 3], 0.0, 0.0);" in source
    assert "classes[27 + j] = Controls::new(hand_brake_steering[j], 0.0, 0.0, 1.0);" in source
    last = re.search(r"classes\[31\] = Controls::new\(([^)]*)\);", source)
    assert last, "controls/src/lib.rs no longer sets classes[31]"
    table = [(s, g, 0.0, 0.0) for s in steering for g in gas]
    table += [(s, 0.0, 0.0, 1.0) for s in hand]
    table.append(tuple(float(v) for v in last.group(1).split(",")))
    return table


@pytest.mark.skipif(not (REPO / "controls" / "src" / "lib.rs").exists(), reason="not in the rally repository")
def test_action_classes_match_the_rust_table():
    assert NUM_CLASSES == 32
    assert [tuple(c) for c in ACTION_CLASSES] == rust_control_table()


def test_controls_of_checks_the_index():
    assert controls_of(0) == Controls(-1.0, 0.0, 0.0, 0.0)
    assert controls_of(14) == Controls(0.0, 1.0, 0.0, 0.0)
    assert controls_of(31) == Controls(0.0, 0.0, 1.0, 0.0)
    for bad in (-1, 32, 1.5, "x"):
        with pytest.raises(ValueError):
            controls_of(bad)
    with pytest.raises(ValueError, match="steering = 2"):
        check_controls((2.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="gas = nan"):
        check_controls((0.0, math.nan, 0.0, 0.0))
    assert nearest_class((0.1, 0.9, 0.0, 0.0)) == 14


# --- the tiny env ----------------------------------------------------------------------------


def test_tiny_passes_check_env():
    env = gym.make(TINY)
    check_env(env.unwrapped)
    env.close()


def test_tiny_rewards_going_to_the_target():
    """A greedy policy reaches the target in under 16 steps with a return over 1; standing
    still is truncated at 100 steps with a negative return."""
    env = gym.make(TINY)
    obs, info = env.reset(seed=5)
    total, steps, terminated = 0.0, 0, False
    while not terminated:
        offset = info["rally_telemetry"]["lateral_offset_m"]  # positive = player left of it
        obs, reward, terminated, truncated, info = env.step(np.array([np.sign(offset)], np.float32))
        total, steps = total + reward, steps + 1
        assert not truncated
    assert steps < 16 and total > 1.0
    env.reset(seed=5)
    total, truncated, steps = 0.0, False, 0
    while not truncated:
        _, reward, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        total, steps = total + reward, steps + 1
        assert not terminated
    assert steps == tiny.MAX_STEPS and total < 0
    env.close()


# --- action mapping and images ---------------------------------------------------------------


def test_box_mapping_for_car_racing_layout():
    mapper = serve.ActionMapper(gym.spaces.Box(np.array([-1, 0, 0], np.float32), 1.0, (3,), np.float32))
    # rally's positive steering is left; CarRacing's positive steer is right.
    assert mapper.for_class(0).tolist() == [1.0, 0.0, 0.0]  # full right, no gas
    assert mapper.for_class(26).tolist() == [-1.0, 1.0, 0.0]  # full left, full gas
    assert mapper.for_class(31).tolist() == [0.0, 0.0, 1.0]  # brake
    assert mapper.for_class(27).tolist() == [1.0, 0.0, 1.0]  # hand brake brakes
    np.testing.assert_allclose(mapper.for_controls(Controls(0.25, 0.5, 0.0, 0.0)), [-0.25, 0.5, 0.0])


def test_box_mapping_scales_to_the_bounds_and_discrete_falls_back_to_mod_n():
    mapper = serve.ActionMapper(gym.spaces.Box(-2.0, 2.0, (2,), np.float32))
    np.testing.assert_allclose(mapper.for_class(26), [-2.0, 2.0])  # steer left 1, gas 1
    discrete = serve.ActionMapper(gym.spaces.Discrete(5))
    assert [int(discrete.for_class(i)) for i in (0, 4, 5, 31)] == [0, 4, 0, 1]
    table = serve.ActionMapper(gym.spaces.Discrete(3), table=[i % 3 for i in range(32)])
    assert int(table.for_controls(Controls(0.0, 1.0, 0.0, 0.0))) == 14 % 3
    with pytest.raises(ValueError, match="32"):
        serve.ActionMapper(gym.spaces.Discrete(3), table=[0, 1])
    with pytest.raises(ValueError, match="action-table"):
        serve.ActionMapper(gym.spaces.Box(-1.0, 1.0, (6,), np.float32))


def test_images_are_resized_by_nearest_neighbour():
    image = np.arange(4 * 4 * 3, dtype=np.uint8).reshape(4, 4, 3)
    big = serve.resize_nearest(image, 8, 8)
    assert big.shape == (8, 8, 3) and (big[::2, ::2] == image).all() and (big[1::2, 1::2] == image).all()
    assert serve.resize_nearest(big, 4, 4).tolist() == image.tolist()
    grey = serve.to_rgb8(np.full((2, 3), 0.5, np.float32))
    assert grey.shape == (2, 3, 3) and grey.dtype == np.uint8 and int(grey[0, 0, 0]) == 127


# --- a server on a thread --------------------------------------------------------------------


@pytest.fixture
def server():
    game = serve.ServedGame.from_id(TINY)
    running = serve.GameServer(game, "127.0.0.1", 0, max_connections=2, idle_timeout_s=5.0).start()
    yield running
    running.stop()


def connect(server) -> socket.socket:
    sock = socket.create_connection(server.address, timeout=5)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def request(sock, **body) -> pb.ServerMessage:
    framing.send(sock, pb.ClientMessage(**body))
    answer = framing.recv(sock, pb.ServerMessage, framing.MAX_SERVER_FRAME)
    assert answer is not None, "the server closed the connection without an answer"
    return answer


def hello(**fields) -> pb.Hello:
    fields.setdefault("protocol_version", 1)
    fields.setdefault("image_width", 16)
    fields.setdefault("image_height", 16)
    return pb.Hello(**fields)


def expect_error(sock, code: str) -> str:
    """Reads the final Error, checks its code and that the server then closes; its message."""
    answer = framing.recv(sock, pb.ServerMessage, framing.MAX_SERVER_FRAME)
    assert answer is not None and answer.WhichOneof("body") == "error", answer
    assert pb.ErrorCode.Name(answer.error.code) == code, answer.error.message
    assert framing.recv(sock, pb.ServerMessage, framing.MAX_SERVER_FRAME) is None
    return answer.error.message


def started(server, seed=1, **fields) -> socket.socket:
    sock = connect(server)
    assert request(sock, hello=hello(seed=seed, **fields)).WhichOneof("body") == "welcome"
    assert request(sock, reset=pb.Reset()).observation.frame == 0
    return sock


def greedy_class(observation: pb.Observation) -> int:
    """Steers toward the target: class 26 (full left) or 2 (full right), full gas."""
    return 26 if observation.telemetry.lateral_offset_m < 0 else 2


def test_a_session_with_the_package_client(server):
    from rally_gym.client import GameClient

    with GameClient(server.address, width=16, height=16, seed=3) as game:
        welcome = game.welcome
        assert welcome.stage == TINY and list(welcome.checkpoints_m) == [0.0]
        assert (welcome.image_width, welcome.image_height, welcome.action_classes) == (16, 16, 32)
        assert welcome.frame_rate_hz == 30
        first = game.reset()
        assert first.frame == 0 and len(first.image) == 16 * 16 * 3 and not first.done
        assert first.HasField("reward") and first.reward == 0.0
        stepped = game.step(13, repeat=4)  # straight ahead: no progress, 4 step penalties
        assert stepped.frame == 4 and len(stepped.frames) == 4 and not stepped.done
        assert stepped.reward == pytest.approx(-4 * tiny.STEP_PENALTY)
        assert [round(f.time_s * 30) for f in stepped.frames] == [1, 2, 3, 4]
        total = 0.0
        while not stepped.done:
            stepped = game.step(greedy_class(stepped), repeat=2)
            total += stepped.reward
        assert stepped.end_reason == GAME_OVER and total > 1.0
        with pytest.raises(Exception, match="UNEXPECTED_MESSAGE"):
            game.step(13)


def test_time_limit_ends_the_run_with_truncation(server):
    sock = started(server)
    first = request(sock, step=pb.Step(action_class=13, repeat=64)).observation
    assert first.frame == 64 and len(first.frames) == 64 and not first.done
    last = request(sock, step=pb.Step(action_class=13, repeat=64)).observation
    assert last.frame == 100 and len(last.frames) == 36
    assert last.done and last.end_reason == pb.END_REASON_TIME_LIMIT
    again = request(sock, reset=pb.Reset(kind=pb.RESET_KIND_START)).observation
    assert again.frame == 0 and not again.done
    sock.close()


def test_repeat_gives_the_frames_of_single_steps(server):
    one, many = started(server, seed=9), started(server, seed=9)
    single = [request(one, step=pb.Step(action_class=6)).observation for _ in range(5)]
    repeated = request(many, step=pb.Step(action_class=6, repeat=5)).observation
    assert repeated.image == single[-1].image
    assert repeated.reward == pytest.approx(sum(o.reward for o in single), abs=1e-5)
    assert list(repeated.frames) == [o.telemetry for o in single]
    one.close()
    many.close()


def test_images_take_the_hellos_size(server):
    for (width, height), expected in (((0, 0), (84, 84)), ((32, 20), (32, 20))):
        sock = connect(server)
        welcome = request(sock, hello=hello(image_width=width, image_height=height)).welcome
        assert (welcome.image_width, welcome.image_height) == expected
        image = request(sock, reset=pb.Reset()).observation.image
        assert len(image) == expected[0] * expected[1] * 3
        sock.close()


@pytest.mark.parametrize(
    "messages, code",
    [
        ([{"reset": pb.Reset()}], "ERROR_CODE_UNEXPECTED_MESSAGE"),
        ([{"hello": hello()}, {"step": pb.Step(action_class=1)}], "ERROR_CODE_UNEXPECTED_MESSAGE"),
        ([{"hello": hello()}, {"hello": hello()}], "ERROR_CODE_UNEXPECTED_MESSAGE"),
        ([{"hello": hello()}, {"reset": pb.Reset()}, {"step": pb.Step(action_class=40)}], "ERROR_CODE_INVALID_CONTROL"),
        ([{"hello": hello()}, {"reset": pb.Reset()}, {"step": pb.Step(controls=pb.Controls(steering=2.0))}], "ERROR_CODE_INVALID_CONTROL"),
        ([{"hello": hello()}, {"reset": pb.Reset()}, {"step": pb.Step(controls=pb.Controls(gas=math.nan))}], "ERROR_CODE_INVALID_CONTROL"),
        ([{"hello": hello()}, {"reset": pb.Reset()}, {"step": pb.Step(repeat=2)}], "ERROR_CODE_INVALID_CONTROL"),
        ([{"hello": hello()}, {"reset": pb.Reset()}, {"step": pb.Step(action_class=1, repeat=65)}], "ERROR_CODE_INVALID_REPEAT"),
        ([{"hello": hello(protocol_version=2)}], "ERROR_CODE_UNSUPPORTED_VERSION"),
        ([{"hello": hello(stage="coast")}], "ERROR_CODE_UNKNOWN_STAGE"),
        ([{"hello": hello(image_width=8)}], "ERROR_CODE_INVALID_ARGUMENT"),
        ([{"hello": hello()}, {"reset": pb.Reset(kind=pb.RESET_KIND_CHECKPOINT, checkpoint=1)}], "ERROR_CODE_INVALID_ARGUMENT"),
    ],
)
def test_protocol_errors_are_final(server, messages, code):
    sock = connect(server)
    for body in messages[:-1]:
        assert request(sock, **body).WhichOneof("body") in ("welcome", "observation")
    framing.send(sock, pb.ClientMessage(**messages[-1]))
    message = expect_error(sock, code)
    assert message  # says what was wrong
    sock.close()
    # The server keeps serving others.
    started(server).close()


def test_a_step_after_done_is_unexpected(server):
    sock = started(server)
    assert request(sock, step=pb.Step(action_class=13, repeat=64)).observation.frame == 64
    assert request(sock, step=pb.Step(action_class=13, repeat=64)).observation.done
    framing.send(sock, pb.ClientMessage(step=pb.Step(action_class=13)))
    assert "done" in expect_error(sock, "ERROR_CODE_UNEXPECTED_MESSAGE")


def test_an_over_limit_prefix_is_refused_without_reading_the_body(server):
    sock = connect(server)
    sock.sendall((framing.MAX_CLIENT_FRAME + 1).to_bytes(4, "big"))  # and no body at all
    assert "65537" in expect_error(sock, "ERROR_CODE_FRAME_TOO_LARGE")
    http = connect(server)
    http.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
    expect_error(http, "ERROR_CODE_FRAME_TOO_LARGE")


@pytest.mark.parametrize("raw", [b"\x00\x00\x00\x00", b"\x00\x00\x00\x03\xff\xff\xff", b"\x00\x00\x00\x02\x2a\x00"])
def test_bad_bodies_are_malformed(server, raw):
    sock = connect(server)
    sock.sendall(raw)
    expect_error(sock, "ERROR_CODE_MALFORMED")


def test_a_frame_cut_off_by_the_client_is_malformed(server):
    sock = connect(server)
    sock.sendall(b"\x00\x00\x00\x10\x0a")
    sock.shutdown(socket.SHUT_WR)
    assert "middle of a frame" in expect_error(sock, "ERROR_CODE_MALFORMED")


def test_a_busy_server_says_so_before_any_hello(server):
    first, second = started(server), started(server)
    third = connect(server)
    expect_error(third, "ERROR_CODE_SERVER_BUSY")
    framing.send(first, pb.ClientMessage(close=pb.Close()))
    assert framing.recv(first, pb.ServerMessage, framing.MAX_SERVER_FRAME) is None  # closed, no answer
    deadline = time.monotonic() + 5
    while True:  # the slot frees once the server has seen the Close
        sock = connect(server)
        answer = request(sock, hello=hello())
        if answer.WhichOneof("body") == "welcome":
            break
        assert time.monotonic() < deadline, "the slot of a closed connection was not freed"
        time.sleep(0.05)
    sock.close()
    second.close()


def test_a_silent_client_gets_a_timeout():
    game = serve.ServedGame.from_id(TINY)
    quick = serve.GameServer(game, "127.0.0.1", 0, idle_timeout_s=0.3).start()
    try:
        sock = connect(quick)
        assert request(sock, hello=hello()).WhichOneof("body") == "welcome"
        sock.sendall(b"\x00\x00")  # half a prefix, then nothing
        expect_error(sock, "ERROR_CODE_TIMEOUT")
    finally:
        quick.stop()


def test_stopping_tells_connected_clients():
    game = serve.ServedGame.from_id(TINY)
    stopping = serve.GameServer(game, "127.0.0.1", 0).start()
    idle, running = connect(stopping), started(stopping)
    stopping.stop()
    expect_error(idle, "ERROR_CODE_SHUTTING_DOWN")
    expect_error(running, "ERROR_CODE_SHUTTING_DOWN")


# --- the command line ------------------------------------------------------------------------


def _read_line(stream, timeout: float) -> str:
    ready, _, _ = select.select([stream], [], [], timeout)
    return stream.readline() if ready else ""


def test_the_cli_serves_and_stops_on_sigterm():
    command = [sys.executable, "-m", "rally_gym.serve", "--env", TINY, "--listen", "127.0.0.1:0", "--max-connections", "3"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        line = _read_line(process.stdout, 30)
        match = re.fullmatch(r"listening on (\S+):(\d+)\n", line)
        assert match, f"no 'listening on' line: {line!r}; stderr: {process.stderr.read() if process.poll() is not None else ''}"
        address = (match.group(1), int(match.group(2)))
        sock = socket.create_connection(address, timeout=5)
        assert request(sock, hello=hello()).welcome.stage == TINY
        assert not request(sock, reset=pb.Reset()).observation.done
        process.send_signal(signal.SIGTERM)
        expect_error(sock, "ERROR_CODE_SHUTTING_DOWN")
        assert process.wait(10) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_the_cli_names_a_bad_env():
    result = subprocess.run(
        [sys.executable, "-m", "rally_gym.serve", "--env", "NoSuchGame-v9", "--listen", "127.0.0.1:0"],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2 and "NoSuchGame-v9" in result.stderr and "Traceback" not in result.stderr


# --- CarRacing-v3 (needs gymnasium[box2d]) ---------------------------------------------------


def test_car_racing_is_served():
    pytest.importorskip("Box2D", reason="gymnasium[box2d] is not installed")
    game = serve.ServedGame.from_id("CarRacing-v3", {"continuous": True})
    racing = serve.GameServer(game, "127.0.0.1", 0).start()
    try:
        sock = connect(racing)
        welcome = request(sock, hello=hello(image_width=0, image_height=0, seed=1)).welcome
        assert welcome.stage == "CarRacing-v3" and welcome.frame_rate_hz == 50
        first = request(sock, reset=pb.Reset()).observation
        assert len(first.image) == 84 * 84 * 3
        gas = request(sock, step=pb.Step(action_class=14, repeat=8)).observation  # straight, full gas
        assert gas.frame == 8 and gas.telemetry.speed_mps > 0 and gas.HasField("reward")
        steer = request(sock, step=pb.Step(controls=pb.Controls(steering=0.5, gas=0.2), repeat=4)).observation
        assert steer.frame == 12 and not steer.done
        assert -math.pi <= steer.telemetry.heading_rad <= math.pi
        sock.close()
    finally:
        racing.stop()


def _example(name: str):
    import importlib.util

    path = REPO / "python" / "examples" / f"{name}.py"
    if not path.exists():
        pytest.skip(f"{path} is not here (an installed package)")
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_car_racing_example_maps_discrete_actions():
    example = _example("carracing_serve")
    table = example.discrete_table()
    assert len(table) == 32
    assert table[12] == example.NOTHING and table[13] == table[14] == example.GAS  # straight: no, half, full gas
    assert table[26] == example.STEER_LEFT and table[0] == example.STEER_RIGHT  # rally: + is left
    assert table[27] == table[31] == example.BRAKE
    argv = example.server_argv(["--discrete", "--listen", "127.0.0.1:0", "--max-connections", "2"])
    args = serve.parse_args(argv)
    assert args.env == "CarRacing-v3" and args.env_kwargs == {"continuous": False}
    assert args.action_table == table and args.max_connections == 2
    pytest.importorskip("Box2D", reason="gymnasium[box2d] is not installed")
    mapper = serve.ActionMapper(gym.make("CarRacing-v3", continuous=False).action_space, table)
    assert int(mapper.for_class(26)) == example.STEER_LEFT
