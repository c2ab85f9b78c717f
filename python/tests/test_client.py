"""GameClient and GameServers against a real `rally game` (skipped without the rally binary)."""

from __future__ import annotations

import socket

import pytest

from rally_gym.client import GameClient
from rally_gym.errors import GameConnectionError, GameError
from rally_gym.launcher import GameServers, LauncherError, find_rally_binary
from rally_gym.rewards import telemetry_reward


def test_hello_welcome_reset_step(address):
    with GameClient(address, stage="coast", width=32, height=24, seed=7) as game:
        w = game.welcome
        assert (w.protocol_version, w.stage, w.action_classes) == (1, "coast", 32)
        assert (w.image_width, w.image_height, w.frame_rate_hz) == (32, 24, 30.0)
        assert w.stage_length_m > 0 and w.checkpoints_m[0] == 0.0
        assert game._sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
        obs = game.reset()
        assert obs.frame == 0 and not obs.done and len(obs.image) == 32 * 24 * 3
        assert len(obs.frames) == 0
        one = game.step(14)  # class 14: straight ahead, full gas
        assert one.frame == 1 and len(one.frames) == 1
        four = game.step(14, repeat=4)
        assert four.frame == 5 and len(four.frames) == 4
        assert four.frames[-1] == four.telemetry
        controls = game.step((0.0, 1.0, 0.0, 0.0), repeat=2)
        assert controls.frame == 7 and controls.telemetry.speed_mps > 0
        again = game.reset("checkpoint", 1)
        assert again.frame == 0 and again.telemetry.checkpoint == 1


def test_same_seed_same_frames(address):
    def drive(seed):
        with GameClient(address, width=16, height=16, seed=seed, respawn="random-checkpoint") as game:
            obs = [game.reset()]
            for cls in (14, 14, 5, 23, 31):
                obs.append(game.step(cls, repeat=3))
            return [(o.image, o.telemetry.SerializeToString()) for o in obs]

    assert drive(11) == drive(11)
    assert drive(11) != drive(12)


def test_server_errors_surface_as_game_errors(address):
    with pytest.raises(GameError) as err:
        GameClient(address, stage="no-such-stage")
    assert err.value.code == "ERROR_CODE_UNKNOWN_STAGE"
    assert "no-such-stage" in err.value.message and address in str(err.value)

    with pytest.raises(GameError) as err:
        GameClient(address, width=8, height=8)
    assert err.value.code == "ERROR_CODE_INVALID_ARGUMENT"

    game = GameClient(address, width=16, height=16)
    with pytest.raises(GameError) as err:
        game.step(3)
    assert err.value.code == "ERROR_CODE_UNEXPECTED_MESSAGE"
    # Every error is final: the connection is gone.
    with pytest.raises(GameConnectionError):
        game.reset()

    game = GameClient(address, width=16, height=16)
    game.reset()
    with pytest.raises(GameError) as err:
        game.step(40)
    assert err.value.code == "ERROR_CODE_INVALID_CONTROL"

    game = GameClient(address, width=16, height=16)
    game.reset()
    with pytest.raises(GameError) as err:
        game.step((2.0, 0.0, 0.0, 0.0))
    assert err.value.code == "ERROR_CODE_INVALID_CONTROL" and "steering" in err.value.message


def test_local_checks_before_sending(address):
    with GameClient(address, width=16, height=16) as game:
        game.reset()
        with pytest.raises(ValueError, match="repeat 65"):
            game.step(1, repeat=65)
        with pytest.raises(ValueError, match="not all finite"):
            game.step((float("nan"), 0, 0, 0))
        with pytest.raises(ValueError, match="4 values"):
            game.step((0.0, 1.0))
        assert game.step(1).frame == 1  # still usable


def test_rewards_from_the_frames(address):
    with GameClient(address, width=16, height=16, seed=3) as game:
        game.reset()
        total = 0.0
        for _ in range(10):
            obs = game.step(14, repeat=4)
            total += sum(telemetry_reward("ours", t) for t in obs.frames)
        assert total > 0, "full gas straight ahead earns something"


def test_launcher_starts_and_stops_servers(rally_bin):
    with GameServers(2, rally_bin=rally_bin, track="snow") as servers:
        assert len(set(servers.addresses)) == 2
        for address in servers.addresses:
            with GameClient(address, width=16, height=16) as game:
                assert game.welcome.stage == "snow"
        procs = list(servers.processes)
    assert all(p.poll() is not None for p in procs)


def test_launcher_names_what_is_missing(rally_bin, tmp_path, monkeypatch):
    with pytest.raises(LauncherError, match="/no/such/rally"):
        GameServers(1, rally_bin="/no/such/rally")
    monkeypatch.setenv("RALLY_BIN", str(tmp_path / "missing"))
    with pytest.raises(LauncherError, match=r"\$RALLY_BIN=.*missing"):
        find_rally_binary()
    monkeypatch.setenv("RALLY_BIN", rally_bin)
    assert find_rally_binary() == rally_bin
    # A server that dies at start: its output is in the error.
    with pytest.raises(LauncherError) as err:
        GameServers(1, rally_bin=rally_bin, track="no-such-stage")
    assert "exited with status" in str(err.value) and "no-such-stage" in str(err.value)
