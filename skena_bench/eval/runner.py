"""The benchmark runner: an agent on a split, per-episode records first, aggregates after.

Episodes are dealt to workers up front, all of a scene's episodes to one quota (so each
world is built once), so no worker races ahead on short episodes; an episode's agent
seed depends only on its index, so the aggregates do not depend on the number of
workers or on the backend that plays them (``skena_bench.eval.backends``).

Before the first episode the runner checks the data against its manifest, the agent,
the output path, and takes the output's lock; then a backend plays the quotas, every
finished episode reaching the sidecar as it ends, so a killed run resumes
(``resume=True``) without losing a finished episode. The results file is written once,
atomically, at the end.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import stat
import subprocess
import sys
import tempfile
from dataclasses import asdict
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from tqdm import tqdm

import skena_bench
from skena_bench.agents import AgentInfo, is_privileged
from skena_bench.config import TASK_VERSION
from skena_bench.dataset.store import Dataset
from skena_bench.errors import RunError, RunInterrupted, UserError
from skena_bench.eval.agent_process import AgentProcess
from skena_bench.eval.backends import Backend, make_backend
from skena_bench.eval.config import EvalConfig
from skena_bench.eval.schema import (
    SCHEMA_VERSION,
    AgentBlock,
    BenchmarkBlock,
    DatasetBlock,
    EpisodeRecord,
    ResultsFile,
    RunBlock,
    TaskBlock,
    recompute_aggregates,
    record_mismatch,
    validate,
)
from skena_bench.eval.sidecar import (
    SidecarChanged,
    append_line,
    lock_path,
    output_lock,
    read_sidecar,
    sidecar_path,
    write_sidecar,
)

__all__ = ["EvalConfig", "RunError", "RunInterrupted", "lock_path", "read_sidecar", "run_eval", "sidecar_path"]

PACKAGES = ("numpy", "scipy", "pybullet", "gymnasium", "opencv-python-headless", "scikit-fmm", "torch", "pandas")


def quotas_by_scene(pending: list[int], scene_of: dict[int, str], workers: int) -> list[list[int]]:
    """Episode indices per worker, fixed before anything runs.

    All episodes of a scene go to the same worker, one scene after another, so each
    worker builds each of its worlds once; scenes are dealt, in order of first
    appearance, to the worker with the fewest episodes so far.
    """
    by_scene: dict[str, list[int]] = {}
    for i in pending:
        by_scene.setdefault(scene_of[i], []).append(i)
    quotas: list[list[int]] = [[] for _ in range(max(1, workers))]
    for indices in by_scene.values():
        min(quotas, key=len).extend(indices)
    return quotas


def _git_commit() -> str | None:
    try:
        root = Path(skena_bench.__file__).resolve().parent.parent
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if out.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()  # fmt: skip
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def _environment() -> dict[str, Any]:
    packages = {}
    for name in PACKAGES:
        try:
            packages[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            packages[name] = None
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "packages": packages,
        "git_commit": _git_commit(),
    }


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_json_atomic(data: dict[str, Any], path: Path) -> Path:
    """Write JSON through a temporary file and a rename: a crash never leaves half a file.

    The file gets the permissions any new file gets under the umask (mkstemp alone would make it 0600).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)
    return path


def _probe_agent(config: EvalConfig) -> tuple[AgentInfo, EvalConfig]:
    """The agent's description and the config with its sizes, building it once here, in a process of its own
    under ``--init-timeout``, so a bad name, checkpoint or constructor fails before any work. Whether it is
    privileged is the registry's word (``agents.is_privileged``), never the agent's."""
    agent = AgentProcess(config.agent, config.checkpoint, config.init_timeout)
    try:
        info, wants = agent.info, agent.wants
    finally:
        agent.close()
    if not isinstance(info, AgentInfo):
        raise RunError(f"agent {config.agent!r}: its process described it as {type(info).__name__}, not AgentInfo")
    return dataclasses.replace(info, privileged=is_privileged(config.agent)), config.for_agent(wants)


