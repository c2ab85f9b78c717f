"""rally_gym: the rally driving game as a Gymnasium environment (docs/python.md).

    import gymnasium, rally_gym
    env = gymnasium.make("Rally-v0", address="127.0.0.1:7001")   # or without: starts `rally game`

Modules: env (RallyEnv), vector (make_vector_env), launcher (GameServers), client
(GameClient, the rally.game.v1 protocol), framing, rewards (the paper's four), errors,
controls (the 32 control classes), serve (any Gymnasium env served over rally.game.v1).
"""

from __future__ import annotations

import gymnasium as _gym

from .errors import GameConnectionError, GameError, GameTimeout, ProtocolError, RallyError

__version__ = "0.1.0"


def __getattr__(name):
    # Lazy, so that `import rally_gym` stays light and a module's import errors show where used.
    if name == "RallyEnv":
        from .env import RallyEnv

        return RallyEnv
    if name == "make_vector_env":
        from .vector import make_vector_env

        return make_vector_env
    if name == "GameServers":
        from .launcher import GameServers

        return GameServers
    if name == "GameClient":
        from .client import GameClient

        return GameClient
    raise AttributeError(f"module 'rally_gym' has no attribute {name!r}")


if "Rally-v0" not in _gym.registry:
    _gym.register(id="Rally-v0", entry_point="rally_gym.env:RallyEnv")
# The tiny pixel game of the tests (rally_gym.tiny registers the same id on import).
if "rally_gym/Tiny-v0" not in _gym.registry:
    _gym.register(id="rally_gym/Tiny-v0", entry_point="rally_gym.tiny:TinyEnv")

__all__ = [
    "RallyEnv",
    "make_vector_env",
    "GameServers",
    "GameClient",
    "RallyError",
    "ProtocolError",
    "GameError",
    "GameConnectionError",
    "GameTimeout",
]
