"""The results file: its typed schema, the JSON Schema beside it, loading with refuse-or-migrate.

``schema_version`` sits at the top of every file. A file from a newer skena-bench is
refused (upgrade to read it); older ones are migrated step by step to the current
version before they are validated. Validation never takes a file's word: after the
JSON Schema it replays the metric formulas on every episode record and recomputes the
aggregates from the records, refusing any claim the records do not give. A file is read
defensively (``load_results``): only a regular file of at most ``MAX_RESULTS_BYTES``, never
blocking on a FIFO, and a number outside the float range is a SchemaError like any other.
"""

from __future__ import annotations

import copy
import errno
import json
import math
import os
import stat
import sys
from collections.abc import Callable, Mapping
from functools import cache
from pathlib import Path
from typing import Any, TypedDict

import jsonschema

from skena_bench import metrics
from skena_bench.config import TaskConfig
from skena_bench.errors import UserError

SCHEMA_VERSION = 3
SCHEMA_FILE = Path(__file__).with_name("results.schema.json")
LEGACY_ROLLOUT_KIND = "skena-bench rollout"
"""``kind`` of the pre-release rollout files (no ``schema_version``; migrated as version 0)."""
METRIC_TOLERANCE = 1e-6
"""Absolute tolerance between a recorded metric and the formula, or a claimed aggregate and the records."""
AGGREGATE_REL_TOLERANCE = 1e-9
"""Relative tolerance between a claimed aggregate and the one the records give."""
MAX_RESULTS_BYTES = 64 * 2**20
"""Largest results file read. An honest one is far smaller: 400 episodes take about 200 kB, so even a train split
of 10 000 episodes, each with a clipped traceback, stays under 30 MB; parsing 64 MB takes about a second and well
under a gigabyte, so no file (``/dev/zero`` behind a symlink, a runaway writer) can exhaust the reader's memory."""
FLOAT_MAX = sys.float_info.max
"""JSON integers are unbounded in Python; one beyond this has no float value and would overflow the metrics."""


class Stat(TypedDict):
    mean: float  # mean over episodes (SR, SPL, SoftSPL, SoftSPL-paper in percent; DTG, path length in metres)
    ci95: float | None  # half-width of the 95 % Student-t confidence interval; None for one episode


class EpisodeRecord(TypedDict):
    episode_id: str  # unique within the split (and within the file)
    index: int  # position in the split's fixed order, unique within the file
    scene_id: str  # scene the episode plays in
    seed: int  # seed handed to the agent for this episode
    success: float  # 1.0 when STOP was called within the success distance and no error ended it, else 0.0
    spl: float  # success weighted by path length (metrics.spl)
    soft_spl: float  # progress weighted by path length (metrics.soft_spl, Habitat's)
    soft_spl_paper: float  # as soft_spl, but a success counts as full progress (metrics.soft_spl_paper)
    dtg: float  # geodesic distance to the goal at the end, metres
    geodesic_distance: float  # start-goal geodesic distance d0, metres
    path_length: float  # metres actually walked
    steps: int  # actions taken
    collisions: int  # blocked forward moves
    called_stop: bool  # whether the agent called STOP
    success_at: dict[str, float]  # success at each threshold, keyed by metres ("0.5", "1", "2", "3")
    wall_time: float  # seconds the episode took
    error: str | None  # why the episode ended early: the agent's exception, "Timeout: ..." or "WorkerDied: ..."
    sketch_sha256: str | None  # sha256 of the sketch PNG the agent was shown; None in migrated files (unverifiable)


class Aggregates(TypedDict):
    episodes: int  # number of episode records
    errors: int  # episode records whose error is not None
    success: Stat  # SR, percent
    spl: Stat  # SPL, percent
    soft_spl: Stat  # SoftSPL, percent
    soft_spl_paper: Stat  # SoftSPL as the paper's tables score it, percent
    dtg: Stat  # DTG, metres
    path_length: Stat  # metres
    steps: Stat  # actions
    collisions: Stat  # blocked moves
    success_at: dict[str, Stat]  # SR at each threshold, percent


class AgentBlock(TypedDict):
    """Identity: name, version and checkpoint_sha256 (``agents.IDENTITY_FIELDS``); spec, distribution, its version
    and source_sha256 are provenance (``agents.PROVENANCE_FIELDS``), recorded and shown, not identity."""

    name: str  # the agent's display name (identity)
    spec: str  # how it was looked up (registered name, module:Class or file.py:Class) (provenance)
    version: str  # the version the agent declares (identity)
    privileged: bool  # uses information beyond depth, sketch and odometry
    checkpoint: str | None  # checkpoint path, if any
    checkpoint_sha256: str | None  # sha256 of the checkpoint file (identity)
    distribution: str | None  # installed distribution providing the agent's code; None for a loose file (provenance)
    distribution_version: str | None  # that distribution's version (provenance)
    source_sha256: str | None  # sha256 of the source file defining the agent class (provenance)


