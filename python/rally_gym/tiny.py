"""Tiny-v0: a 16 x 16 pixel game for tests and smoke runs, cheap and learnable in a few
thousand steps.

The bottom half of the image shows the player as a green column, the top half the target as a
red column. The action is a Box of one value in [-1, 1], the horizontal move in pixels for this
step (positive = RIGHT, Gymnasium's and CarRacing's convention). Served by rally_gym.serve, the
32 classes' steering moves the player (rally's positive steering = left).

Reward: the progress towards the target, a quarter per pixel, minus 0.01 a step, plus 1 on
reaching it. Terminated when the player is within half a pixel of the target; truncated after
100 steps. `info["rally_telemetry"]` carries the offset to the target (as `lateral_offset_m`,
pixels, positive = player left of the target) and the speed (pixels per second) for the server.

Importing this module registers the id "rally_gym/Tiny-v0" with Gymnasium.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

ENV_ID = "rally_gym/Tiny-v0"
SIDE = 16
MAX_STEPS = 100
FPS = 30
MIN_START_GAP = 4
STEP_PENALTY = 0.01
REACH_BONUS = 1.0
BACKGROUND = (20, 20, 30)
PLAYER = (40, 220, 60)
TARGET = (230, 40, 40)


class TinyEnv(gym.Env):
    """Move the green column under the red one (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(self, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"Tiny-v0 renders only 'rgb_array', not {render_mode!r}")
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(0, 255, (SIDE, SIDE, 3), np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._x = 0.0
        self._target = 0
        self._steps = 0
        self._last_move = 0.0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Places the player and the target at least MIN_START_GAP pixels apart."""
        super().reset(seed=seed)
        rng = self.np_random
        self._target = int(rng.integers(0, SIDE))
        far = [x for x in range(SIDE) if abs(x - self._target) >= MIN_START_GAP]
        self._x = float(far[int(rng.integers(0, len(far)))])
        self._steps = 0
        self._last_move = 0.0
        return self._image(), self._info()

    def step(self, action):
        """Moves the player by the action (clipped to [-1, 1]) and scores the progress."""
        move = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        before = self._gap()
        self._x = float(np.clip(self._x + move, 0.0, SIDE - 1))
        self._last_move = move
        self._steps += 1
        after = self._gap()
        reward = (before - after) / 4.0 - STEP_PENALTY
        terminated = after <= 0.5
        if terminated:
            reward += REACH_BONUS
        truncated = not terminated and self._steps >= MAX_STEPS
        return self._image(), float(reward), terminated, truncated, self._info()

    def render(self):
        """The current frame, as the observation."""
        return self._image()

    def _gap(self) -> float:
        return abs(self._x - self._target)

    def _image(self) -> np.ndarray:
        image = np.empty((SIDE, SIDE, 3), np.uint8)
        image[:] = BACKGROUND
        half = SIDE // 2
        image[:half, self._target] = TARGET
        image[half:, int(round(self._x))] = PLAYER
        return image

    def _info(self) -> dict[str, Any]:
        return {
            "rally_telemetry": {
                "lateral_offset_m": float(self._target - self._x),
                "speed_mps": abs(self._last_move) * FPS,
            }
        }


def register() -> None:
    """Registers ENV_ID with Gymnasium unless it already is (importing this module does it)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="rally_gym.tiny:TinyEnv")


register()
