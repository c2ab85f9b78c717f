"""RallyEnv: the rally game as a `gymnasium.Env`, over the rally.game.v1 game bridge.

    env = gymnasium.make("Rally-v0", address="127.0.0.1:7001")   # or no address: starts a server
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

One env step is one decision held for `action_repeat` game frames (one Step with
`repeat`, so the server renders only the last frame); its reward is the sum of the frames'
rewards, as rally's runner (runner/src/episode.rs) computes them.
"""

from __future__ import annotations

import os
from typing import Any, Dict, Optional, Sequence, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import game_pb2 as pb
from .client import MAX_STEP_REPEAT, RESPAWN, GameClient
from .errors import RallyError
from .rewards import REWARDS, check_reward_name, telemetry_reward

NUM_CLASSES = 32
# Crashes: the car's own doing (records/src/end.rs, `RunEnd::is_crash`).
CRASH_REASONS = frozenset({"stuck", "wrong_way", "off_road"})
# Terminal states (no bootstrap); everything else that ends a run is a clock (truncated).
TERMINAL_REASONS = frozenset({"finished", "stuck", "wrong_way", "off_road", "game_over"})
_TERMINAL_CODES = {
    pb.END_REASON_FINISHED,
    pb.END_REASON_STUCK,
    pb.END_REASON_WRONG_WAY,
    pb.END_REASON_OFF_ROAD,
}
# A game's own terminal state (added to rally.game.v1 after the first release).
END_REASON_GAME_OVER = getattr(pb, "END_REASON_GAME_OVER", 6)
_TERMINAL_CODES.add(END_REASON_GAME_OVER)

# Bound of the dict observation's speed, m/s (720 km/h: never reached; clipped to it).
MAX_SPEED_MPS = 200.0

TELEMETRY_FIELDS = tuple(f.name for f in pb.Telemetry.DESCRIPTOR.fields)


def end_reason_name(code: int) -> str:
    """"finished", "off_road", ... (rally's run-end names), "none" while the run goes on."""
    if code == END_REASON_GAME_OVER:
        return "game_over"
    try:
        return pb.EndReason.Name(code).removeprefix("END_REASON_").lower()
    except ValueError:
        return f"end_reason_{code}"


def telemetry_dict(telemetry: "pb.Telemetry") -> Dict[str, Any]:
    """Every Telemetry field by name (the surface by its name, e.g. "SURFACE_TARMAC")."""
    out: Dict[str, Any] = {}
    for name in TELEMETRY_FIELDS:
        value = getattr(telemetry, name)
        if name == "surface":
            try:
                value = pb.Surface.Name(value)
            except ValueError:
                value = str(value)
        out[name] = value
    return out


def has_game_reward(obs: "pb.Observation") -> bool:
    """Whether the game sent a reward of its own (Observation.reward, field 7)."""
    try:
        return obs.HasField("reward")
    except ValueError:  # messages generated before the field existed
        return False


def _image_size(image_size: Union[int, Sequence[int]]) -> Tuple[int, int]:
    if isinstance(image_size, (int, np.integer)):
        width = height = int(image_size)
    else:
        width, height = (int(v) for v in image_size)
    if width < 1 or height < 1:
        raise ValueError(f"image_size {image_size!r}: width and height must be positive")
    return width, height