class _DatasetOptional(TypedDict, total=False):
    modified_files: list[str]  # files that did not match the manifest; present when comparable is false


class DatasetBlock(_DatasetOptional):
    name: str  # dataset name, e.g. "sor-procedural"
    version: str  # e.g. "sor-procedural-v2"
    hash: str  # the manifest's dataset hash
    split_hash: str | None  # sha256 of the split's files the run actually read; None in migrated files
    split_episodes: int | None  # number of episodes in the split; None in migrated files
    comparable: bool  # false when the run read data that did not match its manifest (--allow-modified-data)


class _RunOptional(TypedDict, total=False):
    episodes_requested: int  # the split's first N episodes were asked for
    workers: int  # worker processes
    batch: int  # episodes each worker played at once, in lockstep; absent: 1
    renderer: str  # depth renderer
    resolution: int  # camera width and height, pixels
    sketch_size: int  # sketch image side, pixels
    resumed: bool  # whether the run continued a killed one
    step_timeout: float | None  # seconds an agent may take for one action; None for no limit
    episode_timeout: float | None  # seconds one episode may take; None for no limit
    allow_modified_data: bool  # whether data not matching the manifest was allowed
    migrated_from: int  # schema_version the file was migrated from (pre-release files)
    backend: str  # where the episodes were played (local, ...)
    sketch_shuffle: bool  # the sketch-shuffle control: each episode shown another episode's sketch; absent: false
    user_sketches: dict[str, Any]  # only episodes with a user sketch, shown it: {"store", "episodes", "sha256"}
    sketch_hashes: str  # where the records' sketch_sha256 came from when not from the runner (a trusted migration)


class RunBlock(_RunOptional):
    seed: int  # base seed of the run


class BenchmarkBlock(TypedDict):
    name: str  # "skena-bench"
    version: str  # the skena-bench version that wrote the file


class TaskBlock(TypedDict):
    version: str  # the task version; results of different versions are never ranked together
    config: dict[str, Any]  # the full TaskConfig (TaskConfig.to_dict)


class ResultsFile(TypedDict):
    schema_version: int  # version of this layout
    benchmark: BenchmarkBlock  # who wrote the file
    task: TaskBlock  # what an episode means
    dataset: DatasetBlock  # what data was evaluated on
    split: str  # the split evaluated
    agent: AgentBlock  # who was evaluated
    run: RunBlock  # how the run was made
    environment: dict[str, Any]  # python, platform, package versions, git commit
    start_time: str  # ISO 8601, UTC
    end_time: str  # ISO 8601, UTC
    aggregates: Aggregates  # means and CIs over the episodes; must equal metrics.aggregate(episodes)
    episodes: list[EpisodeRecord]  # one record per episode, in split order


class SchemaError(UserError, ValueError):
    """A results file that is not valid, or from a newer skena-bench."""


def _migrate_0_to_1(data: dict[str, Any]) -> dict[str, Any]:
    """Pre-release rollout files (``skena-bench rollout`` before the runner) to version 1."""
    out = copy.deepcopy(data)
    out.pop("kind", None)
    agent = out.pop("agent")
    out["schema_version"] = 1
    out["benchmark"] = {"name": "skena-bench", "version": out.pop("skena_bench_version", "0")}
    out["task"] = {"version": out.pop("task_version"), "config": out.pop("task")}
    out["dataset"] = {"name": "fresh", "version": "fresh", "hash": "none"}
    out["split"] = "fresh"
    out["agent"] = {"name": agent, "spec": agent, "version": "0", "privileged": agent == "expert",
                    "checkpoint": None, "checkpoint_sha256": None}  # fmt: skip
    out["run"] = {"seed": out.pop("seed"), "renderer": out.pop("renderer", "tiny"), "migrated_from": 0}
    out["environment"] = {"machine": out.pop("machine", {})}
    for i, record in enumerate(out["episodes"]):
        record.setdefault("index", i)
        record.setdefault("seed", out["run"]["seed"] + i)
        record.setdefault("error", None)
    out["aggregates"].setdefault("errors", 0)
    return out


