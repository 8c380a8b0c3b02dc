"""Ray, the optional extra (``pip install skena-bench[ray]``): for runs and builds past one machine.

Nothing in skena_bench imports ``ray`` at import time; only what asks for the Ray backend calls
``require_ray`` here, which turns a missing install into an error naming the extra. ``ray_session``
connects (to the Ray this process already has, a cluster, or a Ray started for the one run), and
``ordered_map`` runs a function over items as Ray tasks, giving the results back in order.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from types import ModuleType
from typing import Any

from skena_bench.errors import ClusterUnreachable, MissingExtra, UserError

INSTALL = "pip install skena-bench[ray]"
"""The install command of the extra (quote the brackets in zsh: ``pip install 'skena-bench[ray]'``)."""


def require_ray(needed_by: str) -> ModuleType:
    """The ``ray`` module, or an error saying that ``needed_by`` needs it and how to install it."""
    try:
        import ray
    except ModuleNotFoundError as exc:
        if (exc.name or "").partition(".")[0] != "ray":
            raise
        raise MissingExtra(
            f"{needed_by} needs Ray, which is not installed; install the extra with `{INSTALL}` "
            "(in zsh: `pip install 'skena-bench[ray]'`), or use --backend local",
            name="ray",
        ) from None
    return ray


ADDRESS_FORMS = "auto, HOST:PORT or ray://HOST:PORT"


def check_address(address: str | None) -> str | None:
    """``address`` when it can name a Ray cluster (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``; None: a Ray local
    to the run), else ClusterUnreachable saying the forms, before any connection is tried (Ray can wait long on
    an address it cannot parse or reach)."""
    if address is None or address == "auto":
        return address
    rest = address.removeprefix("ray://")
    host, colon, port = rest.rpartition(":")
    valid_host = bool(host) and all(c.isalnum() or c in ".-_[]:" for c in host)
    if not colon or not valid_host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ClusterUnreachable(
            f"--address {address!r} is not a Ray cluster address; give {ADDRESS_FORMS} of the cluster's head "
            "(e.g. --address 10.0.0.5:6379), or leave --address out to start a Ray local to this run"
        )
    return address


@contextmanager
def ray_session(address: str | None, num_cpus: int, needed_by: str) -> Iterator[ModuleType]:
    """``ray``, connected for the block.

    A process already connected keeps its connection (and its Ray stays up after the block). Else
    ``address`` (``auto``: the cluster ``ray start`` started on this machine, or ``RAY_ADDRESS``;
    ``HOST:PORT``: that cluster's head) is joined, or with no address a Ray local to this run with
    ``num_cpus`` CPUs is started; either is shut down when the block ends.
    """
    check_address(address)
    ray = require_ray(needed_by)
    if ray.is_initialized():
        yield ray
        return
    quiet = {"include_dashboard": False, "logging_level": logging.WARNING}
    try:
        if address:
            ray.init(address=address, **quiet)
        else:
            ray.init(address="local", num_cpus=num_cpus, **quiet)
    except ConnectionError as exc:
        token = "authentication token" in str(exc.__cause__).lower()
        hint = (
            " The cluster asks for its authentication token: set RAY_AUTH_MODE=token and give the head's token "
            "(its ~/.ray/auth_token, or RAY_AUTH_TOKEN)."
            if token
            else ""
        )
        raise ClusterUnreachable(
            f"cannot connect to the Ray cluster at --address {address}: {exc}.{hint} Start one with `ray start "
            "--head` (then --address auto on that machine, or HOST:PORT of the head elsewhere), or leave --address "
            "out to start a Ray local to this run"
        ) from None
    try:
        yield ray
    finally:
        ray.shutdown()


def task_failure(ray: ModuleType, exc: BaseException) -> BaseException:
    """What to raise for a Ray task that failed with ``exc``: the task's own ``UserError`` as it was raised
    there, else ``exc`` itself (its message holds the remote traceback)."""
    if isinstance(exc, ray.exceptions.RayTaskError) and isinstance(exc.cause, UserError):
        return exc.cause
    return exc


def ordered_map(ray: ModuleType, fn: Callable[[Any], Any], items: Iterable[Any], in_flight: int) -> Iterator[Any]:
    """``fn(item)`` for each item, run as Ray tasks (one CPU each, at most ``in_flight`` submitted at once),
    yielded in the order of ``items``. ``fn`` must be a module-level function (the workers import it)."""
    remote = ray.remote(num_cpus=1)(fn)
    queue: deque = deque()
    pending = iter(items)

    def submit() -> None:
        for item in pending:
            queue.append(remote.remote(item))
            return

    for _ in range(max(1, in_flight)):
        submit()
    try:
        while queue:
            try:
                result = ray.get(queue.popleft())
            except ray.exceptions.RayError as exc:
                raise task_failure(ray, exc) from None
            submit()
            yield result
    finally:
        for ref in queue:
            ray.cancel(ref, force=True)
