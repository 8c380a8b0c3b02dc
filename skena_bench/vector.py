"""Parallel rollouts for training: several SkeNa envs behind one vector interface, in process or in subprocesses.

    from skena_bench.vector import make_vec_env

    if __name__ == "__main__":  # needed with the subprocess backends ("async", "sb3"), see make_vec_env
        vec = make_vec_env(2, "sb3-dummy", seed=0, renderer="fast", resolution=64, sketch_size=64)

``BACKENDS`` names the four ways to run the envs; ``SubEnvResets`` is what each env does on its resets.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from typing import Any, Literal

import gymnasium as gym

from skena_bench.env import SkeNaEnv

LEARNING_STACK = ("stable_baselines3", "torch")
"""Import names that come with the ``baselines`` extra, not with skena-bench itself."""


@contextmanager
def learning_stack(needed_by: str, instead: str = "") -> Iterator[None]:
    """Turns a missing torch or stable-baselines3 import inside the block into an error saying how to install it.

    ``needed_by`` names what needs it (``"the 'sb3' backend"``), ``instead`` is an optional way around it
    (``", or use the 'sync' backend"``). Any other missing module is re-raised as it is.
    """
    try:
        yield
    except ModuleNotFoundError as exc:
        missing = (exc.name or "").partition(".")[0]
        if missing not in LEARNING_STACK:
            raise
        raise ModuleNotFoundError(
            f"{needed_by} needs {missing}, which is not installed; install the learning stack with "
            f'`pip install "skena-bench[baselines]"`{instead}',
            name=missing,
        ) from exc


class SubEnvResets(gym.Wrapper):
    """Sub-env ``index`` of ``count`` in a vector env, as its resets see it.

    Its first reset is seeded with ``seed + index`` when ``seed`` is given and the reset brings no seed of its own.
    On a val split its resets play the split's episodes ``index, index + count, index + 2 * count, ...`` (wrapping
    around at the end), so that the sub-envs share the split out between them instead of all playing it in the same
    order. A reset that names its episode (``options={"episode": ...}`` or ``{"episode_index": i}``) plays that one
    and leaves the slice where it was. Other splits and other envs only get the seed.
    """

    def __init__(self, env: gym.Env, index: int, count: int, seed: int | None = None):
        super().__init__(env)
        if not 0 <= index < count:
            raise ValueError(f"sub-env index {index} outside 0..{count - 1}")
        self.index, self.count = index, count
        self._first_seed = None if seed is None else seed + index
        base = env.unwrapped
        on_val_split = isinstance(base, SkeNaEnv) and base.split is not None and base.split.is_val
        self._split_size = len(base.dataset.split(base.split)) if on_val_split else None
        self._next = index

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seed = self._first_seed
        self._first_seed = None
        options = dict(options or {})
        if self._split_size is not None and "episode" not in options and "episode_index" not in options:
            options["episode_index"] = self._next % self._split_size
            self._next += self.count
        return self.env.reset(seed=seed, options=options)


EnvWrapper = Callable[[gym.Env], gym.Env]
EnvFactory = Callable[[], gym.Env]


def _sb3_dummy(fns: list[EnvFactory]):
    with learning_stack("the 'sb3-dummy' backend", ", or use the 'sync' backend"):
        from stable_baselines3.common.vec_env import DummyVecEnv
    return DummyVecEnv(fns)


def _sb3_subprocesses(fns: list[EnvFactory]):
    with learning_stack("the 'sb3' backend", ", or use the 'async' or 'sync' backend"):
        from stable_baselines3.common.vec_env import SubprocVecEnv
    return SubprocVecEnv(fns, start_method="spawn")


@dataclass(frozen=True)
class VecBackend:
    """One way to run the envs of a vector env."""

    build: Callable[[list[EnvFactory]], Any]
    """Makes the vector env from one env factory per env."""
    in_process: bool
    """True when the envs step in the calling process, one after the other; else each in its own subprocess."""
    sb3: bool
    """True for a stable-baselines3 VecEnv (its envs get SB3's Monitor), else a gymnasium VectorEnv."""


BACKENDS: dict[str, VecBackend] = {
    "sync": VecBackend(gym.vector.SyncVectorEnv, in_process=True, sb3=False),
    "async": VecBackend(partial(gym.vector.AsyncVectorEnv, context="spawn"), in_process=False, sb3=False),
    "sb3": VecBackend(_sb3_subprocesses, in_process=False, sb3=True),
    "sb3-dummy": VecBackend(_sb3_dummy, in_process=True, sb3=True),
}
"""The backends of ``make_vec_env`` by name."""
Backend = Literal["sync", "async", "sb3", "sb3-dummy"]


def _sub_env(
    make: EnvFactory, wrappers: Sequence[EnvWrapper], index: int, count: int, seed: int | None, monitor: bool
) -> gym.Env:
    env: gym.Env = SubEnvResets(make(), index, count, seed)
    if monitor:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env)
    for wrap in wrappers:
        env = wrap(env)
    return env