def _migrate_1_to_2(data: dict[str, Any]) -> dict[str, Any]:
    """Version 1 to 2: soft_spl_paper per episode and in the aggregates, agent provenance, split identity."""
    out = copy.deepcopy(data)
    out["schema_version"] = 2
    for key in ("distribution", "distribution_version", "source_sha256"):
        out["agent"].setdefault(key, None)  # version-1 files from the work-in-progress runner already carry them
    out["dataset"].setdefault("split_hash", None)
    out["dataset"].setdefault("split_episodes", None)
    out["dataset"].setdefault("comparable", True)
    for record in out["episodes"]:
        record["soft_spl_paper"] = metrics.soft_spl_paper(
            record["success"], record["geodesic_distance"], record["dtg"], record["path_length"]
        )
    # Only what version 1 lacked comes from the records: the file's own claims (errors included) are kept
    # so that validate checks them; recomputing everything here would launder a tampered version-1 file.
    out["aggregates"] = {**metrics.aggregate(out["episodes"]), **out["aggregates"]}
    return out


def _migrate_2_to_3(data: dict[str, Any]) -> dict[str, Any]:
    """Version 2 to 3: ``sketch_sha256`` in every record, None: which sketch a version-2 run showed is unknown, so
    the leaderboard cannot check it and never ranks such a file (see ``leaderboard.add_sketch_hashes``)."""
    out = copy.deepcopy(data)
    out["schema_version"] = 3
    for record in out["episodes"]:
        record["sketch_sha256"] = None
    return out


MIGRATIONS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {
    0: _migrate_0_to_1,
    1: _migrate_1_to_2,
    2: _migrate_2_to_3,
}
"""``MIGRATIONS[v]`` turns a version-v file into a version-(v+1) file."""


@cache
def json_schema() -> dict[str, Any]:
    """The JSON Schema of the current version (``results.schema.json``)."""
    return json.loads(SCHEMA_FILE.read_text())


def _clip(text: str, limit: int = 160) -> str:
    """``text`` cut to ``limit`` characters: messages stay one readable line whatever a file holds."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _describe(error: jsonschema.ValidationError) -> str:
    where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in error.absolute_path) or "(top level)"
    kind = {"required": "missing key", "type": "wrong type"}.get(str(error.validator), "invalid value")
    return f"{kind} at {_clip(where, 80)}: {_clip(error.message)}"


def _schema_version(data: dict[str, Any]) -> int:
    """The file's schema version (0 for a legacy rollout file); SchemaError when it has none."""
    if "schema_version" not in data:
        if data.get("kind") == LEGACY_ROLLOUT_KIND:
            return 0
        raise SchemaError("no schema_version: not a skena-bench results file (write one with `skena-bench eval`)")
    version = data["schema_version"]
    if isinstance(version, bool) or not isinstance(version, int):
        raise SchemaError(f"wrong type at .schema_version: {_clip(repr(version), 40)} is not an integer")
    return version


def upgrade(data: Any) -> dict[str, Any]:
    """``data`` migrated to the current schema version; SchemaError for newer versions or unmigratable files."""
    if not isinstance(data, dict):
        raise SchemaError(f"a results file must hold a JSON object, not a JSON {type(data).__name__}")
    version = _schema_version(data)
    if version > SCHEMA_VERSION:
        raise SchemaError(
            f"schema_version {version} is newer than this skena-bench understands ({SCHEMA_VERSION}); "
            "upgrade skena-bench to read it"
        )
    while version < SCHEMA_VERSION:
        if version not in MIGRATIONS:
            raise SchemaError(f"no migration from schema_version {version}")
        try:
            data = MIGRATIONS[version](data)
        except KeyError as exc:
            raise SchemaError(
                f"cannot migrate from schema_version {version}: missing key {_clip(repr(exc.args[0]), 60)}"
            ) from None
        except (TypeError, ValueError, AttributeError) as exc:  # a wrong type anywhere the migration reads
            raise SchemaError(f"cannot migrate from schema_version {version}: {_clip(str(exc))}") from None
        version += 1
    return data


def _non_finite(value: Any, where: str = "") -> tuple[str, str] | None:
    """(where, what) of the first NaN, infinity or integer beyond the float range (JSON Schema cannot say 'finite')."""
    if isinstance(value, float) and not math.isfinite(value):
        return where or "(top level)", "NaN or infinity is not a valid metric"
    if isinstance(value, int) and not isinstance(value, bool) and not -FLOAT_MAX <= value <= FLOAT_MAX:
        return where or "(top level)", f"an integer beyond the float range (±{FLOAT_MAX:.1e}) is not a number"
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        found = _non_finite(item, f"{where}[{key}]" if isinstance(key, int) else f"{where}.{key}")
        if found:
            return found
    return None