def _check_output(path: Path, overwrite: bool) -> None:
    """RunError unless ``path`` can be a results file: not a directory, in a directory we can write, and when
    it exists, a regular file (``--overwrite`` replaces results files, never a device, a FIFO or a link's
    target)."""
    if path.is_dir():
        raise RunError(f"--out {path} is a directory; give a file name, e.g. {path / 'results.json'}")
    if path.is_symlink() or (path.exists() and not stat.S_ISREG(path.lstat().st_mode)):
        what = "a symbolic link" if path.is_symlink() else "not a regular file"
        raise RunError(f"--out {path} exists and is {what}; results replace only a regular file, choose another "
                       "--out")  # fmt: skip
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"cannot create {path.parent} for the results: {exc.strerror}; choose another --out") from None
    if not os.access(path.parent, os.W_OK):
        raise RunError(f"cannot write to {path.parent}; choose another --out")


def _resume_mismatch(found: dict[str, Any], expected: dict[str, Any]) -> str:
    diffs = []
    for key in sorted(set(found) | set(expected)):
        a, b = found.get(key), expected.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += [f"{key}.{k}: {a.get(k)!r} then, {b.get(k)!r} now" for k in sorted(set(a) | set(b))
                      if a.get(k) != b.get(k)]  # fmt: skip
        elif a != b:
            diffs.append(f"{key}: {a!r} then, {b!r} now")
    return "; ".join(diffs)


def _selected_episodes(config: EvalConfig, view) -> tuple[list[int], dict[str, Any] | None]:
    """The split indices the run plays, in order, and with ``--user-sketches`` the results file's record of them.

    All of the split, or only the episodes with a stored user sketch; then its first ``--episodes`` N.
    """
    import hashlib

    from skena_bench.sketch.user import stored_user_sketches

    total = len(view)
    user_block = None
    if config.user_sketches is None:
        selected = list(range(total))
    else:
        stored = stored_user_sketches(config.user_sketches, config.split)
        index = {e.episode_id: i for i, e in enumerate(view.episodes)}
        if not stored:
            store, split = config.user_sketches, config.split
            raise RunError(f"no user sketches for {split} in {store}; draw some with "
                           f"`skena-bench draw --split {split} --episode N --store {store}`")  # fmt: skip
        strangers = sorted(set(stored) - set(index))
        if strangers:
            raise RunError(f"{Path(config.user_sketches) / config.split} holds sketches of {len(strangers)} episodes "
                           f"that {config.split} does not have ({', '.join(strangers[:3])}); remove them")  # fmt: skip
        selected = sorted(index[e] for e in stored)
    if config.episodes is not None:
        if not 1 <= config.episodes <= len(selected):
            which = f" (the episodes with a user sketch in {config.user_sketches})" if config.user_sketches else ""
            raise RunError(f"--episodes {config.episodes} is outside 1..{len(selected)} for {config.split}{which}")
        selected = selected[: config.episodes]
    if config.user_sketches is not None:
        ids = [view.episodes[i].episode_id for i in selected]
        digest = hashlib.sha256("".join(f"{e} {stored[e]}\n" for e in ids).encode()).hexdigest()
        user_block = {"store": str(config.user_sketches), "episodes": len(selected), "sha256": digest}
    return selected, user_block


