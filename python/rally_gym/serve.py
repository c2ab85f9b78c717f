"""A rally.game.v1 game server for any Gymnasium environment with image observations.

    python -m rally_gym.serve --env CarRacing-v3 --env-kwargs '{"continuous": true}' \\
        --listen 127.0.0.1:7001

Each connection is one session with its own environment instance, on its own thread. The
server follows docs/game-bridge-protocol.md: length-prefixed frames checked against the 64 KiB
limit before the body is read, Hello/Welcome, Reset, Step with `repeat` (at most 64), Close,
one final Error (then FIN and half a second of draining) on anything wrong, an idle timeout, a
connection limit (SERVER_BUSY) and SHUTTING_DOWN to every client on Ctrl-C or SIGTERM.

What the game's side of the protocol becomes (docs/python.md, "Serving a Gymnasium game"):

- Welcome: stage = the env id, one checkpoint at 0, a nominal length, the Hello's image size
  (0 -> 84; frames are resized by nearest neighbour), frame_rate_hz = metadata["render_fps"]
  or 30, 32 control classes.
- Step: the class (or continuous controls) is mapped to the env's action space by
  ActionMapper; `repeat` runs env.step that many times under the same action.
- Observation: the last frame's image; Telemetry with time_s, whatever the env puts in
  info["rally_telemetry"] (a dict of Telemetry field names) and, for Box2D cars such as
  CarRacing's, speed, position and heading; zeros otherwise. `reward` is the env's reward
  summed over the Step's frames (0 for a Reset); terminated -> done with END_REASON_GAME_OVER,
  truncated -> done with END_REASON_TIME_LIMIT.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np

from rally_gym import game_pb2 as pb
from rally_gym import tiny as _tiny  # noqa: F401  (registers rally_gym/Tiny-v0)
from rally_gym.controls import ACTION_CLASSES, NUM_CLASSES, Controls, check_controls, nearest_class

log = logging.getLogger("rally_gym.serve")

PROTOCOL_VERSION = 1
MAX_CLIENT_FRAME = 64 * 1024  # as rally_gym.framing.MAX_CLIENT_FRAME
MAX_STEP_REPEAT = 64
DEFAULT_IMAGE_SIDE = 84
MIN_IMAGE_SIDE = 16
MAX_IMAGE_SIDE = 1024
# A Gymnasium env has no road: length 0 says "unknown", so rally reports no exploration.
UNKNOWN_STAGE_LENGTH_M = 0.0
DEFAULT_FRAME_RATE_HZ = 30.0
DEFAULT_MAX_CONNECTIONS = 16  # as `rally game`
DEFAULT_IDLE_TIMEOUT_S = 60.0
DRAIN_S = 0.5
POLL_S = 0.1
# Busy refusals in progress (each holds a thread for its drain) past which more are just closed.
MAX_REFUSING = 32
# Proto fields added with issue 16; looked up so that an older generated game_pb2 still runs.
END_REASON_GAME_OVER = getattr(pb, "END_REASON_GAME_OVER", 6)
HAS_REWARD_FIELD = "reward" in pb.Observation.DESCRIPTOR.fields_by_name
TELEMETRY_FIELDS = frozenset(pb.Telemetry.DESCRIPTOR.fields_by_name)


class Refusal(Exception):
    """A protocol error to send as the session's one final Error (code: an ErrorCode name)."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class Disconnected(Exception):
    """The client went away (or stopped reading): close without an Error."""


# ---------------------------------------------------------------------------------------------
# Images


def to_rgb8(frame: Any) -> np.ndarray:
    """An env frame as an H x W x 3 uint8 array: grey (H x W or H x W x 1) is repeated, an
    alpha channel dropped, floats in [0, 1] scaled to 0..255; ValueError for anything else."""
    image = np.asarray(frame)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f"a frame of shape {image.shape} is not an image (H x W x 3 expected)")
    image = image[:, :, :3]
    if image.dtype != np.uint8:
        as_float = image.astype(np.float64)
        if as_float.size and np.nanmax(as_float) <= 1.0:
            as_float = as_float * 255.0
        image = np.clip(np.nan_to_num(as_float), 0, 255).astype(np.uint8)
    return image