def make_vec_env(
    num_envs: int,
    backend: Backend = "async",
    env_fn: EnvFactory | None = None,
    wrappers: Sequence[EnvWrapper] = (),
    seed: int | None = None,
    **env_kwargs: Any,
):
    """``num_envs`` envs behind one vector interface: gymnasium's ``SyncVectorEnv`` (``sync``, in process) or
    ``AsyncVectorEnv`` (``async``, one subprocess per env), or stable-baselines3's ``DummyVecEnv`` (``sb3-dummy``, in
    process) or ``SubprocVecEnv`` (``sb3``, one subprocess per env; both need ``pip install "skena-bench[baselines]"``).

    Each env is ``env_fn()`` (a callable without arguments; lambdas and closures are fine, they travel by
    cloudpickle) or else ``SkeNaEnv(**env_kwargs)`` (``env_spec=EnvSpec(...)``, or the settings of one). Then, in
    this order: ``SubEnvResets`` (its seed and, on a val split, its slice of the split's episodes: env i of n plays
    episodes i, i + n, i + 2n, ...); for the SB3 backends SB3's ``Monitor``, right on the env as in SB3's own
    ``make_vec_env``, so that SB3 logs ``ep_rew_mean`` and ``ep_len_mean`` of the env's own reward; then each of
    ``wrappers`` (callables taking an env and returning one).

    ``seed``: env i's first reset is seeded with ``seed + i``; ``vec.reset(seed=s)`` (gymnasium) or ``vec.seed(s)``
    (SB3) does the same at any later reset. Without it every env draws its own entropy.

    On two cores, prefer the in-process backends: with long episodes they step 1.4-2.7x faster than the subprocess
    ones, which only draw level when short episodes make resets the main cost, and under PPO, whose learner needs a
    core, two in-process envs beat two subprocesses (``python benchmarks/bench_training.py`` measures all four). The
    subprocess backends start their workers with ``spawn``, never ``fork`` (a forked
    PyBullet client, numba or torch thread pool is not safe), and spawn re-imports the main module in every worker:
    a script must build the vector env under ``if __name__ == "__main__":``, or each worker runs the script again and
    multiprocessing stops with "An attempt has been made to start a new process before the current process has
    finished its bootstrapping phase".
    """
    if num_envs < 1:
        raise ValueError(f"num_envs={num_envs}; give at least 1")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose {', '.join(repr(b) for b in BACKENDS)}")
    if env_fn is not None and env_kwargs:
        raise TypeError(
            f"give env_fn or SkeNaEnv keyword arguments, not both (got env_fn and {', '.join(sorted(env_kwargs))}); "
            "put the arguments inside env_fn"
        )
    if not all(callable(w) for w in wrappers):
        raise TypeError("wrappers must be callables that take an env and return an env, e.g. gymnasium wrapper classes")
    make = env_fn if env_fn is not None else partial(SkeNaEnv, **env_kwargs)
    chosen = BACKENDS[backend]
    return chosen.build(
        [partial(_sub_env, make, tuple(wrappers), i, num_envs, seed, chosen.sb3) for i in range(num_envs)]
    )
