"""The paper's four rewards (Jaritz et al. 2018), as agent/src/reward.rs computes them.

Units (the same as rally's):

- `v` is the speed in m/s over SPEED_SCALE_MPS (100 km/h): straight down the middle of the road
  at 100 km/h earns 1 per game frame (1/30 s);
- `a` is the heading error in radians;
- `d` is the distance from the centre line in half road widths, |offset| / (w / 2): 0 on the
  centre line, 1 on either edge. Widths under MIN_ROAD_WIDTH_M are taken as that.

| name           | formula                                   |
| -------------- | ----------------------------------------- |
| `mnih`         | v cos a                                   |
| `ours`         | v (cos a - d)                             |
| `ours-margin`  | v (cos a - max(d - 1, 0))                 |
| `ours-sigmoid` | v (cos a - 1 / (1 + exp(-4 (d - 1))))     |

A non-finite speed, heading error or offset gives 0 (never a NaN in a return).
"""

from __future__ import annotations

import math
from typing import Callable, Dict

# Speed that earns 1 per frame on the centre line: 100 km/h, in m/s.
SPEED_SCALE_MPS = 100.0 / 3.6
# Narrowest road width used to normalise the lateral offset, m.
MIN_ROAD_WIDTH_M = 1.0
# Steepness of the sigmoid reward's penalty, per half road width (the paper's 4).
SIGMOID_STEEPNESS = 4.0


def _no_penalty(d: float) -> float:
    return 0.0


def _distance(d: float) -> float:
    return d


def _margin(d: float) -> float:
    return max(d - 1.0, 0.0)


def _sigmoid(d: float) -> float:
    x = -SIGMOID_STEEPNESS * (d - 1.0)
    if x > 700.0:  # exp would overflow; the sigmoid is 0 to double precision
        return 0.0
    return 1.0 / (1.0 + math.exp(x))


_PENALTIES: Dict[str, Callable[[float], float]] = {
    "mnih": _no_penalty,
    "ours": _distance,
    "ours-margin": _margin,
    "ours-sigmoid": _sigmoid,
}

# The names, in rally's order (`rally train --reward NAME`).
REWARDS = tuple(_PENALTIES)


def check_reward_name(name: str) -> str:
    if name not in _PENALTIES:
        raise ValueError(f"unknown reward {name!r} (expected one of {', '.join(REWARDS)})")
    return name


def reward(
    name: str,
    speed_mps: float,
    heading_error_rad: float,
    lateral_offset_m: float,
    road_width_m: float,
) -> float:
    """The reward `name` of one frame; see the module documentation for the units."""
    penalty = _PENALTIES.get(name)
    if penalty is None:
        check_reward_name(name)
    if not (
        math.isfinite(speed_mps) and math.isfinite(heading_error_rad) and math.isfinite(lateral_offset_m)
    ):
        return 0.0
    width = max(road_width_m, MIN_ROAD_WIDTH_M) if math.isfinite(road_width_m) else MIN_ROAD_WIDTH_M
    v = speed_mps / SPEED_SCALE_MPS
    d = abs(lateral_offset_m) / (0.5 * width)
    return v * (math.cos(heading_error_rad) - penalty(d))


def telemetry_reward(name: str, telemetry) -> float:
    """The reward of one frame's game_pb2.Telemetry."""
    return reward(
        name,
        telemetry.speed_mps,
        telemetry.heading_error_rad,
        telemetry.lateral_offset_m,
        telemetry.road_width_m,
    )
