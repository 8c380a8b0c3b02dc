"""Ray, the optional extra (``pip install skena-bench[ray]``): for runs and builds past one machine.

Nothing in skena_bench imports ``ray`` at import time; only what asks for the Ray backend calls
``require_ray`` here, which turns a missing install into an error naming the extra. ``ray_session``
connects (to the Ray this process already has, a cluster, or a Ray started for the one run), and
``ordered_map`` runs a function over items as Ray tasks, giving the results back in order.
"""

from __future__ import annotations

import logging
import os
import re
import socket
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from types import ModuleType
from typing import Any

from skena_bench.errors import ClusterUnreachable, InvalidArgument, MissingExtra, UserError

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


RAY_CONNECT_TIMEOUT = 10.0
"""Seconds to wait for the head at ``--address HOST:PORT`` to take a TCP connection before calling it unreachable
(Ray itself retries an absent head for many minutes)."""
RAY_CONNECT_TRIES = "RAY_gcs_server_port_wait_time_s"
"""Ray's own budget for joining a cluster: attempts (each up to about 40 s) before it gives up on the head."""
_RAY_ADDRESS = re.compile(r"(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(?P<port>[0-9]{1,5})")


def check_address(address: str | None) -> tuple[str, int] | None:
    """``(host, port)`` of a ``HOST:PORT`` Ray address, None for ``auto`` or no address (a Ray local to the run);
    InvalidArgument for anything else, before any connection is tried."""
    if address is None or address == "auto":
        return None
    match = _RAY_ADDRESS.fullmatch(address)
    if match is None or not 0 < int(match["port"]) < 65536:
        raise InvalidArgument(f"--address {address!r} is not a Ray cluster's address: give auto (the cluster `ray "
                              "start` started on this machine) or HOST:PORT of its head, e.g. 10.0.0.5:6379, or "
                              "leave --address out to start a Ray local to this run")  # fmt: skip
    return match["host"].strip("[]"), int(match["port"])


def check_reachable(address: str, host: str, port: int, timeout: float = RAY_CONNECT_TIMEOUT) -> None:
    """ClusterUnreachable unless something at ``host:port`` takes a TCP connection within ``timeout`` seconds."""
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        why = "no answer" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
        raise ClusterUnreachable(
            f"cannot connect to the Ray cluster at --address {address}: {why} (waited up to {timeout:.0f} s). Start "
            "one with `ray start --head` (then --address auto on that machine, or HOST:PORT of the head elsewhere), "
            "or leave --address out to start a Ray local to this run"
        ) from None


@contextmanager
def _connect_budget(address: str | None) -> Iterator[None]:
    """While joining the cluster at ``address``: one connection attempt (about 40 s) instead of Ray's 20, unless
    the environment sets ``RAY_gcs_server_port_wait_time_s`` itself (Ray reads it as it joins a head)."""
    if address is None or RAY_CONNECT_TRIES in os.environ:
        yield
        return
    os.environ[RAY_CONNECT_TRIES] = "1"
    try:
        yield
    finally:
        os.environ.pop(RAY_CONNECT_TRIES, None)


@contextmanager
def ray_session(address: str | None, num_cpus: int, needed_by: str) -> Iterator[ModuleType]:
    """``ray``, connected for the block.

    A process already connected keeps its connection (and its Ray stays up after the block). Else
    ``address`` (``auto``: the cluster ``ray start`` started on this machine, or ``RAY_ADDRESS``;
    ``HOST:PORT``: that cluster's head) is joined, or with no address a Ray local to this run with
    ``num_cpus`` CPUs is started; either is shut down when the block ends.
    """
    head = check_address(address)
    if head is not None:
        check_reachable(address, *head)
    ray = require_ray(needed_by)
    if ray.is_initialized():
        yield ray
        return
    quiet = {"include_dashboard": False, "logging_level": logging.WARNING}
    try:
        if address:
            with _connect_budget(address):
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