def run_eval(config: EvalConfig, progress: bool = True) -> tuple[ResultsFile, Path]:
    """Evaluate; (results, path). Raises RunError when the run cannot start or stopped early."""
    config.check()
    backend = make_backend(config.backend)  # a backend's missing dependency fails here, before any work
    dataset = Dataset(config.data)
    view = dataset.split(config.split)
    selected, user_block = _selected_episodes(config, view)
    n = len(selected)
    task = config.task_config()
    if dataset.manifest.task_version == "1" and not task.heading_given:
        raise RunError(f"{dataset.version}'s sketches show the start heading (a task v1 dataset); task "
                       f"v{task.version} shows the markers only: give --task-version 1")  # fmt: skip
    data_check = dataset.check_split(config.split)
    if data_check.modified and not config.allow_modified_data:
        listed = ", ".join(str(dataset.root / f) for f in data_check.modified[:3])
        more = f" and {len(data_check.modified) - 3} more" if len(data_check.modified) > 3 else ""
        raise RunError(
            f"the data of {config.split} does not match its manifest: {listed}{more} "
            f"{'differs from its' if len(data_check.modified) == 1 else 'differ from their'} sha256. "
            "Restore the dataset (`skena-bench dataset verify` names every file), or pass --allow-modified-data "
            "to run anyway with results marked not comparable"
        )
    given = config.task_version
    agent_info, config = _probe_agent(config)
    if config.task_version != given:  # the agent plays another task version than the dataset's: it was chosen
        task = config.task_config()
        if dataset.manifest.task_version == "1" and not task.heading_given:
            raise RunError(f"the agent plays task v{task.version} only, and {dataset.version}'s sketches show the "
                           "start heading (a task v1 dataset): give a dataset made for task v2")  # fmt: skip
        if progress:
            print(f"note: {config.agent} plays task v{task.version} only, so this run plays task v{task.version}"
                  + (" (the heading arrow drawn on each sketch)" if task.heading_given else "")
                  + f"; its results rank on task v{task.version}'s table", file=sys.stderr)  # fmt: skip
    elif progress and config.task_version is None and task.version != TASK_VERSION:
        print(f"note: {dataset.version} is a task v{task.version} dataset, so this run plays task v{task.version} "
              f"(the default task, v{TASK_VERSION}, needs a dataset made for it)", file=sys.stderr)  # fmt: skip
    config = config.for_data(dataset)
    path = config.results_path()
    _check_output(path, config.overwrite)
    identity = {**config.identity(), "agent_code": agent_info.code_identity(), "split_hash": data_check.split_hash}
    if user_block is not None:  # a drawing changed or added since the run began makes it another run
        identity["user_sketches_sha256"] = user_block["sha256"]
    with output_lock(path):
        if path.exists() and not config.overwrite:
            raise RunError(f"{path} already exists; pass --overwrite to replace it or --out to write elsewhere")
        side = sidecar_path(path)
        header, done = read_sidecar(side, repair=True)
        if done:
            if not config.resume:
                raise RunError(f"a partial run is saved in {side}; pass --resume to continue it, or delete the file")
            # a sidecar written before sketch_shuffle, rgb and user_sketches existed holds plain depth-only episodes
            old = {"sketch_shuffle": False, "rgb": False, "user_sketches": None}
            found = {**old, **header["header"]} if header else None
            if found is None or found != identity:
                what = _resume_mismatch(found, identity) if found else "it has no header"
                raise RunError(
                    f"{side} belongs to a different run ({what}); resume it with the same agent code, checkpoint, "
                    "data and settings, or delete it to start afresh"
                )
        else:  # nothing finished yet: start afresh
            header = None
            side.unlink(missing_ok=True)
        started = header["start_time"] if header else datetime.now(timezone.utc).isoformat()
        facts = _RunFacts(config, dataset, data_check, agent_info, user_block, started, resumed=bool(done))
        if done:
            _check_sidecar_records(done, view, config, side, facts)
        if header is None:
            append_line(side, {"header": identity, "start_time": started})
        try:
            records = _play(config, backend, view, selected, done, side, agent_info, progress)
        except SidecarChanged as exc:  # write back what this run finished, so that nothing is lost
            write_sidecar(side, {"header": identity, "start_time": started}, exc.records)
            raise RunError(
                f"{exc}. The run stopped; the {len(exc.records)} episodes it had finished were written back to "
                f"{side}: rerun with --resume to go on (if an agent wrote there, it is the agent's doing)"
            ) from None
        results = facts.results(records, requested=n)
        validate(results)
        write_json_atomic(results, path)
        side.unlink()
    return results, path


