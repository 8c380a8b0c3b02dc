"""Parallel rollouts for training: several SkeNa envs in subprocesses behind one vector interface."""

from __future__ import annotations

from functools import partial
from typing import Any, Literal

from skena_bench.env import SkeNaEnv

LEARNING_STACK = ("stable_baselines3", "torch")
"""Import names that come with the ``baselines`` extra, not with skena-bench itself."""


def make_vec_env(num_envs: int, backend: Literal["async", "sync", "sb3"] = "async", **env_kwargs: Any):
    """``num_envs`` SkeNa envs behind gymnasium's vector API (``async``: one process each, ``sync``: in process)
    or stable-baselines3's ``SubprocVecEnv`` (``sb3``). ``env_kwargs`` go to every ``SkeNaEnv``.

    Reset with a seed once (``vec.reset(seed=s)``); env i is then seeded with ``s + i``.
    """
    if num_envs < 1:
        raise ValueError("num_envs must be at least 1")
    make = partial(SkeNaEnv, **env_kwargs)
    if backend == "async":
        from gymnasium.vector import AsyncVectorEnv

        return AsyncVectorEnv([make] * num_envs, context="spawn")
    if backend == "sync":
        from gymnasium.vector import SyncVectorEnv

        return SyncVectorEnv([make] * num_envs)
    if backend == "sb3":
        try:
            from stable_baselines3.common.vec_env import SubprocVecEnv
        except ModuleNotFoundError as exc:
            missing = (exc.name or "").partition(".")[0]
            if missing not in LEARNING_STACK:
                raise
            raise ModuleNotFoundError(
                f"the 'sb3' backend needs {missing}, which is not installed; install the learning stack with "
                "`pip install \"skena-bench[baselines]\"`, or use the 'async' or 'sync' backend",
                name=missing,
            ) from exc

        return SubprocVecEnv([make] * num_envs, start_method="spawn")
    raise ValueError(f"unknown backend {backend!r}; choose 'async', 'sync' or 'sb3'")