def _thresholds(config: Mapping[str, Any], first: EpisodeRecord) -> dict[str, float]:
    """The task's success_at thresholds, keyed as the records key them (the first record's when not configured)."""
    if "success_thresholds" in config:
        return {f"{t:g}": float(t) for t in config["success_thresholds"]}
    try:
        return {key: float(key) for key in first["success_at"]}
    except ValueError:
        raise SchemaError(
            f"invalid value at .episodes[0].success_at: keys {_clip(repr(sorted(first['success_at'])), 80)} "
            "are not distances in metres"
        ) from None


def _earned(record: EpisodeRecord, threshold: float) -> float:
    """The success the record's own facts give at ``threshold``: STOP within it and no error."""
    return metrics.success(record["called_stop"], record["dtg"], threshold) if record["error"] is None else 0.0


def _record_problem(record: EpisodeRecord, success_distance: float, thresholds: dict[str, float]) -> str | None:
    """What in one record disagrees with the metric formulas; None when it agrees."""
    facts = f"called_stop={record['called_stop']}, dtg={record['dtg']!r}, error={record['error'] is not None}"
    earned = _earned(record, success_distance)
    if record["success"] != earned:
        return f"success is {record['success']!r} but {facts} give {earned!r} at {success_distance!r} m"
    if set(record["success_at"]) != set(thresholds):
        return f"success_at has thresholds {sorted(record['success_at'])}; the task's are {sorted(thresholds)}"
    for key, threshold in thresholds.items():
        claimed, earned = record["success_at"][key], _earned(record, threshold)
        if claimed != earned:
            return f"success_at[{key!r}] is {claimed!r} but {facts} give {earned!r}"
    s, d0, dt, walked = record["success"], record["geodesic_distance"], record["dtg"], record["path_length"]
    formulas = {
        "spl": metrics.spl(s, d0, walked),
        "soft_spl": metrics.soft_spl(d0, dt, walked),
        "soft_spl_paper": metrics.soft_spl_paper(s, d0, dt, walked),
    }
    for key, expected in formulas.items():
        if not math.isclose(record[key], expected, rel_tol=0.0, abs_tol=METRIC_TOLERANCE):
            return f"{key} is {record[key]!r} but the metric formula gives {expected!r}"
    return None


def _check_records(data: ResultsFile) -> None:
    """Every record agrees with the metric formulas; episode ids and indices are unique. SchemaError otherwise."""
    config = data["task"]["config"]
    records = data["episodes"]
    success_distance = float(config.get("success_distance", TaskConfig().success_distance))
    thresholds = _thresholds(config, records[0])
    first_of: dict[tuple[str, object], int] = {}
    for i, record in enumerate(records):
        where = f"episodes[{i}] (episode_id {_clip(repr(record['episode_id']), 60)})"
        for key in ("episode_id", "index"):
            seen = first_of.setdefault((key, record[key]), i)
            if seen != i:
                raise SchemaError(f"{where}: {key} {_clip(repr(record[key]), 60)} repeats episodes[{seen}]")
        problem = _record_problem(record, success_distance, thresholds)
        if problem:
            raise SchemaError(f"{where}: {problem}")


def _path(where: str, key: str) -> str:
    """``where.key``, or ``where['key']`` for keys such as "0.5" that a dotted path would misread."""
    return f"{where}.{key}" if key.isidentifier() else f"{where}[{key!r}]"


def _claim_problem(claimed: Any, truth: Any, where: str) -> str | None:
    """The first place a claimed aggregate differs from the one the records give; None when they agree."""
    if isinstance(truth, dict):
        for key in [*truth, *(k for k in claimed if k not in truth)]:  # in the records' order: means before CIs
            if key not in truth:
                return f"{_path(where, key)} is claimed but is no aggregate of the episode records"
            if key not in claimed:
                return f"{_path(where, key)} is missing; the episode records give {truth[key]!r}"
            problem = _claim_problem(claimed[key], truth[key], _path(where, key))
            if problem:
                return problem
        return None
    agrees = (claimed is None and truth is None) or (
        claimed is not None
        and truth is not None
        and math.isclose(claimed, truth, rel_tol=AGGREGATE_REL_TOLERANCE, abs_tol=METRIC_TOLERANCE)
    )
    return None if agrees else f"{where} claims {claimed!r} but the episode records give {truth!r}"