class RallyEnv(gym.Env):
    """The rally game over the game bridge.

    address: "HOST:PORT" of a game server (`rally game`, or any rally.game.v1 server); None
        starts a private `rally game` (launcher.GameServers) for this env, stopped by close().
    stage: "" / None for the server's default, a built-in name ("coast", "mountain", ...), or
        "generated:SEED[:THEME]".
    image_size: side in pixels (default 84), or (width, height).
    respawn: "start" or "random-checkpoint": where reset() puts the car.
    action_repeat: game frames per env step (default 4, 1..64).
    reward: "mnih", "ours" (default), "ours-margin", "ours-sigmoid" (computed here from each
        frame's telemetry, as rally does), or "game" (the game's own Observation.reward).
    crash_penalty: subtracted from the reward of the step whose run ends in a crash (stuck,
        wrong way, off road); 0 by default, as in rally.
    observation: "image" (the RGB image, uint8 H x W x 3) or "dict" (image, speed in m/s,
        previous action: one-hot over the 32 classes or the 4 control values, zeros after a
        reset).
    action: "discrete" (the 32 control classes) or "continuous" (steering [-1, 1], gas, brake,
        hand brake [0, 1]; values are clipped to those bounds, NaN is refused).
    max_frames: end a run (truncated, "step_limit") after this many game frames; 0: only the
        game's own limits. The last step's repeat is cut to what is left, like `rally eval
        --max-steps`.
    timeout_s: seconds for every read and write of the connection.
    rally_bin: the binary to start when address is None (see launcher.find_rally_binary).

    terminated: the run ended in a crash, at the finish or in a game's own terminal state;
    truncated: a clock ended it (the game's time limit, max_frames). info: "telemetry" (the
    last frame's, as a dict), "end_reason" ("none" while the run goes on), "frames" (frames
    this step ran), "frame" (frames since the reset); when a run ends also "run": its
    figures as rally's runner computes them (start_m, end_m, distance_m, frames, time_s,
    avg_speed_kmh, max_speed_kmh, hits, end_reason, crashed, total_reward).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        address: Optional[str] = None,
        *,
        stage: Optional[str] = None,
        image_size: Union[int, Sequence[int]] = 84,
        respawn: str = "start",
        action_repeat: int = 4,
        reward: str = "ours",
        crash_penalty: float = 0.0,
        observation: str = "image",
        action: str = "discrete",
        max_frames: int = 0,
        timeout_s: float = 30.0,
        connect_retry_s: float = 5.0,
        render_mode: Optional[str] = None,
        rally_bin: Optional[str] = None,
        client_name: str = "rally-gym",
    ):
        super().__init__()
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: only 'rgb_array' is supported")
        if respawn not in RESPAWN:
            raise ValueError(f"respawn {respawn!r}: expected one of {', '.join(RESPAWN)}")
        if not 1 <= int(action_repeat) <= MAX_STEP_REPEAT:
            raise ValueError(f"action_repeat {action_repeat} is not in 1..{MAX_STEP_REPEAT}")
        if reward != "game":
            try:
                check_reward_name(reward)
            except ValueError:
                raise ValueError(
                    f"unknown reward {reward!r} (expected one of {', '.join(REWARDS)}, or game)"
                ) from None
        if observation not in ("image", "dict"):
            raise ValueError(f"observation {observation!r}: expected 'image' or 'dict'")
        if action not in ("discrete", "continuous"):
            raise ValueError(f"action {action!r}: expected 'discrete' or 'continuous'")
        if int(max_frames) < 0:
            raise ValueError(f"max_frames {max_frames} is negative")
        self.render_mode = render_mode
        self.stage = stage or ""
        self.width, self.height = _image_size(image_size)
        self.respawn = respawn
        self.action_repeat = int(action_repeat)
        self.reward_name = reward
        self.crash_penalty = float(crash_penalty)
        self.observation_kind = observation
        self.action_kind = action
        self.max_frames = int(max_frames)
        self.timeout_s = timeout_s
        self.connect_retry_s = connect_retry_s
        self.client_name = client_name
        self.metadata = {**self.metadata, "render_fps": 30.0 / self.action_repeat}

        image = spaces.Box(0, 255, (self.height, self.width, 3), np.uint8)
        if action == "discrete":
            self.action_space = spaces.Discrete(NUM_CLASSES)
            prev = spaces.Box(0.0, 1.0, (NUM_CLASSES,), np.float32)
        else:
            low = np.array([-1.0, 0.0, 0.0, 0.0], np.float32)
            high = np.ones(4, np.float32)
            self.action_space = spaces.Box(low, high, dtype=np.float32)
            prev = spaces.Box(low, high, dtype=np.float32)
        if observation == "image":
            self.observation_space = image
        else:
            self.observation_space = spaces.Dict(
                {
                    "image": image,
                    "speed": spaces.Box(-MAX_SPEED_MPS, MAX_SPEED_MPS, (1,), np.float32),
                    "prev_action": prev,
                }
            )

        self._servers = None
        if address is None:
            from .launcher import GameServers

            self._servers = GameServers(1, track=self.stage or "coast", rally_bin=rally_bin)
            address = self._servers.addresses[0]
        self.address = address
        self._client: Optional[GameClient] = None
        self._obs: Optional[pb.Observation] = None
        self._prev_action = np.zeros(prev.shape, np.float32)
        self._needs_reset = True
        try:
            # Connect now, so that a wrong address or stage fails here; the session's seed is
            # drawn from the OS until reset(seed=...) opens a seeded one.
            self._open(int.from_bytes(os.urandom(8), "little") >> 1)
        except BaseException:
            self.close()
            raise

    # --- gymnasium API -------------------------------------------------------------------

    @property
    def welcome(self) -> "pb.Welcome":
        """The server's Welcome: stage name and length, checkpoints, image size, frame rate."""
        return self._connected().welcome

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        """Starts a run. With `seed`, a new game session seeded with it (Hello.seed), so the
        same seed gives the same observations; without, the next run of the current session.
        options: {"checkpoint": i} starts at checkpoint i; {"respawn": "start" |
        "random-checkpoint"} overrides the env's respawn for this run."""
        super().reset(seed=seed)
        if seed is not None:
            self._open(int(seed) % 2**64)
        client = self._connected()
        options = options or {}
        kind, checkpoint = "default", 0
        if "checkpoint" in options:
            kind, checkpoint = "checkpoint", int(options["checkpoint"])
        elif "respawn" in options:
            if options["respawn"] not in RESPAWN:
                raise ValueError(f"respawn {options['respawn']!r}: expected one of {', '.join(RESPAWN)}")
            kind = options["respawn"]
        self._obs = client.reset(kind, checkpoint)
        self._needs_reset = False
        self._prev_action[:] = 0.0
        t = self._obs.telemetry
        self._run = {
            "start_m": t.distance_m,
            "frames": 0,
            "speed_sum_mps": 0.0,
            "max_speed_mps": 0.0,
            "total_reward": 0.0,
        }
        info = {
            "telemetry": telemetry_dict(t),
            "end_reason": "none",
            "frames": 0,
            "frame": int(self._obs.frame),
        }
        return self._observation(), info

    def step(self, action):
        if self._needs_reset:
            raise RallyError("step() before reset(), or after the run ended: call reset() first")
        client = self._connected()
        sent, prev = self._game_action(action)
        repeat = self.action_repeat
        if self.max_frames:
            repeat = max(1, min(repeat, self.max_frames - self._run["frames"]))
        obs = client.step(sent, repeat=repeat)
        self._obs = obs
        self._prev_action = prev

        if self.reward_name == "game":
            if not has_game_reward(obs):
                raise RallyError(
                    f"reward='game', but the game at {self.address} sends no reward of its "
                    "own (Observation.reward is absent); rally's own game defines none: use "
                    f"one of {', '.join(REWARDS)}"
                )
            reward = float(obs.reward)
        else:
            reward = 0.0
        run = self._run
        for t in obs.frames:
            frame_reward = 0.0 if self.reward_name == "game" else telemetry_reward(self.reward_name, t)
            speed = abs(float(t.speed_mps))
            run["frames"] += 1
            run["speed_sum_mps"] += speed
            run["max_speed_mps"] = max(run["max_speed_mps"], speed)
            run["total_reward"] += frame_reward
            reward += frame_reward
        if self.reward_name == "game":
            run["total_reward"] += reward

        end = end_reason_name(obs.end_reason) if obs.done else "none"
        if obs.done and end == "none":
            end = "time_limit"  # a game that ends a run without a reason: a clock, not a crash
        elif not obs.done and self.max_frames and run["frames"] >= self.max_frames:
            end = "step_limit"
        terminated = obs.done and obs.end_reason in _TERMINAL_CODES
        truncated = end != "none" and not terminated
        if end in CRASH_REASONS:
            reward -= self.crash_penalty
        info: Dict[str, Any] = {
            "telemetry": telemetry_dict(obs.telemetry),
            "end_reason": end,
            "frames": len(obs.frames),
            "frame": int(obs.frame),
        }
        if end != "none":
            self._needs_reset = True
            info["run"] = self._finished_run(obs.telemetry, end)
        return self._observation(), float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self._obs is None:
            return None
        return self._image()

    def close(self):
        client, self._client = getattr(self, "_client", None), None
        if client is not None:
            client.close()
        servers, self._servers = getattr(self, "_servers", None), None
        if servers is not None:
            servers.close()
        super().close()

    # --- helpers -------------------------------------------------------------------------

    def _open(self, seed: int) -> None:
        """A new game session seeded with `seed`, replacing the current one."""
        if self._client is not None:
            self._client.close()
            self._client = None
        self._client = GameClient(
            self.address,
            stage=self.stage,
            width=self.width,
            height=self.height,
            respawn=self.respawn,
            seed=seed,
            client_name=self.client_name,
            timeout=self.timeout_s,
            retry_s=self.connect_retry_s,
        )
        welcome = self._client.welcome
        if (welcome.image_width, welcome.image_height) != (self.width, self.height):
            self._client.close()
            self._client = None
            raise RallyError(
                f"the game at {self.address} serves {welcome.image_width} x "
                f"{welcome.image_height} images, not the {self.width} x {self.height} asked for"
            )
        self._needs_reset = True

    def _connected(self) -> GameClient:
        if self._client is None:
            raise RallyError(f"the env's connection to {self.address} is closed")
        return self._client

    def _game_action(self, action) -> Tuple[Any, np.ndarray]:
        """What to send for `action`, and its previous-action encoding."""
        if self.action_kind == "discrete":
            index = int(np.asarray(action).item()) if not isinstance(action, int) else action
            if not 0 <= index < NUM_CLASSES:
                raise ValueError(f"action {action!r} is not a control class 0..{NUM_CLASSES - 1}")
            prev = np.zeros(NUM_CLASSES, np.float32)
            prev[index] = 1.0
            return index, prev
        values = np.asarray(action, dtype=np.float64).reshape(-1)
        if values.shape != (4,):
            raise ValueError(
                f"a continuous action is 4 values (steering, gas, brake, hand_brake), got {action!r}"
            )
        if not np.all(np.isfinite(values)):
            raise ValueError(f"continuous action {action!r} is not finite")
        space = self.action_space
        values = np.clip(values, space.low, space.high)
        return [float(v) for v in values], values.astype(np.float32)

    def _image(self) -> np.ndarray:
        return np.frombuffer(self._obs.image, dtype=np.uint8).reshape(self.height, self.width, 3).copy()

    def _observation(self):
        image = self._image()
        if self.observation_kind == "image":
            return image
        return {
            "image": image,
            "speed": np.clip(
                np.array([self._obs.telemetry.speed_mps], np.float32), -MAX_SPEED_MPS, MAX_SPEED_MPS
            ),
            "prev_action": self._prev_action.copy(),
        }

    def _finished_run(self, last: "pb.Telemetry", end: str) -> Dict[str, Any]:
        """A finished run's figures, defined as runner/src/figures.rs defines them."""
        run = self._run
        frames = run["frames"]
        rate = max(float(self._connected().welcome.frame_rate_hz), 1e-3)
        mean_speed = run["speed_sum_mps"] / frames if frames else 0.0
        return {
            "start_m": run["start_m"],
            "end_m": last.distance_m,
            "distance_m": max(last.distance_m - run["start_m"], 0.0),
            "frames": frames,
            "time_s": frames / rate,
            "avg_speed_kmh": mean_speed * 3.6,
            "max_speed_kmh": run["max_speed_mps"] * 3.6,
            "hits": int(last.hits),
            "end_reason": end,
            "crashed": end in CRASH_REASONS,
            "end_x_m": last.x_m,
            "end_y_m": last.y_m,
            "total_reward": run["total_reward"],
        }