@dataclasses.dataclass(frozen=True)
class _RunFacts:
    """What a run's results file says besides its records."""

    config: EvalConfig
    dataset: Dataset
    data_check: Any
    agent_info: AgentInfo
    user_block: dict[str, Any] | None
    started: str
    resumed: bool

    def results(self, records: list[EpisodeRecord], requested: int) -> ResultsFile:
        """The results file of ``records`` (not yet validated)."""
        config, dataset, data_check, user_block = self.config, self.dataset, self.data_check, self.user_block
        return ResultsFile(
            schema_version=SCHEMA_VERSION,
            benchmark=BenchmarkBlock(name="skena-bench", version=skena_bench.__version__),
            task=TaskBlock(version=config.task_config().version, config=config.task_config().to_dict()),
            dataset=DatasetBlock(
                name=dataset.manifest.name,
                version=dataset.version,
                hash=dataset.hash,
                split_hash=data_check.split_hash,
                split_episodes=len(dataset.split(config.split)),
                comparable=not data_check.modified,
                **({"modified_files": list(data_check.modified)} if data_check.modified else {}),
            ),
            split=config.split,
            agent=AgentBlock(**asdict(self.agent_info)),
            run=RunBlock(
                seed=config.seed,
                episodes_requested=requested,
                workers=config.workers,
                batch=config.batch,
                renderer=config.renderer,
                resolution=config.resolution,
                sketch_size=config.sketch_size,
                resumed=self.resumed,
                step_timeout=config.step_timeout,
                episode_timeout=config.episode_timeout,
                init_timeout=config.init_timeout,
                allow_modified_data=config.allow_modified_data,
                backend=config.backend,
                sketch_shuffle=config.sketch_shuffle,
                **({"user_sketches": user_block} if user_block is not None else {}),
            ),
            environment=_environment(),
            start_time=self.started,
            end_time=datetime.now(timezone.utc).isoformat(),
            aggregates=recompute_aggregates(records),
            episodes=records,
        )


def _check_sidecar_records(done: list[dict[str, Any]], view, config: EvalConfig, side: Path, facts: _RunFacts) -> None:
    """RunError unless every record of the sidecar is one this run could have written: a split episode's
    index, id, scene, d0 and seed, once each, and valid as a results file's records are."""
    seen: set[int] = set()
    for line, record in enumerate(done, 1):
        index = record.get("index")
        if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < len(view) or index in seen:
            problem = f"index {index!r} is {'repeated' if index in seen else 'not an episode of ' + config.split}"
        else:
            problem = record_mismatch(record, view.episodes[index], index, config.seed + index)
        if problem:
            raise RunError(f"{side}: record {line} fails its checks ({problem}); this run did not write it. Delete "
                           "the sidecar to start afresh")  # fmt: skip
        seen.add(index)
    try:
        validate(facts.results(sorted(done, key=lambda r: r["index"]), requested=len(done)))
    except UserError as exc:
        raise RunError(
            f"{side}: its records fail their checks ({exc}); this run did not write them. Delete the "
            "sidecar to start afresh"
        ) from None


def _play(
    config: EvalConfig,
    backend: Backend,
    view,
    selected: list[int],
    done: list[EpisodeRecord],
    side: Path,
    agent_info: AgentInfo,
    progress: bool,
) -> list[EpisodeRecord]:
    """Play the ``selected`` episodes not yet in the sidecar (``done``); every record, in split order."""
    chosen = set(selected)
    done = [r for r in done if r["index"] in chosen]
    finished = {r["index"] for r in done}
    pending = [i for i in selected if i not in finished]
    records = list(done)
    # smoothing 0: the rate over the whole run, so the first estimate is not one short episode's
    bar = tqdm(total=len(selected), initial=len(done), desc=f"{agent_info.name} on {config.split}", unit="ep",
               disable=not progress, smoothing=0)  # fmt: skip

    def on_record(record: EpisodeRecord) -> None:
        records.append(record)
        errors = sum(1 for r in records if r["error"])
        bar.update()
        bar.set_postfix(
            SR=f"{100 * sum(r['success'] for r in records) / len(records):.1f}",
            SPL=f"{100 * sum(r['spl'] for r in records) / len(records):.1f}",
            errors=errors,
        )
        if record["error"] and config.fail_fast:
            raise RunError(
                f"episode {record['episode_id']} failed and --fail-fast is set:\n{record['error']}\n"
                f"{len(records)} finished episodes are kept in {side}; rerun with --resume to go on"
            )

    scene_of = {i: view.episodes[i].scene_id for i in pending}
    quotas = quotas_by_scene(pending, scene_of, config.workers)
    try:
        backend.run(config, quotas, side, view.episodes, on_record)
    except SidecarChanged as exc:
        exc.records = sorted(records, key=lambda r: r["index"])
        raise
    except KeyboardInterrupt:
        raise RunInterrupted(
            f"interrupted; {len(records)} finished episodes are kept in {side}; rerun with --resume to go on"
        ) from None
    finally:
        bar.close()
    return sorted(records, key=lambda r: r["index"])
