"""The vector env over game servers (skipped without the rally binary)."""

from __future__ import annotations

import numpy as np
import pytest

from rally_gym import make_vector_env
from rally_gym.launcher import GameServers
from rally_gym.vector import env_fns


def test_sync_vector_env_over_two_servers(rally_bin):
    with GameServers(2, rally_bin=rally_bin) as servers:
        envs = make_vector_env(servers.addresses, envs_per_server=2, image_size=16)
        assert envs.num_envs == 4
        obs, infos = envs.reset(seed=0)
        assert obs.shape == (4, 16, 16, 3)
        for _ in range(3):
            obs, rewards, terminated, truncated, infos = envs.step(np.full(4, 14))
        assert rewards.shape == (4,) and (rewards > 0).all()
        assert [e.address for e in envs.envs] == [servers.addresses[0]] * 2 + [servers.addresses[1]] * 2
        envs.close()


def test_async_vector_env(address):
    envs = make_vector_env(address, envs_per_server=2, asynchronous=True, image_size=16, observation="dict")
    obs, _ = envs.reset(seed=[1, 1])
    assert np.array_equal(obs["image"][0], obs["image"][1]), "same seed, same first frame"
    obs, rewards, *_ = envs.step(np.array([14, 31]))
    assert obs["prev_action"][0].argmax() == 14 and obs["prev_action"][1].argmax() == 31
    envs.close()


def test_env_fns_counts():
    assert len(env_fns(["a:1", "b:2"], envs_per_server=3)) == 6
    assert len(env_fns(None, num_envs=5)) == 5
    with pytest.raises(ValueError, match="make 4 envs"):
        env_fns(["a:1", "b:2"], envs_per_server=2, num_envs=3)
