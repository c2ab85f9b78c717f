"""rally_gym.rewards against agent/src/reward.rs: the numbers its unit tests assert."""

import math

import pytest

from rally_gym.rewards import MIN_ROAD_WIDTH_M, REWARDS, SPEED_SCALE_MPS, reward, telemetry_reward

V100 = SPEED_SCALE_MPS


def close(a, b):
    return abs(a - b) < 1e-5


def test_names_are_rallys():
    assert REWARDS == ("mnih", "ours", "ours-margin", "ours-sigmoid")
    with pytest.raises(ValueError, match=r'unknown reward .Ours. \(expected one of mnih, ours, ours-margin, ours-sigmoid\)'):
        reward("Ours", 1.0, 0.0, 0.0, 8.0)


def test_units():
    assert close(V100, 27.777778)
    assert MIN_ROAD_WIDTH_M == 1.0


def test_centre_line_at_100_kmh_is_one_for_all_but_sigmoid():
    for k in ("mnih", "ours", "ours-margin"):
        assert close(reward(k, V100, 0.0, 0.0, 8.0), 1.0), k
    assert close(reward("ours-sigmoid", V100, 0.0, 0.0, 8.0), 1.0 - 1.0 / (1.0 + math.exp(4.0)))


def test_formulas():
    v, a, off, w = 2.0 * V100, 0.3, -3.0, 8.0
    d = 3.0 / 4.0
    assert close(reward("mnih", v, a, off, w), 2.0 * math.cos(a))
    assert close(reward("ours", v, a, off, w), 2.0 * (math.cos(a) - d))
    # Inside the road the margin reward is Mnih's; 2 m beyond the edge it is penalised by 0.5.
    assert close(reward("ours-margin", v, a, off, w), 2.0 * math.cos(a))
    assert close(reward("ours-margin", v, a, 6.0, w), 2.0 * (math.cos(a) - 0.5))
    sig = 1.0 / (1.0 + math.exp(-4.0 * (d - 1.0)))
    assert close(reward("ours-sigmoid", v, a, off, w), 2.0 * (math.cos(a) - sig))
    # On the edge the sigmoid is one half.
    assert close(reward("ours-sigmoid", V100, 0.0, 4.0, 8.0), 0.5)


def test_wrong_way_and_edge_cases():
    assert close(reward("mnih", V100, math.pi, 0.0, 8.0), -1.0)
    assert reward("ours", 0.0, 0.0, 100.0, 8.0) == 0.0
    assert reward("ours", math.nan, 0.0, 0.0, 8.0) == 0.0
    assert reward("ours", 1.0, math.inf, 0.0, 8.0) == 0.0
    assert reward("ours", 1.0, 0.0, -math.inf, 8.0) == 0.0
    # A zero width is taken as the minimum, not a division by zero.
    assert math.isfinite(reward("ours", V100, 0.0, 0.5, 0.0))
    assert close(reward("ours", V100, 0.0, 0.5, 0.0), 1.0 - 1.0)  # d = 0.5 / (1 / 2) = 1
    assert close(reward("ours", V100, 0.0, 0.5, math.nan), 0.0)  # NaN width: the minimum
    assert math.isfinite(reward("ours-sigmoid", V100, 0.0, 1e6, 8.0))
    # Reversing (negative speed) is taken as given.
    assert close(reward("mnih", -V100, 0.0, 0.0, 8.0), -1.0)


def test_telemetry_reward_reads_the_fields():
    from rally_gym import game_pb2 as pb

    t = pb.Telemetry(speed_mps=2.0 * V100, heading_error_rad=0.3, lateral_offset_m=-3.0, road_width_m=8.0)
    assert close(telemetry_reward("ours", t), 2.0 * (math.cos(0.3) - 0.75))
