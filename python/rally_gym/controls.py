"""The 32 discrete control classes of rally (the paper's Table I), as in controls/src/lib.rs.

Each class is a `Controls(steering, gas, brake, hand_brake)`, with rally's signs: steering in
[-1, 1] with positive = LEFT, the other three in [0, 1]. The order is rally's:

- 0..26: steering {-1, -0.75, ..., 1} x gas {0, 0.5, 1}, steering-major (class = 3 * s + g);
- 27..30: hand brake with steering {-1, -0.5, 0.5, 1}, no gas;
- 31: brake, straight, no gas.

tests/test_serve.py checks this table against the Rust source.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

NUM_CLASSES = 32
STEERING_LEVELS = (-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0)
GAS_LEVELS = (0.0, 0.5, 1.0)
HAND_BRAKE_STEERING = (-1.0, -0.5, 0.5, 1.0)

# (name, lowest, highest) of each control, as the game bridge checks them.
CONTROL_RANGES = (
    ("steering", -1.0, 1.0),
    ("gas", 0.0, 1.0),
    ("brake", 0.0, 1.0),
    ("hand_brake", 0.0, 1.0),
)


class Controls(NamedTuple):
    """What the driver does for one frame; steering positive = left (rally's convention)."""

    steering: float
    gas: float
    brake: float
    hand_brake: float


def _build_classes() -> tuple[Controls, ...]:
    """Builds the table in rally's order (see the module docstring)."""
    table = [Controls(s, g, 0.0, 0.0) for s in STEERING_LEVELS for g in GAS_LEVELS]
    table += [Controls(s, 0.0, 0.0, 1.0) for s in HAND_BRAKE_STEERING]
    table.append(Controls(0.0, 0.0, 1.0, 0.0))
    assert len(table) == NUM_CLASSES
    return tuple(table)


ACTION_CLASSES: tuple[Controls, ...] = _build_classes()


def controls_of(index: int) -> Controls:
    """The controls of class `index` (0..31); ValueError naming the index when out of range."""
    if isinstance(index, bool) or not isinstance(index, int):
        try:
            as_int = int(index)
        except (TypeError, ValueError):
            raise ValueError(f"action class {index!r} is not a whole number") from None
        if as_int != index:
            raise ValueError(f"action class {index!r} is not a whole number")
        index = as_int
    if not 0 <= index < NUM_CLASSES:
        raise ValueError(f"action class {index} is out of range; there are {NUM_CLASSES} (0..={NUM_CLASSES - 1})")
    return ACTION_CLASSES[index]


def check_controls(values: Sequence[float]) -> Controls:
    """Returns `values` (steering, gas, brake, hand_brake) as Controls after checking each is
    finite and in range, as the game bridge does (refused, never clamped); ValueError otherwise."""
    if len(values) != 4:
        raise ValueError(f"controls need 4 values (steering, gas, brake, hand_brake), got {len(values)}")
    for (name, low, high), value in zip(CONTROL_RANGES, values):
        value = float(value)
        if not (math.isfinite(value) and low <= value <= high):
            raise ValueError(f"control {name} = {value} is out of range [{low:g}, {high:g}]")
    return Controls(*(float(v) for v in values))


def nearest_class(controls: Sequence[float]) -> int:
    """The class whose controls are nearest to `controls` (squared distance over the four
    values; the lowest index on a tie), e.g. to play continuous controls on a discrete game."""
    def distance(k: Controls) -> float:
        return sum((a - float(b)) ** 2 for a, b in zip(k, controls))

    return min(range(NUM_CLASSES), key=lambda i: (distance(ACTION_CLASSES[i]), i))
