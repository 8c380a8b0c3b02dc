"""The Ray backend: each episode quota a Ray task, on this machine or across a cluster.

A quota's task plays it on whichever node Ray picks with the local backend's machinery (a supervised
worker process, so an agent error, a timeout or a dead worker process is recorded there exactly as
locally) and streams every finished record back as it ends; this process appends it to the sidecar.
A task lost as a whole (its Ray worker killed, its node gone) has the rest of its quota played by a new
task: the episode it was in the middle of is played again from its start, which gives the same record,
since an episode's seed depends only on its index.

Every node needs skena-bench (with the agent's code, its checkpoint and any ``--data`` at the same paths)
installed as on this machine; ``--record`` pictures are written on the node that plays the episode.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from skena_bench.cluster import ray_session, require_ray, task_failure
from skena_bench.errors import RunError
from skena_bench.eval.backends.local import LocalBackend
from skena_bench.eval.config import EvalConfig
from skena_bench.eval.sidecar import append_line

LOST_IN_A_ROW = 3
"""Tasks of one quota lost one after another, none streaming a record, before the run stops."""


def play_on_node(config: EvalConfig, quota: list[int], episodes: Mapping[int, Any]) -> Iterator[dict[str, Any]]:
    """The Ray task of one quota: its records, each yielded (streamed to the driver) as it ends."""
    base = node_folder()
    base.mkdir(exist_ok=True)
    _remove_orphans(base)
    with tempfile.TemporaryDirectory(prefix=f"{os.getpid()}-", dir=base) as tmp:
        side = Path(tmp) / "quota.partial.jsonl"  # the node's own sidecar, read by the local machinery
        side.touch()
        with closing(LocalBackend().play(config, [quota], side, episodes)) as records:
            for record in records:
                yield record
                if record["error"] and config.fail_fast:
                    return  # the driver stops the run; play nothing more (locally its worker stops on its own)


def node_folder() -> Path:
    """Where the tasks on this node keep their sidecars (a folder per task, named after its Ray worker's pid)."""
    return Path(tempfile.gettempdir()) / f"skena-bench-ray-{os.getuid()}"


def _remove_orphans(base: Path) -> None:
    """Remove the folders of tasks whose Ray worker was killed (cancelled, or lost) before it could."""
    for folder in base.iterdir():
        pid = folder.name.partition("-")[0]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


@dataclass
class _Quota:
    left: list[int]
    """Indices of the quota whose record has not come back yet, in order."""
    lost: int = 0
    """Tasks lost in a row without a record coming back."""


class RayBackend:
    """One Ray task per quota, records streamed back and appended here (the contract of
    ``skena_bench.eval.backends``); ``config.address`` picks the cluster (see ``skena_bench.cluster``)."""

    def __init__(self) -> None:
        self.ray = require_ray("--backend ray")

    def run(
        self,
        config: EvalConfig,
        quotas: list[list[int]],
        sidecar: Path,
        episodes: Sequence[Any],
        on_record: Callable[[dict[str, Any]], None],
    ) -> None:
        """Play ``quotas``, one Ray task each, until every index has its record in ``sidecar``."""
        with ray_session(config.address, config.workers, "--backend ray") as ray:
            remote = ray.remote(num_cpus=1, max_retries=0)(play_on_node)  # a lost task is replayed below
            self._running: dict[Any, _Quota] = {}

            def submit(quota: _Quota) -> None:
                self._running[remote.remote(config, list(quota.left), {i: episodes[i] for i in quota.left})] = quota

            self._submit = submit
            for q in quotas:
                if q:
                    submit(_Quota(list(q)))
            try:
                while self._running:
                    ready, _ = ray.wait(list(self._running), num_returns=1, timeout=1.0)
                    for task in ready:
                        record = self._next(task)
                        if record is not None:
                            append_line(sidecar, record)
                            on_record(record)
            finally:
                self._stop(sidecar)

    def _next(self, task) -> dict[str, Any] | None:
        """The task's next record (None when it ended, or was lost and its quota resubmitted)."""
        ray, quota = self.ray, self._running[task]
        try:
            record = ray.get(next(task))
        except StopIteration:
            del self._running[task]
            if quota.left:  # cannot happen unless a task skips episodes: never leave one unplayed silently
                raise RunError(f"a Ray task ended with episodes {quota.left} unplayed") from None
            return None
        except ray.exceptions.RayTaskError as exc:
            raise task_failure(ray, exc) from None
        except ray.exceptions.RayError as exc:  # the task's worker or node was lost
            del self._running[task]
            quota.lost += 1
            if quota.lost >= LOST_IN_A_ROW:
                raise RunError(
                    f"the Ray task playing episodes {quota.left[:5]}{'...' if len(quota.left) > 5 else ''} was lost "
                    f"{LOST_IN_A_ROW} times in a row before it finished an episode (last: {type(exc).__name__}); "
                    "the finished episodes are kept: check the cluster, then rerun with --resume"
                ) from None
            self._submit(quota)
            return None
        quota.lost = 0
        quota.left.remove(record["index"])
        return record

    def _stop(self, sidecar: Path) -> None:
        """Keep what already came back from tasks still running (the run is stopping early), then cancel them."""
        ray = self.ray
        for task in self._running:
            try:
                while ray.wait([task], num_returns=1, timeout=0)[0]:
                    append_line(sidecar, ray.get(next(task)))
            except (StopIteration, ray.exceptions.RayError):
                pass
            ray.cancel(task, force=True)
