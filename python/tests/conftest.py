"""Shared fixtures: the rally binary and one `rally game` server for the whole run.

The integration tests need the rally binary: $RALLY_BIN, else target/debug/rally of this
repository (`cargo build -p rally`). Without it they are skipped, saying so.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def find_rally_bin():
    """(path, None) or (None, why it is missing)."""
    env = os.environ.get("RALLY_BIN")
    if env:
        if Path(env).is_file() and os.access(env, os.X_OK):
            return env, None
        return None, f"RALLY_BIN={env} is not an executable file (build it: cargo build -p rally)"
    debug = REPO / "target" / "debug" / "rally"
    if debug.is_file() and os.access(debug, os.X_OK):
        return str(debug), None
    return None, f"no rally binary: RALLY_BIN is unset and {debug} is missing (cargo build -p rally)"


@pytest.fixture(scope="session")
def rally_bin():
    path, why = find_rally_bin()
    if path is None:
        pytest.skip(why)
    return path


@pytest.fixture(scope="session")
def game_server(rally_bin):
    """One `rally game` (default stage coast) for the session's tests."""
    from rally_gym.launcher import GameServers

    with GameServers(1, track="coast", rally_bin=rally_bin, extra_args=["--max-connections", "64"]) as servers:
        yield servers


@pytest.fixture(scope="session")
def address(game_server):
    return game_server.addresses[0]