def resize_nearest(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """`image` (H x W x C) resized to height x width by nearest neighbour (pixel centres)."""
    rows = ((np.arange(height) + 0.5) * image.shape[0] / height).astype(np.intp)
    cols = ((np.arange(width) + 0.5) * image.shape[1] / width).astype(np.intp)
    return image[np.minimum(rows, image.shape[0] - 1)][:, np.minimum(cols, image.shape[1] - 1)]


def _is_image_space(space: gym.Space) -> bool:
    return (
        isinstance(space, gym.spaces.Box)
        and (len(space.shape) == 2 or (len(space.shape) == 3 and space.shape[2] in (1, 3, 4)))
    )


def image_getter(env: gym.Env) -> Callable[[Any], np.ndarray]:
    """How to get an image from this env: the observation itself when it is an image, the
    "image" or "pixels" entry (or first image entry) of a Dict observation, else env.render()
    for an env made with render_mode="rgb_array"; ValueError when none applies."""
    space = env.observation_space
    if _is_image_space(space):
        return lambda obs: obs
    if isinstance(space, gym.spaces.Dict):
        keys = [k for k in ("image", "pixels") if k in space.spaces and _is_image_space(space[k])]
        keys += [k for k, s in space.spaces.items() if _is_image_space(s) and k not in keys]
        if keys:
            key = keys[0]
            return lambda obs: obs[key]
    if getattr(env, "render_mode", None) == "rgb_array":
        return lambda obs: env.render()
    raise ValueError(
        f"the env's observations ({space}) are not images, and it does not render them: make it "
        "with render_mode 'rgb_array' (--env-kwargs '{\"render_mode\": \"rgb_array\"}') to serve "
        "its rendered frames"
    )


# ---------------------------------------------------------------------------------------------
# Actions


class ActionMapper:
    """Maps rally's controls (a class 0..31, or continuous Controls) to an env action.

    - A user table (`table`, 32 entries): class i plays table[i]; continuous controls play the
      entry of their nearest class.
    - Box of 1 to 4 values with finite bounds: the values are, in order, steering to the RIGHT
      (= -rally steering, since rally's positive steering is left), gas, brake, hand brake, each
      scaled linearly from its range ([-1, 1], then [0, 1]) to the Box's bounds. With 3 values
      (CarRacing's [steer, gas, brake]) the hand brake brakes: brake = max(brake, hand_brake).
    - Discrete(n): class i plays action (start + i mod n), a fallback without meaning; give a
      table for a real mapping. Continuous controls play their nearest class.
    """

    def __init__(self, space: gym.Space, table: Sequence[Any] | None = None):
        self.space = space
        self._table = None if table is None else self._check_table(space, table)
        if self._table is None:
            self._describe_default(space)

    @staticmethod
    def _check_table(space: gym.Space, table: Sequence[Any]) -> list[Any]:
        if len(table) != NUM_CLASSES:
            raise ValueError(f"the action table has {len(table)} entries; it needs one per class ({NUM_CLASSES})")
        actions = []
        for i, entry in enumerate(table):
            action = np.asarray(entry, dtype=space.dtype) if isinstance(space, gym.spaces.Box) else entry
            if isinstance(space, gym.spaces.Discrete):
                action = np.int64(entry)
            if not space.contains(action):
                raise ValueError(f"action table entry {i} ({entry!r}) is not in the env's action space {space}")
            actions.append(action)
        return actions

    @staticmethod
    def _describe_default(space: gym.Space) -> None:
        if isinstance(space, gym.spaces.Discrete):
            return
        if isinstance(space, gym.spaces.Box):
            if len(space.shape) != 1 or not 1 <= space.shape[0] <= 4:
                raise ValueError(
                    f"a Box action space of shape {space.shape} has no default mapping (1 to 4 values: "
                    "steer right, gas, brake, hand brake); give --action-table"
                )
            if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
                raise ValueError(f"the Box action space {space} has infinite bounds; give --action-table")
            return
        raise ValueError(f"the action space {space} has no default mapping; give --action-table (32 actions)")

    def for_class(self, index: int) -> Any:
        """The env action for class `index` (0..31, checked by the caller)."""
        if self._table is not None:
            return self._table[index]
        if isinstance(self.space, gym.spaces.Discrete):
            return np.int64(self.space.start + index % self.space.n)
        return self._box_action(ACTION_CLASSES[index])

    def for_controls(self, controls: Controls) -> Any:
        """The env action for continuous controls (already checked to be in range)."""
        if self._table is not None or isinstance(self.space, gym.spaces.Discrete):
            return self.for_class(nearest_class(controls))
        return self._box_action(controls)

    def _box_action(self, c: Controls) -> np.ndarray:
        n = self.space.shape[0]
        brake = max(c.brake, c.hand_brake) if n == 3 else c.brake
        natural = [(-c.steering, -1.0, 1.0), (c.gas, 0.0, 1.0), (brake, 0.0, 1.0), (c.hand_brake, 0.0, 1.0)][:n]
        low = self.space.low.astype(np.float64)
        high = self.space.high.astype(np.float64)
        values = [lo + (v - a) / (b - a) * (hi - lo) for (v, a, b), lo, hi in zip(natural, low, high)]
        return np.clip(np.asarray(values), low, high).astype(self.space.dtype)


# ---------------------------------------------------------------------------------------------
# Telemetry


def _car_telemetry(env: gym.Env) -> dict[str, float]:
    """Speed, position and heading of a Box2D car (env.unwrapped.car.hull, as in CarRacing),
    or nothing when the env has none."""
    hull = getattr(getattr(env.unwrapped, "car", None), "hull", None)
    if hull is None:
        return {}
    try:
        vx, vy = hull.linearVelocity
        x, y = hull.position
        # CarRacing's hull angle 0 points along +y; Telemetry.heading_rad counts from +x.
        return {
            "speed_mps": math.hypot(vx, vy),
            "x_m": float(x),
            "y_m": float(y),
            "heading_rad": math.remainder(float(hull.angle) + math.pi / 2, 2 * math.pi),
        }
    except (AttributeError, TypeError, ValueError):
        return {}


class TelemetryFiller:
    """Builds each frame's Telemetry: time_s from the frame count, the car probe, and the env's
    own info["rally_telemetry"] (which wins); unknown names are logged once and skipped."""

    def __init__(self, frame_rate_hz: float):
        self.frame_rate_hz = frame_rate_hz
        self._warned: set[str] = set()

    def build(self, env: gym.Env, info: Any, frame: int) -> pb.Telemetry:
        values: dict[str, Any] = dict(_car_telemetry(env))
        given = info.get("rally_telemetry") if isinstance(info, dict) else None
        if isinstance(given, dict):
            values.update(given)
        telemetry = pb.Telemetry(time_s=frame / self.frame_rate_hz)
        for name, value in values.items():
            if name not in TELEMETRY_FIELDS or name == "time_s":
                self._warn_once(name, "is not a Telemetry field (or is set by the server)")
                continue
            try:
                setattr(telemetry, name, value)
            except (TypeError, ValueError):
                self._warn_once(name, f"has a value of the wrong type ({value!r})")
        return telemetry

    def _warn_once(self, name: str, why: str) -> None:
        if name not in self._warned:
            self._warned.add(name)
            log.warning("info['rally_telemetry'][%r] %s; skipped", name, why)


# ---------------------------------------------------------------------------------------------
# The game and its sessions


@dataclass
class ServedGame:
    """What the server serves: how to make the env and what every session's Welcome says."""

    env_id: str
    make: Callable[[], gym.Env]
    action_table: Sequence[Any] | None = None
    accept_any_stage: bool = False
    max_image_side: int = MAX_IMAGE_SIDE
    frame_rate_hz: float = DEFAULT_FRAME_RATE_HZ
    stage_length_m: float = UNKNOWN_STAGE_LENGTH_M

    @classmethod
    def from_id(cls, env_id: str, env_kwargs: dict[str, Any] | None = None, **options: Any) -> "ServedGame":
        """A game made by gymnasium.make(env_id, **env_kwargs), checked once at start so that a
        bad id, kwargs or action space fails at once rather than in every session."""
        kwargs = dict(env_kwargs or {})
        game = cls(env_id=env_id, make=lambda: gym.make(env_id, **kwargs), **options)
        game.check()
        return game

    def check(self) -> None:
        """Makes one env and checks its actions and images can be served; sets frame_rate_hz."""
        env = self.make()
        try:
            ActionMapper(env.action_space, self.action_table)
            image_getter(env)
            fps = (env.metadata or {}).get("render_fps")
            if isinstance(fps, (int, float)) and fps > 0:
                self.frame_rate_hz = float(fps)
        finally:
            env.close()


AWAIT_HELLO, AWAIT_RESET, RUNNING, RUN_OVER = "await hello", "await reset", "running", "run over"


class GameSession:
    """One connection's game: answers each ClientMessage with a ServerMessage (None for Close)
    or raises Refusal. Owns its env, made at the Hello."""

    def __init__(self, game: ServedGame, peer: str = "?"):
        self.game = game
        self.peer = peer
        self.state = AWAIT_HELLO
        self.env: gym.Env | None = None
        self.closed = False
        self._seed: int | None = None
        self._width = self._height = DEFAULT_IMAGE_SIDE
        self._frame = 0

    def handle(self, message: pb.ClientMessage) -> pb.ServerMessage | None:
        """The answer to `message`, or None after a Close (the connection then ends)."""
        kind = message.WhichOneof("body")
        if kind is None:
            raise Refusal("ERROR_CODE_MALFORMED", "a ClientMessage with no body set (a message type this server does not know?)")
        if kind == "close":
            self.closed = True
            return None
        if self.state == AWAIT_HELLO and kind != "hello":
            raise Refusal("ERROR_CODE_UNEXPECTED_MESSAGE", f"the first message must be a Hello, not a {kind.capitalize()}")
        if kind == "hello":
            return pb.ServerMessage(welcome=self._hello(message.hello))
        if kind == "reset":
            return pb.ServerMessage(observation=self._reset(message.reset))
        return pb.ServerMessage(observation=self._step(message.step))

    def close(self) -> None:
        """Closes the env (errors only logged)."""
        if self.env is not None:
            try:
                self.env.close()
            except Exception:  # noqa: BLE001 - an env's close must not take the server down
                log.exception("closing the env of %s", self.peer)
            self.env = None

    def _hello(self, hello: pb.Hello) -> pb.Welcome:
        if self.state != AWAIT_HELLO:
            raise Refusal("ERROR_CODE_UNEXPECTED_MESSAGE", "a second Hello on this connection")
        if hello.protocol_version != PROTOCOL_VERSION:
            raise Refusal(
                "ERROR_CODE_UNSUPPORTED_VERSION",
                f"protocol version {hello.protocol_version} is not supported; this server speaks {PROTOCOL_VERSION}",
            )
        self._check_stage(hello.stage)
        self._width = self._image_side(hello.image_width, "image_width")
        self._height = self._image_side(hello.image_height, "image_height")
        if hello.respawn not in pb.RespawnStrategy.values():
            raise Refusal("ERROR_CODE_INVALID_ARGUMENT", f"unknown respawn strategy {hello.respawn}")
        self._seed = hello.seed
        self.env = self._make_env()
        self._mapper = ActionMapper(self.env.action_space, self.game.action_table)
        self._image_of = image_getter(self.env)
        self._telemetry = TelemetryFiller(self.game.frame_rate_hz)
        self.state = AWAIT_RESET
        log.info("%s: session on %s at %dx%d, seed %d (%s)", self.peer, self.game.env_id,
                 self._width, self._height, hello.seed, hello.client_name or "unnamed client")
        return pb.Welcome(
            protocol_version=PROTOCOL_VERSION,
            stage=self.game.env_id,
            stage_length_m=self.game.stage_length_m,
            checkpoints_m=[0.0],
            image_format=pb.IMAGE_FORMAT_RGB8,
            image_width=self._width,
            image_height=self._height,
            frame_rate_hz=self.game.frame_rate_hz,
            action_classes=NUM_CLASSES,
            server_name=f"rally_gym.serve (gymnasium {gym.__version__})",
        )

    def _check_stage(self, stage: str) -> None:
        if stage in ("", self.game.env_id) or self.game.accept_any_stage:
            return
        raise Refusal(
            "ERROR_CODE_UNKNOWN_STAGE",
            f"this server serves only {self.game.env_id!r}, not stage {stage!r}: ask for an empty "
            f"stage or {self.game.env_id!r} (or start the server with --accept-any-stage)",
        )

    def _image_side(self, value: int, name: str) -> int:
        limit = self.game.max_image_side
        if value == 0:
            return min(max(DEFAULT_IMAGE_SIDE, MIN_IMAGE_SIDE), limit)
        if not MIN_IMAGE_SIDE <= value <= limit:
            raise Refusal("ERROR_CODE_INVALID_ARGUMENT", f"{name} {value} is outside this server's range {MIN_IMAGE_SIDE}..={limit}")
        return value

    def _make_env(self) -> gym.Env:
        try:
            return self.game.make()
        except Exception as err:  # noqa: BLE001 - reported to the client as INTERNAL
            log.exception("%s: cannot make %s", self.peer, self.game.env_id)
            raise Refusal("ERROR_CODE_INTERNAL", f"the game {self.game.env_id} failed to start ({type(err).__name__}); the server's log says more") from err

    def _reset(self, reset: pb.Reset) -> pb.Observation:
        if reset.kind not in pb.ResetKind.values():
            raise Refusal("ERROR_CODE_INVALID_ARGUMENT", f"unknown reset kind {reset.kind}")
        if reset.kind == pb.RESET_KIND_CHECKPOINT and reset.checkpoint != 0:
            raise Refusal("ERROR_CODE_INVALID_ARGUMENT", f"checkpoint {reset.checkpoint} does not exist; this stage has 1 (0..=0)")
        seed, self._seed = self._seed, None  # the Hello's seed seeds the first run only
        obs, info = self._call_env("Reset", lambda: self.env.reset(seed=seed))
        self._frame = 0
        self.state = RUNNING
        answer = pb.Observation(
            frame=0,
            image=self._image_bytes(obs),
            telemetry=self._telemetry.build(self.env, info, 0),
            done=False,
            end_reason=pb.END_REASON_NONE,
        )
        if HAS_REWARD_FIELD:
            answer.reward = 0.0
        return answer

    def _step(self, step: pb.Step) -> pb.Observation:
        if self.state == AWAIT_RESET:
            raise Refusal("ERROR_CODE_UNEXPECTED_MESSAGE", "a Step before the first Reset")
        if self.state == RUN_OVER:
            raise Refusal("ERROR_CODE_UNEXPECTED_MESSAGE", "a Step after the run ended (done); send Reset or Close")
        repeat = step.repeat or 1
        if repeat > MAX_STEP_REPEAT:
            raise Refusal("ERROR_CODE_INVALID_REPEAT", f"repeat {repeat} is over this server's cap of {MAX_STEP_REPEAT} frames per Step")
        action = self._action(step)
        total, frames, end_reason = 0.0, [], pb.END_REASON_NONE
        obs = None
        for _ in range(repeat):
            obs, reward, terminated, truncated, info = self._call_env("Step", lambda: self.env.step(action))
            total += float(reward)
            self._frame += 1
            frames.append(self._telemetry.build(self.env, info, self._frame))
            if terminated or truncated:
                end_reason = END_REASON_GAME_OVER if terminated else pb.END_REASON_TIME_LIMIT
                break
        done = end_reason != pb.END_REASON_NONE
        if done:
            self.state = RUN_OVER
        answer = pb.Observation(
            frame=self._frame,
            image=self._image_bytes(obs),
            telemetry=frames[-1],
            done=done,
            end_reason=end_reason,
            frames=frames,
        )
        if HAS_REWARD_FIELD:
            answer.reward = total
        return answer

    def _action(self, step: pb.Step) -> Any:
        control = step.WhichOneof("control")
        if control is None:
            raise Refusal("ERROR_CODE_INVALID_CONTROL", "a Step with neither action_class nor controls")
        if control == "action_class":
            if step.action_class >= NUM_CLASSES:
                raise Refusal("ERROR_CODE_INVALID_CONTROL", f"action_class {step.action_class} is out of range; this server has {NUM_CLASSES} classes (0..={NUM_CLASSES - 1})")
            return self._mapper.for_class(step.action_class)
        c = step.controls
        try:
            controls = check_controls((c.steering, c.gas, c.brake, c.hand_brake))
        except ValueError as err:
            raise Refusal("ERROR_CODE_INVALID_CONTROL", str(err)) from None
        return self._mapper.for_controls(controls)

    def _call_env(self, what: str, call: Callable[[], Any]) -> Any:
        try:
            return call()
        except Exception as err:  # noqa: BLE001 - the game failing is INTERNAL, not a crash
            log.exception("%s: %s failed in %s", self.peer, self.game.env_id, what)
            raise Refusal("ERROR_CODE_INTERNAL", f"the game failed during {what} ({type(err).__name__}); the server's log says more") from err

    def _image_bytes(self, obs: Any) -> bytes:
        try:
            image = to_rgb8(self._image_of(obs))
        except Exception as err:  # noqa: BLE001 - a bad frame is the game's failure
            log.exception("%s: cannot turn %s's frame into an image", self.peer, self.game.env_id)
            raise Refusal("ERROR_CODE_INTERNAL", f"the game's frame is not an image ({err})") from err
        if image.shape[:2] != (self._height, self._width):
            image = resize_nearest(image, self._width, self._height)
        return np.ascontiguousarray(image).tobytes()


# ---------------------------------------------------------------------------------------------
# Connections


class _Stopping(Exception):
    """The server is shutting down."""


class Connection:
    """One client's socket: reads frames within the idle timeout, answers through the session,
    and ends with one Error (then FIN and a drain) on any refusal."""

    def __init__(self, sock: socket.socket, peer: str, server: "GameServer"):
        self.sock = sock
        self.peer = peer
        self.server = server
        self._buffer = bytearray()

    def serve(self) -> None:
        """Runs the session until Close, EOF, an error or shutdown; never raises."""
        session = GameSession(self.server.game, self.peer)
        try:
            while True:
                answer = session.handle(self._read_message())
                if answer is None:
                    log.info("%s: closed by the client", self.peer)
                    return
                self._send(answer)
        except Refusal as refusal:
            log.info("%s: refused, %s", self.peer, refusal)
            self.refuse(refusal)
        except _Stopping:
            self.refuse(Refusal("ERROR_CODE_SHUTTING_DOWN", "the server is stopping; connect again once it is back, then Reset"))
        except Disconnected as gone:
            log.info("%s: %s", self.peer, gone)
        except Exception:  # noqa: BLE001 - one session's bug must not stop the server
            log.exception("%s: the session failed", self.peer)
            self.refuse(Refusal("ERROR_CODE_INTERNAL", "the server failed; its log says more"))
        finally:
            session.close()
            self._close()

    def refuse(self, refusal: Refusal) -> None:
        """Sends `refusal` as the final Error, half-closes, drains for DRAIN_S, then closes."""
        error = pb.ServerMessage(error=pb.Error(code=pb.ErrorCode.Value(refusal.code), message=refusal.message))
        try:
            self.sock.settimeout(min(self.server.idle_timeout_s, 5.0))
            self.sock.sendall(_frame(error))
            self.sock.shutdown(socket.SHUT_WR)
            self._drain()
        except OSError:
            pass  # the client is gone already; nothing more to tell it
        finally:
            self._close()

    def _drain(self) -> None:
        deadline = time.monotonic() + DRAIN_S
        while (left := deadline - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                if not self.sock.recv(65536):
                    return
            except socket.timeout:
                return

    def _close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass

    def _read_message(self) -> pb.ClientMessage:
        """The next ClientMessage; Refusal for bad frames and the idle timeout."""
        deadline = time.monotonic() + self.server.idle_timeout_s
        if not self._fill(4, deadline):
            if self._buffer:
                raise Refusal("ERROR_CODE_MALFORMED", f"the client closed its side in the middle of a frame ({len(self._buffer)} of 4 length bytes)")
            raise Disconnected("the client closed the connection")
        length = int.from_bytes(self._buffer[:4], "big")
        if length > MAX_CLIENT_FRAME:
            raise Refusal("ERROR_CODE_FRAME_TOO_LARGE", f"a frame of {length} bytes is over this server's limit of {MAX_CLIENT_FRAME}")
        if length == 0:
            raise Refusal("ERROR_CODE_MALFORMED", "an empty frame (a length of 0)")
        if not self._fill(4 + length, deadline):
            raise Refusal("ERROR_CODE_MALFORMED", f"the client closed its side in the middle of a frame ({len(self._buffer) - 4} of {length} body bytes)")
        body = bytes(self._buffer[4:4 + length])
        del self._buffer[:4 + length]
        message = pb.ClientMessage()
        try:
            message.ParseFromString(body)
        except Exception:  # noqa: BLE001 - protobuf's DecodeError and friends
            raise Refusal("ERROR_CODE_MALFORMED", f"a frame of {length} bytes does not decode as a ClientMessage") from None
        return message

    def _fill(self, size: int, deadline: float) -> bool:
        """Reads until the buffer holds `size` bytes (True) or the client closed its side
        (False); polls so that a shutdown is noticed; Refusal(TIMEOUT) past the deadline."""
        while len(self._buffer) < size:
            if self.server.stopping.is_set():
                raise _Stopping()
            left = deadline - time.monotonic()
            if left <= 0:
                raise Refusal("ERROR_CODE_TIMEOUT", f"no complete message within this server's idle timeout of {self.server.idle_timeout_s:g} s")
            self.sock.settimeout(min(POLL_S, left))
            try:
                chunk = self.sock.recv(65536)
            except socket.timeout:
                continue
            except OSError as err:
                raise Disconnected(f"the connection failed ({err})") from None
            if not chunk:
                return False
            self._buffer += chunk
        return True

    def _send(self, message: pb.ServerMessage) -> None:
        self.sock.settimeout(self.server.idle_timeout_s)
        try:
            self.sock.sendall(_frame(message))
        except socket.timeout:
            raise Disconnected(f"the client did not take its answer within {self.server.idle_timeout_s:g} s") from None
        except OSError as err:
            raise Disconnected(f"the connection failed ({err})") from None


def _frame(message: pb.ServerMessage) -> bytes:
    body = message.SerializeToString()
    return len(body).to_bytes(4, "big") + body


# ---------------------------------------------------------------------------------------------
# The server


@dataclass
class GameServer:
    """Listens on host:port (port 0 picks one; see .address) and serves `game`, one thread per
    connection, at most max_connections at once (the others get SERVER_BUSY)."""

    game: ServedGame
    host: str = "127.0.0.1"
    port: int = 7001
    max_connections: int = DEFAULT_MAX_CONNECTIONS
    idle_timeout_s: float = DEFAULT_IDLE_TIMEOUT_S
    stopping: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self):
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        self._listener = socket.create_server((self.host, self.port), family=family)
        self._listener.settimeout(POLL_S)
        self.address = self._listener.getsockname()[:2]
        self._lock = threading.Lock()
        self._active = 0
        self._threads: list[threading.Thread] = []
        self._accepting: threading.Thread | None = None

    def start(self) -> "GameServer":
        """Serves on a background thread; returns at once (connections are accepted already)."""
        self._accepting = threading.Thread(target=self.serve_forever, name="rally-serve-accept", daemon=True)
        self._accepting.start()
        return self

    def serve_forever(self) -> None:
        """Accepts connections until stop() (or the stopping event) is called."""
        while not self.stopping.is_set():
            try:
                sock, peer = self._listener.accept()
            except socket.timeout:
                continue
            except OSError:
                if self.stopping.is_set():
                    break
                raise
            self._admit(sock, f"{peer[0]}:{peer[1]}")
        self._listener.close()

    def stop(self, wait_s: float = 5.0) -> None:
        """Stops accepting, sends SHUTTING_DOWN to every connection and waits for them."""
        self.stopping.set()
        if self._accepting is not None and self._accepting is not threading.current_thread():
            self._accepting.join(wait_s)
        deadline = time.monotonic() + wait_s
        for thread in list(self._threads):
            thread.join(max(0.0, deadline - time.monotonic()))

    def _admit(self, sock: socket.socket, peer: str) -> None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        connection = Connection(sock, peer, self)
        with self._lock:
            busy = self._active >= self.max_connections
            if not busy:
                self._active += 1
        if busy:
            log.warning("%s: refused, already serving %d connections", peer, self.max_connections)
            refusal = Refusal("ERROR_CODE_SERVER_BUSY", f"this server already serves its maximum of {self.max_connections} connections; try again later")
            refusing = sum(1 for t in self._threads if t.is_alive() and t.name.startswith("rally-refuse"))
            if refusing >= MAX_REFUSING:  # a flood of connections: no thread (nor Error) each
                connection._close()
                return
            name = f"rally-refuse-{peer}"
            target = lambda: connection.refuse(refusal)  # noqa: E731
        else:
            log.info("%s: connected", peer)
            name = f"rally-serve-{peer}"
            target = lambda: self._run(connection)  # noqa: E731
        thread = threading.Thread(target=target, name=name, daemon=True)
        self._threads = [t for t in self._threads if t.is_alive()] + [thread]
        thread.start()

    def _run(self, connection: Connection) -> None:
        try:
            connection.serve()
        finally:
            with self._lock:
                self._active -= 1


# ---------------------------------------------------------------------------------------------
# Command line


def _address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT (for example 127.0.0.1:7001)")
    return host.strip("[]") or "127.0.0.1", int(port)


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not JSON: {err}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{text!r} is not a JSON object of keyword arguments")
    return value


def _json_table(text: str) -> list[Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not JSON: {err}") from None
    if not isinstance(value, list):
        raise argparse.ArgumentTypeError("the action table must be a JSON list of 32 env actions")
    return value


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line of `python -m rally_gym.serve`."""
    parser = argparse.ArgumentParser(
        prog="python -m rally_gym.serve",
        description="Serve a Gymnasium environment with image observations over rally.game.v1.",
    )
    parser.add_argument("--env", required=True, help="Gymnasium id, e.g. CarRacing-v3 or rally_gym/Tiny-v0 (module:Id imports module first)")
    parser.add_argument("--env-kwargs", type=_json_object, default={}, metavar="JSON", help="keyword arguments for gymnasium.make, e.g. '{\"continuous\": true}'")
    parser.add_argument("--listen", type=_address, default=("127.0.0.1", 7001), metavar="HOST:PORT", help="address to listen on (port 0 picks a free one); default 127.0.0.1:7001")
    parser.add_argument("--max-connections", type=int, default=DEFAULT_MAX_CONNECTIONS, metavar="N", help=f"sessions at once; more get SERVER_BUSY (default {DEFAULT_MAX_CONNECTIONS})")
    parser.add_argument("--idle-timeout-s", type=float, default=DEFAULT_IDLE_TIMEOUT_S, metavar="S", help=f"close a client silent this long with TIMEOUT (default {DEFAULT_IDLE_TIMEOUT_S:g})")
    parser.add_argument("--action-table", type=_json_table, default=None, metavar="JSON", help="32 env actions, class i playing entry i (the default maps Box spaces to steer/gas/brake and Discrete(n) to class mod n)")
    parser.add_argument("--accept-any-stage", action="store_true", help="answer a Hello naming any stage with this env instead of UNKNOWN_STAGE")
    parser.add_argument("--max-image-side", type=int, default=MAX_IMAGE_SIDE, metavar="PX", help=f"largest image side a Hello may ask for (default {MAX_IMAGE_SIDE})")
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    args = parser.parse_args(argv)
    if args.max_connections < 1:
        parser.error(f"--max-connections {args.max_connections}: must be at least 1")
    if not args.idle_timeout_s > 0:
        parser.error(f"--idle-timeout-s {args.idle_timeout_s:g}: must be positive")
    if not MIN_IMAGE_SIDE <= args.max_image_side <= MAX_IMAGE_SIDE:
        parser.error(f"--max-image-side {args.max_image_side}: must be {MIN_IMAGE_SIDE} to {MAX_IMAGE_SIDE}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the server in the foreground until Ctrl-C or SIGTERM; returns the exit status."""
    args = parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        game = ServedGame.from_id(
            args.env, args.env_kwargs, action_table=args.action_table,
            accept_any_stage=args.accept_any_stage, max_image_side=args.max_image_side,
        )
        host, port = args.listen
        server = GameServer(game, host, port, args.max_connections, args.idle_timeout_s)
    except (gym.error.Error, ValueError, TypeError, ImportError, OSError) as err:
        print(f"rally_gym.serve: cannot serve {args.env}: {type(err).__name__}: {err}", file=sys.stderr)
        return 2
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: server.stopping.set())
    host, port = server.address
    log.info("serving %s over rally.game.v1 (%g Hz, at most %d connections)", game.env_id, game.frame_rate_hz, args.max_connections)
    print(f"listening on {host}:{port}", flush=True)
    server.start()
    while not server.stopping.wait(0.5):
        pass
    log.info("stopping: telling the connected clients")
    server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
