"""Where an evaluation's episodes are played: a ``Backend`` protocol and a registry of implementations.

A backend takes the run's episode quotas (fixed up front by the runner, all of a scene's
episodes in one quota) and plays them with the one episode function of
``skena_bench.eval.episodes``; only who calls it differs. Its contract:

- every finished episode's record is appended to the sidecar exactly once, as it ends;
- ``on_record`` is called with each record, in the order they reach the sidecar;
- an episode whose player died or ran past a timeout is recorded as an error
  (``WorkerDied: ...`` / ``Timeout: ...``) and the run goes on;
- a failure outside any episode (the env or the agent cannot be built) raises ``RunError``.

Adding a backend is one module with a class that has ``run`` and one line in ``BACKENDS``; a
backend that needs an optional dependency checks for it when it is made (``make_backend``), which the
runner does before it writes anything.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

from skena_bench.errors import InvalidArgument, did_you_mean
from skena_bench.eval.config import EvalConfig

BACKENDS: dict[str, str] = {
    "local": "skena_bench.eval.backends.local:LocalBackend",
    "ray": "skena_bench.eval.backends.ray:RayBackend",
}
"""Backend name -> ``module:Class``, imported only when the backend is used."""


class Backend(Protocol):
    """Plays episode quotas; see the module docstring for the contract."""

    def run(
        self,
        config: EvalConfig,
        quotas: list[list[int]],
        sidecar: Path,
        episodes: Sequence[Any],
        on_record: Callable[[dict[str, Any]], None],
    ) -> None:
        """Play every index of ``quotas`` (``episodes`` is the split's episode list, for aborted records)."""


def check_backend(name: str) -> str:
    """``name`` if it is a registered backend, else an error listing them."""
    if name not in BACKENDS:
        raise InvalidArgument(
            f"unknown backend {name!r}.{did_you_mean(name, BACKENDS)} Backends: {', '.join(BACKENDS)}"
        )
    return name


def make_backend(name: str) -> Backend:
    """A new instance of the backend registered as ``name``."""
    module, _, cls = BACKENDS[check_backend(name)].partition(":")
    return getattr(importlib.import_module(module), cls)()
