"""Vector envs of RallyEnvs over several game servers.

    envs = make_vector_env(["127.0.0.1:7001", "127.0.0.1:7002"], envs_per_server=4)
    obs, infos = envs.reset(seed=0)            # env i gets seed 0 + i

Without addresses, each env starts its own `rally game` (launcher.GameServers), stopped when
the vector env closes. `env_fns` gives the same envs as constructors, for other vector-env
classes (Stable-Baselines3's SubprocVecEnv, for example).
"""

from __future__ import annotations

from typing import Callable, List, Optional, Sequence, Union

import gymnasium as gym

from .env import RallyEnv


def env_fns(
    addresses: Optional[Union[str, Sequence[str]]] = None,
    *,
    num_envs: Optional[int] = None,
    envs_per_server: int = 1,
    **env_kwargs,
) -> List[Callable[[], RallyEnv]]:
    """One RallyEnv constructor per env: `envs_per_server` sessions on each address, in
    address order (env i uses address i // envs_per_server), or, with no addresses, `num_envs`
    envs with a server each. `env_kwargs` go to every RallyEnv."""
    if envs_per_server < 1:
        raise ValueError(f"envs_per_server must be at least 1, got {envs_per_server}")
    if addresses is None:
        count = 1 if num_envs is None else int(num_envs)
        if count < 1:
            raise ValueError(f"num_envs must be at least 1, got {count}")
        targets: List[Optional[str]] = [None] * count
    else:
        if isinstance(addresses, str):
            addresses = [addresses]
        addresses = list(addresses)
        if not addresses:
            raise ValueError("make_vector_env: the list of addresses is empty")
        targets = [a for a in addresses for _ in range(envs_per_server)]
        if num_envs is not None and int(num_envs) != len(targets):
            raise ValueError(
                f"num_envs={num_envs}, but {len(addresses)} address(es) x envs_per_server="
                f"{envs_per_server} make {len(targets)} envs"
            )

    def constructor(address: Optional[str]) -> Callable[[], RallyEnv]:
        return lambda: RallyEnv(address, **env_kwargs)

    return [constructor(a) for a in targets]


def make_vector_env(
    addresses: Optional[Union[str, Sequence[str]]] = None,
    *,
    num_envs: Optional[int] = None,
    envs_per_server: int = 1,
    asynchronous: bool = False,
    vector_kwargs: Optional[dict] = None,
    **env_kwargs,
) -> gym.vector.VectorEnv:
    """A gymnasium SyncVectorEnv (or, with asynchronous=True, an AsyncVectorEnv: one process
    per env, which pays off when the policy's side is light) of RallyEnvs; see env_fns."""
    fns = env_fns(addresses, num_envs=num_envs, envs_per_server=envs_per_server, **env_kwargs)
    cls = gym.vector.AsyncVectorEnv if asynchronous else gym.vector.SyncVectorEnv
    return cls(fns, **(vector_kwargs or {}))
