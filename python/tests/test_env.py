"""RallyEnv against a real `rally game` (skipped without the rally binary)."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rally_gym import RallyEnv
from rally_gym.client import GameClient
from rally_gym.errors import GameError, RallyError
from rally_gym.rewards import telemetry_reward

SMALL = 16  # the smallest image a rally server renders: fast


@pytest.mark.parametrize("observation", ["image", "dict"])
@pytest.mark.parametrize("action", ["discrete", "continuous"])
def test_check_env_passes(address, observation, action):
    # Made through gymnasium.make, so that the env has a spec and check_env also makes it
    # with each render mode.
    env = gymnasium.make("Rally-v0", address=address, image_size=SMALL, observation=observation, action=action)
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_gymnasium_make(address):
    env = gymnasium.make("Rally-v0", address=address, image_size=(24, 16), stage="coast")
    obs, info = env.reset(seed=1)
    assert obs.shape == (16, 24, 3) and obs.dtype == np.uint8
    assert info["frame"] == 0 and info["end_reason"] == "none"
    obs, reward, terminated, truncated, info = env.step(14)
    assert info["frames"] == 4 and info["frame"] == 4
    assert not terminated and not truncated
    assert set(info["telemetry"]) >= {"speed_mps", "distance_m", "hits", "surface", "time_s"}
    assert env.render().shape == (16, 24, 3)
    env.close()


def test_same_seed_same_episode(address):
    def drive(seed):
        env = RallyEnv(address, image_size=SMALL, respawn="random-checkpoint")
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rewards = []
        for a in (14, 14, 11, 17, 14, 31):
            obs, r, *_ = env.step(a)
            out.append(obs)
            rewards.append(r)
        env.close()
        return out, rewards

    (a, ra), (b, rb), (c, _) = drive(5), drive(5), drive(6)
    assert all(np.array_equal(x, y) for x, y in zip(a, b)) and ra == rb
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_reward_is_the_sum_over_the_repeated_frames(address):
    env = RallyEnv(address, image_size=SMALL, action_repeat=4, reward="ours-sigmoid")
    env.reset(seed=9)
    with GameClient(address, width=SMALL, height=SMALL, seed=9) as game:
        game.reset()
        for a in (14, 14, 14, 8, 20):
            _, reward, *_ = env.step(a)
            frames = game.step(a, repeat=4).frames
            assert len(frames) == 4
            assert reward == pytest.approx(sum(telemetry_reward("ours-sigmoid", t) for t in frames), abs=1e-9)
    env.close()


def test_dict_observation(address):
    env = RallyEnv(address, image_size=SMALL, observation="dict")
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (SMALL, SMALL, 3)
    assert obs["speed"].tolist() == [0.0] and not obs["prev_action"].any()
    for _ in range(3):
        obs, _, _, _, info = env.step(14)
    assert obs["speed"][0] == pytest.approx(info["telemetry"]["speed_mps"]) and obs["speed"][0] > 0
    assert obs["prev_action"].argmax() == 14 and obs["prev_action"].sum() == 1
    env.close()

    env = RallyEnv(address, image_size=SMALL, observation="dict", action="continuous")
    env.reset(seed=0)
    obs, *_ = env.step(np.array([0.2, 1.5, 0.0, 0.0], np.float32))  # gas clipped to 1
    assert obs["prev_action"].tolist() == pytest.approx([0.2, 1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([np.nan, 0, 0, 0]))
    env.close()


def test_crash_terminates_with_the_penalty(address):
    # Braking at the start line: no progress, stuck after 5 s (150 frames).
    env = RallyEnv(address, image_size=SMALL, action_repeat=64, crash_penalty=2.5)
    env.reset(seed=0)
    for _ in range(10):
        _, reward, terminated, truncated, info = env.step(31)
        if terminated or truncated:
            break
    assert terminated and not truncated and info["end_reason"] == "stuck"
    assert reward == pytest.approx(-2.5)
    run = info["run"]
    assert run["crashed"] and run["end_reason"] == "stuck" and run["distance_m"] == 0.0
    assert run["frames"] == info["frame"]
    with pytest.raises(RallyError, match="reset"):
        env.step(31)
    env.reset()
    env.close()


def test_max_frames_truncates_like_rally_eval(address):
    env = RallyEnv(address, image_size=SMALL, action_repeat=4, max_frames=10)
    env.reset(seed=0)
    frames = []
    while True:
        _, _, terminated, truncated, info = env.step(14)
        frames.append(info["frames"])
        if terminated or truncated:
            break
    assert frames == [4, 4, 2] and truncated and not terminated
    assert info["end_reason"] == "step_limit" and info["run"]["frames"] == 10
    assert info["run"]["avg_speed_kmh"] > 0 and info["run"]["time_s"] == pytest.approx(10 / 30)
    env.close()


def test_game_reward_needs_a_game_that_sends_one(address):
    env = RallyEnv(address, image_size=SMALL, reward="game")
    env.reset(seed=0)
    with pytest.raises(RallyError, match=r"reward='game'.*sends no reward"):
        env.step(14)
    env.close()


def test_bad_configuration_fails_at_construction(address):
    with pytest.raises(GameError) as err:
        RallyEnv(address, stage="atlantis")
    assert err.value.code == "ERROR_CODE_UNKNOWN_STAGE"
    with pytest.raises(ValueError, match="unknown reward"):
        RallyEnv(address, reward="speed")
    with pytest.raises(ValueError, match="action_repeat"):
        RallyEnv(address, action_repeat=65)


def test_without_an_address_the_env_starts_its_own_server(rally_bin):
    env = RallyEnv(image_size=SMALL, rally_bin=rally_bin, stage="desert")
    assert env.welcome.stage == "desert"
    proc = env._servers.processes[0]
    env.reset(seed=0)
    env.step(14)
    env.close()
    assert proc.poll() is not None
