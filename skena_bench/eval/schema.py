"""The results file: its typed schema, the JSON Schema beside it, loading with refuse-or-migrate.

``schema_version`` sits at the top of every file. A file from a newer skena-bench is
refused (upgrade to read it); older ones are migrated step by step to the current
version before they are validated.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any, TypedDict

import jsonschema

SCHEMA_VERSION = 1
SCHEMA_FILE = Path(__file__).with_name("results.schema.json")


class Stat(TypedDict):
    mean: float  # mean over episodes (SR, SPL, SoftSPL in percent; DTG, path length in metres)
    ci95: float | None  # half-width of the 95 % Student-t confidence interval; None for one episode


class EpisodeRecord(TypedDict):
    episode_id: str  # unique within the split
    index: int  # position in the split's fixed order
    scene_id: str  # scene the episode plays in
    seed: int  # seed handed to the agent for this episode
    success: float  # 1.0 when STOP was called within the success distance, else 0.0
    spl: float  # success weighted by path length
    soft_spl: float  # progress weighted by path length
    dtg: float  # geodesic distance to the goal at the end, metres
    geodesic_distance: float  # start-goal geodesic distance d0, metres
    path_length: float  # metres actually walked
    steps: int  # actions taken
    collisions: int  # blocked forward moves
    called_stop: bool  # whether the agent called STOP
    success_at: dict[str, float]  # success at each threshold, keyed by metres ("0.5", "1", "2", "3")
    wall_time: float  # seconds the episode took
    error: str | None  # the agent's exception, when it raised (the episode counts as a failure)


class Aggregates(TypedDict):
    episodes: int  # number of episode records
    errors: int  # episodes that ended in an agent error
    success: Stat  # SR, percent
    spl: Stat  # SPL, percent
    soft_spl: Stat  # SoftSPL, percent
    dtg: Stat  # DTG, metres
    path_length: Stat  # metres
    steps: Stat  # actions
    collisions: Stat  # blocked moves
    success_at: dict[str, Stat]  # SR at each threshold, percent


class AgentBlock(TypedDict):
    name: str  # the agent's name
    spec: str  # how it was looked up (registered name, module:Class or file.py:Class)
    version: str  # the agent's version string
    privileged: bool  # uses information beyond depth, sketch and odometry
    checkpoint: str | None  # checkpoint path, if any
    checkpoint_sha256: str | None  # sha256 of the checkpoint file


class ResultsFile(TypedDict):
    schema_version: int  # version of this layout
    benchmark: dict[str, str]  # {"name": "skena-bench", "version": ...}
    task: dict[str, Any]  # {"version": "1", "config": full TaskConfig}
    dataset: dict[str, str]  # {"name", "version", "hash"}
    split: str  # the split evaluated
    agent: AgentBlock  # who was evaluated
    run: dict[str, Any]  # seed, episodes requested, workers, renderer, resolution, resumed
    environment: dict[str, Any]  # python, platform, package versions, git commit
    start_time: str  # ISO 8601, UTC
    end_time: str  # ISO 8601, UTC
    aggregates: Aggregates  # means and CIs over the episodes
    episodes: list[EpisodeRecord]  # one record per episode, in split order


class SchemaError(ValueError):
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


MIGRATIONS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {0: _migrate_0_to_1}
"""``MIGRATIONS[v]`` turns a version-v file into a version-(v+1) file."""


@cache
def json_schema() -> dict[str, Any]:
    """The JSON Schema of the current version (``results.schema.json``)."""
    return json.loads(SCHEMA_FILE.read_text())


def _describe(error: jsonschema.ValidationError) -> str:
    where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in error.absolute_path) or "(top level)"
    if error.validator == "required":
        return f"missing key at {where}: {error.message}"
    if error.validator == "type":
        return f"wrong type at {where}: {error.message}"
    return f"invalid value at {where}: {error.message}"


def upgrade(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` migrated to the current schema version; refuses newer versions."""
    if not isinstance(data, dict):
        raise SchemaError("a results file must hold a JSON object")
    version = data.get("schema_version", 0)
    if not isinstance(version, int):
        raise SchemaError(f"wrong type at .schema_version: {version!r} is not an integer")
    if version > SCHEMA_VERSION:
        raise SchemaError(
            f"schema_version {version} is newer than this skena-bench understands ({SCHEMA_VERSION}); "
            "upgrade skena-bench to read it"
        )
    while version < SCHEMA_VERSION:
        if version not in MIGRATIONS:
            raise SchemaError(f"no migration from schema_version {version}")
        data = MIGRATIONS[version](data)
        version += 1
    return data


def _non_finite(value: Any, where: str = "") -> str | None:
    """Where the first NaN or infinity sits (JSON Schema cannot say 'finite')."""
    if isinstance(value, float) and not math.isfinite(value):
        return where or "(top level)"
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        found = _non_finite(item, f"{where}[{key}]" if isinstance(key, int) else f"{where}.{key}")
        if found:
            return found
    return None


def validate(data: dict[str, Any]) -> ResultsFile:
    """The file's content, migrated and checked against the schema; SchemaError saying what is wrong."""
    data = upgrade(data)
    errors = sorted(jsonschema.Draft202012Validator(json_schema()).iter_errors(data), key=lambda e: list(e.path))
    if errors:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise SchemaError(_describe(errors[0]) + more)
    where = _non_finite(data)
    if where:
        raise SchemaError(f"invalid value at {where}: NaN or infinity is not a valid metric")
    return data  # type: ignore[return-value]


def load_results(path: str | Path) -> ResultsFile:
    """Read, migrate and validate a results file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise SchemaError(f"{path} is not valid JSON: {exc}") from exc
    try:
        return validate(data)
    except SchemaError as exc:
        raise SchemaError(f"{path}: {exc}") from None