def record_mismatch(
    record: Mapping[str, Any],
    episode: Any,
    index: int,
    seed: int | None = None,
    d0_rel_tol: float = 1e-9,
    d0_abs_tol: float = 1e-9,
) -> str | None:
    """How a record disagrees with split episode ``index`` (``episode``: its id, scene and d0) or, when ``seed`` is
    given, with the seed the run plays it with; None when it agrees. The runner checks its sidecar's lines with it,
    the leaderboard a file's records (at the dataset's stored precision, ``d0_rel_tol``)."""
    if record.get("episode_id") != episode.episode_id:
        return f"index {index} is episode {episode.episode_id!r}, not {_clip(repr(record.get('episode_id')), 40)}"
    if record.get("scene_id") != episode.scene_id:
        return (f"scene_id {_clip(repr(record.get('scene_id')), 40)}; episode {episode.episode_id} is in "
                f"{episode.scene_id}")  # fmt: skip
    d0 = record.get("geodesic_distance")
    truth = episode.geodesic_distance
    if not isinstance(d0, float) or not math.isclose(d0, truth, rel_tol=d0_rel_tol, abs_tol=d0_abs_tol):
        return f"geodesic_distance (d0) {d0!r}; the dataset's is {truth!r}"
    if seed is not None and record.get("seed") != seed:
        return f"seed {record.get('seed')!r}; episode {episode.episode_id} is played with seed {seed}"
    return None


def recompute_aggregates(records: list[EpisodeRecord]) -> Aggregates:
    """The aggregates the episode records give: ``metrics.aggregate`` plus the count of records with an error."""
    truth = metrics.aggregate(records)
    truth["errors"] = sum(1 for r in records if r["error"] is not None)
    return truth  # type: ignore[return-value]


def validate(data: Any) -> ResultsFile:
    """The file's content, migrated and checked; SchemaError naming the key or episode that is wrong.

    Checks, in order: no NaN, infinity or integer beyond the float range (before a migration computes with
    them); the JSON Schema; every episode record against the metric formulas (with the task's success distance
    and thresholds) and unique episode ids and indices; the claimed aggregates against those the records give.
    """
    found = _non_finite(data)
    if found:
        raise SchemaError(f"invalid value at {_clip(found[0], 80)}: {found[1]}")
    data = upgrade(data)
    errors = sorted(jsonschema.Draft202012Validator(json_schema()).iter_errors(data), key=lambda e: list(e.path))
    if errors:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise SchemaError(_describe(errors[0]) + more)
    _check_records(data)
    problem = _claim_problem(data["aggregates"], recompute_aggregates(data["episodes"]), "aggregates")
    if problem:
        raise SchemaError(problem)
    return data  # type: ignore[return-value]


FILE_KINDS = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
              (stat.S_ISSOCK, "a socket"))  # fmt: skip
"""What a path may be instead of a regular file, as ``read_results_bytes`` names it."""


def read_results_bytes(path: str | Path) -> bytes:
    """The bytes of a results file; SchemaError (one line, naming the file) unless it is a regular file (or a
    symlink to one) of at most ``MAX_RESULTS_BYTES``.

    Opened with O_NONBLOCK, so a FIFO cannot hang the reader, and checked with ``fstat`` on the opened
    descriptor, so a file swapped for a device between a check and the open is caught too; at most one byte
    more than the limit is ever read, whatever the file claims its size is.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise SchemaError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise SchemaError(f"{path}: cannot read it ({os.strerror(errno.EISDIR)})")
        if not stat.S_ISREG(mode):
            kind = next((name for test, name in FILE_KINDS if test(mode)), "not a plain file")
            raise SchemaError(f"{path}: cannot read it (not a regular file but {kind}); a results file is a file")
        chunks, size = [], 0
        while size <= MAX_RESULTS_BYTES:
            chunk = os.read(fd, min(MAX_RESULTS_BYTES + 1 - size, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise SchemaError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    if size > MAX_RESULTS_BYTES:
        raise SchemaError(f"{path}: larger than {MAX_RESULTS_BYTES >> 20} MB, far beyond any results file")
    return b"".join(chunks)


def load_results(path: str | Path) -> ResultsFile:
    """Read, migrate and validate a results file; SchemaError (one line, naming the file) for anything else."""
    path = Path(path)
    raw = read_results_bytes(path)
    try:
        data = json.loads(raw.decode("utf-8"))
    except (ValueError, RecursionError) as exc:  # bad JSON, not UTF-8, absurdly long integers or nesting
        raise SchemaError(f"{path} is not valid JSON: {_clip(str(exc) or type(exc).__name__)}") from None
    try:
        return validate(data)
    except SchemaError as exc:
        raise SchemaError(f"{path}: {exc}") from None
    except RecursionError:
        raise SchemaError(f"{path}: nested too deeply to be a results file") from None
