"""Results files to a leaderboard: one row per agent identity, the four val splits side by side.

Nothing a file claims is taken on trust. Every number is recomputed from the episode records (``validate`` has
already refused files whose records break the metric formulas or whose aggregates disagree with them), and every
claim that can be is checked against the dataset the file names, when that dataset is here (the embedded one, or a
directory passed as ``data_dirs``): each record's episode id, index, scene, d0 and the sketch it was shown, the
split's hash, and the task config, rebuilt from the task version at the file's sensor sizes. A file that fails a
check, cannot be read, or claims a built-in agent's name without being it is refused: listed with the reason,
never ranked. A file whose claims cannot be checked here (its dataset is not here, its records carry no sketch
hash, its task version is not this skena-bench's) is listed apart as unverified.

A split is ranked only when the file holds every episode of that split exactly once, on data that matched its
manifest; other runs are listed apart. Rows are ranked only against rows of the same task version and dataset
(version and full hash). A row is an agent's identity (``agents.IDENTITY_FIELDS``: its name, declared version and
checkpoint sha256); where its code came from (spec, distribution and version, source sha256, git commit) is
provenance, shown in the row's details but never splitting a row, so a comment in an agent's file changes no row and
a run whose behaviour differs under the same identity is a conflict, not a new row. Several files of one identity,
split and status are all listed: when their records agree, the one with the earliest end time is used (which one
does not change a number); when they disagree, none is ranked, since nothing in a file (its end time included)
says which is the original. A sketch-shuffle control (``run.sketch_shuffle``) is listed apart, as a control beside
the agent's real result, never ranked; a person's play (the built-in ``human``) is listed apart too, since it
cannot be replayed. ``reproduce_rows`` replays the first episodes of every ranked row in a new process.

Every interval is a bootstrap over scenes (``stats``): a split's episodes share few scenes, so an interval over
episodes would be far too narrow. ``comparisons`` pairs runs by episode: adjacent ranked agents, each agent's low
minus high sketch style, each agent minus its sketch-shuffle control, each difference with its interval.
"""

from __future__ import annotations

import dataclasses
import html
import math
import os
import subprocess
import sys
import tempfile
import unicodedata
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from skena_bench.agents import IDENTITY_FIELDS, PROVENANCE_FIELDS, builtin_agents
from skena_bench.config import TASK_VERSIONS, TaskConfig
from skena_bench.core import Episode
from skena_bench.dataset.manifest import DATASET_NAME
from skena_bench.dataset.splits import VAL_SPLITS
from skena_bench.dataset.store import EMBEDDED_VERSION, Dataset, DatasetError, embedded_names
from skena_bench.errors import InvalidArgument
from skena_bench.eval.schema import (
    AgentBlock,
    EpisodeRecord,
    ResultsFile,
    SchemaError,
    load_results,
    recompute_aggregates,
    record_mismatch,
)
from skena_bench.eval.stats import DRAWS, SEED, paired_difference, scene_bootstraps
from skena_bench.metrics import PERCENT_METRICS

METRICS = (("success", "SR"), ("spl", "SPL"), ("soft_spl", "SoftSPL"), ("soft_spl_paper", "SoftSPL-paper"),
           ("dtg", "DTG"))  # fmt: skip
BOUNDS = ("lo", "hi")
"""``<metric> lo`` and ``<metric> hi``: the ends of the metric's 95 % interval, a bootstrap over scenes (scenes
resampled, then episodes within each drawn scene: ``stats.scene_bootstraps``) of the episode records, in the metric's
unit. An asymmetric percentile interval, so its two ends are given, not a half-width."""
METRIC_COLUMNS = [c for _, m in METRICS for c in (m, *(f"{m} {end}" for end in BOUNDS))]
"""Each metric's mean and its interval, the columns of a run (and, per split, of a board row)."""
GROUP = ["task_version", "dataset_version", "dataset_hash"]
IDENTITY = ["agent", "agent_version", "checkpoint_sha256"]
"""What makes two rows the same agent (``agents.IDENTITY_FIELDS`` as columns): its name, the version it declares and
its weights. The code's bytes are not in it: a comment or a refactor keeps the row, and what does change behaviour
(in any file: the model, the mapping, the env) is caught by replaying episodes (``tests/test_behaviour.py`` for the
shipped agents, ``--reproduce`` for every ranked row), not by hashing one file."""
PROVENANCE = ["spec", "distribution", "distribution_version", "source_sha256", "git_commit"]
"""Where a run's agent came from (``agents.PROVENANCE_FIELDS`` and the file's ``environment.git_commit``): recorded,
shown in the CSV and in the HTML page's details, never part of a row's identity. A row's value is its files' one
value, or ``split: value`` per split where they differ."""
AGENT = [*IDENTITY, "privileged"]
BOARD_AGENT = ["agent", "agent_version", "spec", "distribution", "distribution_version", "source_sha256",
               "checkpoint_sha256", "privileged", "git_commit"]  # fmt: skip
"""The agent's columns in ``leaderboard.csv``, identity and provenance, in the order the CSV has always had them."""
RANKED, PARTIAL, MODIFIED = "ranked", "partial", "modified data"
"""A run's status: only ranked runs are ranked; the others are listed apart."""
UNVERIFIED = "unverified"
"""The status of a run whose claims cannot be checked here: its dataset is not here, its records carry no sketch
hash (files from before schema 3), or its task version is not this skena-bench's. Listed apart, with the reason."""
REFUSED = "refused"
"""The status of a file that cannot be read, fails a check or impersonates a built-in: never on the board, listed
with the reason under the tables."""
CONFLICT = "conflicting"
"""The status of a run of which several files (same identity, split and status) hold different episode records:
nothing in a file says which is the original, so none is ranked; all are listed."""
HUMAN = "human"
"""The status of a person's play (the built-in ``human``, as ``skena-bench play`` writes it): listed apart, never
ranked, since nothing can replay it to check it."""
CONTROL = "sketch-shuffle control"
"""The status of a complete sketch-shuffle run on unmodified data: a control, listed apart, never ranked (a partial
or modified-data control keeps that status; its ``sketch_shuffle`` column says it is a control)."""
USER_SKETCHES = "user sketches"
"""The status of a run on user-drawn sketches (``run.user_sketches``): its own subset of a split, never ranked."""
CONTROL_LABEL = " [sketch-shuffle]"
"""Appended to the label of every sketch-shuffle row in the Markdown."""
BUILTIN_DISTRIBUTION = "skena-bench"
HUMAN_SPEC = "human"
"""The registered name of the person at a browser (``skena_bench.web.play.HumanAgent``)."""
HUMAN_RUN = {"workers": (1,), "batch": (1, None), "step_timeout": (0, None), "episode_timeout": (0, None),
             "backend": ("local",), "sketch_shuffle": (False,)}  # fmt: skip
"""The run settings ``skena-bench play`` always writes (``web.play.run_play``), each with the values it may take:
one worker, one episode at a time (None: a file from before batches), no timeouts (0 or None: no limit), the local
backend, the shipped sketches."""
HUMAN_SECONDS_PER_ACTION = 0.02
"""Least wall time a person's action takes: each is a round trip of the page (a depth PNG out, the key back), and
even a held-down key repeats only about 30 times a second. An agent takes about a millisecond an action, so
records of an agent relabelled ``human`` are refused unless their wall times are forged too."""
D0_REL_TOLERANCE = 1e-6
"""Relative tolerance between a record's d0 and the dataset's (the dataset stores 6 decimals)."""
PATH_SLACK_REL, PATH_SLACK_ABS = 0.05, 0.25
"""A record must have walked at least as far as it came closer to the goal (d0 - dT <= path length: the triangle
inequality of geodesics), up to ``PATH_SLACK_REL * d0 + PATH_SLACK_ABS`` metres. d0 and dT are geodesics on the 5 cm
grid, each within 2 % of the true distance (SPEC section 3), so d0 - dT can exceed the truth by 2 % of d0 plus 2 % of
dT: 5 % of d0 covers both with margin. 0.25 m (one forward step, five cells) covers the snapping of the start and
the end to grid cells at short distances. The committed runs' worst case is 0.03 m short (0.4 % of d0)."""
CSV_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
"""First characters that make a spreadsheet read a CSV cell as a formula."""
MARKDOWN_SPECIAL = "\\`*_[]|~"
"""Characters that start Markdown syntax inside a table cell; backslash first so it escapes only itself."""
SKETCH_HASHES_FROM_LABEL = "derived from the split at schema-3 migration"
"""``run.sketch_hashes`` of a file whose records' sketch_sha256 ``add_sketch_hashes`` filled in."""
REPRODUCE_TIMEOUT = 1800.0
"""Seconds one replay (one row's split) may take before it counts as 'could not run'."""

CONFUSABLES = str.maketrans(
    {
        **dict(zip("аеорсухіјѕԁһӏԛԝү", "aeopcyxijsdhlqwy")),  # Cyrillic small letters
        **dict(zip("АВЕКМНОРСТХУІЈЅԚԜҮ", "ABEKMHOPCTXYIJSQWY")),  # Cyrillic capitals
        **dict(zip("αορνυικχϲϳ", "aopvuikxcj")),  # Greek small letters
        **dict(zip("ΑΒΕΖΗΙΚΜΝΟΡΤΥΧ", "ABEZHIKMNOPTYX")),  # Greek capitals
        **dict(zip("ıɑɡ01", "iagol")),  # Latin lookalikes, and the digits read as letters
    }
)
"""Letters of other scripts (and digits) that look like a Latin letter, mapped to it: the common confusables of
Unicode's confusables.txt for the letters of agent names. NFKC already folds full-width and styled letters."""


def result_files(paths: Iterable[str | Path]) -> list[Path]:
    """Results files named, or found (``*.json``, any kind of entry, a folder too: reading refuses what is not a
    file) under the directories named.

    Directories are walked without following symlinks, so a link loop cannot make the walk endless.
    """
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = []
            for folder, dirs, names in os.walk(p):
                found += [Path(folder) / n for n in dirs + names if n.endswith(".json") and not n.startswith(".")]
                dirs[:] = [d for d in dirs if not d.startswith(".") and not d.endswith(".json")]
            files += sorted(found)
        elif p.exists() or p.is_symlink():  # a FIFO or a dangling link too: load_results says what is wrong
            files.append(p)
        else:
            raise FileNotFoundError(f"no results file or directory {p}")
    return files


def _plain(name: str) -> str:
    """A name as a reader sees it: NFKC, invisible characters dropped, lookalike letters as the Latin ones they
    resemble (``CONFUSABLES``), case and surrounding space ignored."""
    visible = "".join(c for c in unicodedata.normalize("NFKC", name) if not unicodedata.category(c).startswith("C"))
    return visible.translate(CONFUSABLES).strip().casefold()


def impersonation(agent: AgentBlock, builtins: dict[str, bool]) -> str | None:
    """Why ``agent`` falsely claims to be a built-in agent; None when it claims none or is that built-in.

    ``builtins`` maps the built-in names to their privileged flag (``agents.builtin_agents()``); a built-in's
    display name is its registered name. A name or spec that reads as a built-in's (``_plain``: ``Oracle``,
    a Cyrillic ``оracle``, ``0racle``) claims it, and must then be exactly that built-in.
    """
    claimed = next((b for b in builtins if _plain(b) in (_plain(agent["name"]), _plain(agent["spec"]))), None)
    if claimed is None:
        return None
    but = f"claims to be the built-in {claimed!r} but"
    if agent["name"] != claimed or agent["spec"] != claimed:
        return f"{but} its name is {agent['name']!r} and its spec {agent['spec']!r}"
    if agent["distribution"] != BUILTIN_DISTRIBUTION:
        return f"{but} its code comes from distribution {agent['distribution']!r}, not {BUILTIN_DISTRIBUTION!r}"
    if agent["privileged"] != builtins[claimed]:
        return f"{but} it says privileged={agent['privileged']}; the built-in is privileged={builtins[claimed]}"
    return None


def _clip(text: object, limit: int = 80) -> str:
    text = str(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _where(i: int, record: EpisodeRecord) -> str:
    return f"episodes[{i}] (episode_id {_clip(repr(record['episode_id']), 60)})"


def human_problem(r: ResultsFile) -> str | None:
    """Why a file of the built-in ``human`` is not what ``skena-bench play`` writes; None when it is.

    A person plays with no timeouts, in one worker (``HUMAN_RUN``), with no checkpoint, and no faster than
    ``HUMAN_SECONDS_PER_ACTION`` an action: an agent's records relabelled ``human`` fail here.
    """
    run = r["run"]
    for key, values in HUMAN_RUN.items():
        if run.get(key, False if key == "sketch_shuffle" else None) not in values:
            found = _clip(repr(run.get(key)))
            return f"not what `skena-bench play` writes: run.{key} is {found}, play writes {values[0]!r}"
    if "user_sketches" in run or r["agent"]["checkpoint_sha256"] is not None:
        return "not what `skena-bench play` writes: a person plays the shipped sketches, with no checkpoint"
    for i, record in enumerate(r["episodes"]):
        least = HUMAN_SECONDS_PER_ACTION * record["steps"]
        if record["error"] is None and record["wall_time"] < least:
            return (f"{_where(i, record)}: {record['steps']} actions in {record['wall_time']:.2f} s, faster than a "
                    f"person plays ({HUMAN_SECONDS_PER_ACTION} s an action at least)")  # fmt: skip
    return None


def path_problem(records: list[EpisodeRecord]) -> str | None:
    """The first record that came closer to the goal than it walked (beyond ``PATH_SLACK_*``); None when none did."""
    for i, record in enumerate(records):
        d0, dt, walked = record["geodesic_distance"], record["dtg"], record["path_length"]
        if walked < d0 - dt - (PATH_SLACK_REL * d0 + PATH_SLACK_ABS):
            return (f"{_where(i, record)}: came {d0 - dt:.2f} m closer to the goal but walked {walked:.2f} m "
                    "(path_length must be at least d0 - dtg)")  # fmt: skip
    return None


def task_config(r: ResultsFile) -> TaskConfig:
    """The task config a run of this task version at the file's resolution, sketch size and rgb has: the default
    task at those sizes, as ``EvalConfig.task`` builds it (sizes missing from the run block are the config's own).
    ValueError when the file's sizes make no task."""
    config, run = r["task"]["config"], r["run"]
    camera = config.get("camera") if isinstance(config.get("camera"), dict) else {}
    width = run.get("resolution") or camera.get("width")
    sketch_size = run.get("sketch_size") or config.get("sketch_size")
    rgb = config.get("rgb")
    for name, value, kind in (("resolution", width, int), ("sketch_size", sketch_size, int), ("rgb", rgb, bool)):
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise ValueError(f"its {name} is {_clip(repr(value))}")
    return dataclasses.replace(TaskConfig(version=r["task"]["version"]), sketch_size=sketch_size,
                               rgb=rgb).with_resolution(width)  # fmt: skip


def _first_difference(claimed: Any, truth: Any, where: str) -> str | None:
    """Where ``claimed`` first differs from ``truth`` (nested dicts compared key by key); None when equal."""
    if isinstance(truth, dict) and isinstance(claimed, dict):
        for key in [*truth, *(k for k in claimed if k not in truth)]:
            if key not in truth:
                return f"{where}.{_clip(key, 40)} is no field of the task"
            if key not in claimed:
                return f"{where}.{key} is missing"
            found = _first_difference(claimed[key], truth[key], f"{where}.{key}")
            if found:
                return found
        return None
    same = claimed == truth and isinstance(claimed, bool) == isinstance(truth, bool)
    return None if same else f"{where} is {_clip(repr(claimed), 60)}, the task's is {truth!r}"


def task_problem(r: ResultsFile) -> str | None:
    """Why the file's task config is not its task version's at its sensor sizes (``task_config``); None when it
    is. Only for files of a task version this skena-bench runs (``TASK_VERSIONS``; another cannot be rebuilt)."""
    version = r["task"]["version"]
    try:
        truth = task_config(r).to_dict()
    except ValueError as exc:
        return f"its task config cannot be task v{version}: {_clip(exc, 120)}"
    found = _first_difference(r["task"]["config"], truth, "task.config")
    return f"{found} (task v{version} at its sizes)" if found else None


@dataclass(frozen=True)
class SplitFacts:
    """What a dataset that is here says one of its splits is: what every file run on it must claim."""

    name: str
    """The split."""
    split_hash: str
    """``Dataset.check_split(name).split_hash``: the hash a run on the unmodified split records."""
    episodes: tuple[Episode, ...]
    """The split's episodes, in order."""
    sketches: tuple[str | None, ...]
    """The manifest's sha256 of each episode's sketch file (``info["sketch_file"]``), in split order."""

    @cached_property
    def shuffled_sketches(self) -> tuple[str | None, ...]:
        """The sketch each episode is shown under the sketch-shuffle control (``env.sketch_derangement``)."""
        from skena_bench.env import sketch_derangement

        order = sketch_derangement([e.scene_id for e in self.episodes])
        return tuple(self.sketches[j] for j in order)


class KnownDatasets:
    """The datasets that are here to check claims against, by dataset hash: the embedded ones and ``data_dirs``."""

    def __init__(self, data_dirs: Iterable[str | Path] = ()):
        self._datasets: dict[str, Dataset] = {}
        self.data: dict[str, str | None] = {}
        """The ``--data`` argument that reaches each dataset (None: the embedded default; an older embedded one
        by its name, e.g. ``sor-procedural-v2``), by dataset hash."""
        self._facts: dict[tuple[str, str], SplitFacts | str] = {}
        default = f"{DATASET_NAME}-v{EMBEDDED_VERSION}"
        for root in [None, *(name for name in embedded_names() if name != default), *data_dirs]:
            try:
                dataset = Dataset(root)
            except DatasetError as exc:
                warnings.warn(f"{exc}; no file counts as run on it", stacklevel=3)
                continue
            self._datasets.setdefault(dataset.hash, dataset)
            self.data.setdefault(dataset.hash, None if root is None else str(root))

    def dataset(self, digest: str) -> Dataset | None:
        """The dataset of hash ``digest``; None when it is not here."""
        return self._datasets.get(digest)

    def facts(self, digest: str, split: str) -> SplitFacts | str | None:
        """What split ``split`` of dataset ``digest`` is; None when that dataset is not here, or why that split
        cannot be checked (the dataset lacks it, or its files here do not match their manifest)."""
        dataset = self._datasets.get(digest)
        if dataset is None:
            return None
        if (digest, split) not in self._facts:
            self._facts[digest, split] = self._split_facts(dataset, split)
        return self._facts[digest, split]

    @staticmethod
    def _split_facts(dataset: Dataset, split: str) -> SplitFacts | str:
        try:
            check = dataset.check_split(split)
            episodes = tuple(dataset.split(split).episodes)
        except (DatasetError, ValueError) as exc:
            return f"its split cannot be checked against {dataset.version}: {_clip(exc, 120)}"
        if check.modified:
            return (f"{dataset.root} does not match its manifest here ({', '.join(check.modified[:2])}): restore it "
                    "(`skena-bench dataset verify`) to check files run on it")  # fmt: skip
        files = dataset.manifest.files
        sketches = tuple(files.get(e.info["sketch_file"]) if "sketch_file" in e.info else None for e in episodes)
        return SplitFacts(name=split, split_hash=check.split_hash, episodes=episodes, sketches=sketches)


def dataset_problems(r: ResultsFile, facts: SplitFacts) -> tuple[str | None, str | None]:
    """(the first claim of the file that its split's ``facts`` contradict, why some claims cannot be checked).

    Every record's index must be in the split and its episode id, scene and d0 those of the split's episode at
    that index; its sketch_sha256 the sketch that episode shows in this split (under the sketch-shuffle control,
    the sketch of the episode the control shows; user sketches are not the split's, so not checked here). A
    record without sketch_sha256 (a migrated schema-2 file) cannot be checked: the second item says how many.
    """
    split, n = facts.name, len(facts.episodes)
    claimed = r["dataset"]
    if claimed["split_hash"] != facts.split_hash:
        return f"dataset.split_hash {_clip(repr(claimed['split_hash']), 24)} is not {split}'s", None
    if claimed["split_episodes"] not in (None, n):
        return f"dataset.split_episodes is {claimed['split_episodes']}; {split} has {n} episodes", None
    shuffled = sketch_shuffled(r)
    expected = None if r["run"].get("user_sketches") else facts.shuffled_sketches if shuffled else facts.sketches
    unchecked = 0
    for i, record in enumerate(r["episodes"]):
        where, index = _where(i, record), record["index"]
        if index >= n:
            return f"{where}: index {index} is outside {split}'s 0..{n - 1}", None
        problem = record_mismatch(record, facts.episodes[index], index, d0_rel_tol=D0_REL_TOLERANCE, d0_abs_tol=0.0)
        if problem:
            return f"{where}: {problem} in {split}", None
        if expected is None:
            continue
        if record["sketch_sha256"] is None:
            unchecked += 1
        elif record["sketch_sha256"] != expected[index]:
            shown = "the sketch the sketch-shuffle control shows" if shuffled else "the sketch"
            return f"{where}: sketch_sha256 is not {shown} of index {index} in {split} (another split's records?)", None
    if unchecked:
        return None, (f"{unchecked} of {len(r['episodes'])} records have no sketch_sha256 (written before schema 3): "
                      "the sketch each was shown cannot be checked")  # fmt: skip
    return None, None


def sketch_shuffled(r: ResultsFile) -> bool:
    """Whether the run is a sketch-shuffle control (files written before the option existed are not)."""
    return bool(r["run"].get("sketch_shuffle", False))


def _complete(r: ResultsFile, facts: SplitFacts | None) -> bool:
    """Whether the file holds every episode of its split exactly once (validate already refused repeats).

    Against a dataset that is here, whose every record's id has been checked against its index, the indices must be
    the split's; on another dataset, whose episodes cannot be listed, they must be 0..split_episodes-1.
    """
    n = len(facts.episodes) if facts is not None else r["dataset"]["split_episodes"]
    return n is not None and sorted(record["index"] for record in r["episodes"]) == list(range(n))


def verdict(r: ResultsFile, builtins: dict[str, bool], known: KnownDatasets) -> tuple[str, str]:
    """(status, reason) of a valid results file: REFUSED when a claim is false, else MODIFIED, UNVERIFIED (claims
    that cannot be checked here), USER_SKETCHES, PARTIAL, CONTROL, HUMAN or RANKED, in that precedence."""
    refused = impersonation(r["agent"], builtins)
    if refused is None and r["agent"]["spec"] == HUMAN_SPEC:
        refused = human_problem(r)
    unverified = []
    if refused is None and r["task"]["version"] in TASK_VERSIONS:
        refused = task_problem(r)
    elif refused is None:
        checks = " and ".join(f"v{v}" for v in TASK_VERSIONS)
        unverified.append(f"task v{_clip(r['task']['version'], 20)}: this skena-bench can check task {checks}")
    refused = refused or path_problem(r["episodes"])
    if refused:
        return REFUSED, refused
    if not r["dataset"]["comparable"]:
        return MODIFIED, f"ran on data not matching its manifest: {_clip(', '.join(r['dataset']['modified_files']))}"
    facts = known.facts(r["dataset"]["hash"], r["split"])
    dataset = known.dataset(r["dataset"]["hash"])
    if dataset is None:
        unverified.append(f"dataset {_clip(r['dataset']['version'], 40)} (hash {_clip(r['dataset']['hash'], 15)}) is "
                          "not here to check it against: pass its directory (--data)")  # fmt: skip
    elif (r["dataset"]["name"], r["dataset"]["version"]) != (dataset.manifest.name, dataset.version):
        return REFUSED, f"its dataset hash is {dataset.version}'s, but it names {_clip(r['dataset']['version'], 40)}"
    elif isinstance(facts, str):
        unverified.append(facts)
    else:
        false, unchecked = dataset_problems(r, facts)
        if false:
            return REFUSED, false
        unverified += [unchecked] if unchecked else []
    if unverified:
        return UNVERIFIED, "; ".join(unverified)
    if r["run"].get("user_sketches"):
        return USER_SKETCHES, "played on user-drawn sketches: its own subset of the split"
    if not _complete(r, facts if isinstance(facts, SplitFacts) else None):
        total = len(facts.episodes) if isinstance(facts, SplitFacts) else r["dataset"]["split_episodes"]
        return PARTIAL, f"{len(r['episodes'])} of {total if total is not None else 'an unknown number of'} episodes"
    if sketch_shuffled(r):
        return CONTROL, ""
    if r["agent"]["spec"] == HUMAN_SPEC:
        return HUMAN, "a person's play: it cannot be replayed to check it, so it is never ranked"
    return RANKED, ""


def unit_scale(key: str) -> float:
    """What a record's metric ``key`` is multiplied by on the board: 100 for one shown in percent, else 1."""
    return 100.0 if key in PERCENT_METRICS else 1.0


def _run_row(r: ResultsFile, path: Path, status: str, reason: str, data: str | None) -> dict[str, Any]:
    """One run as a table row; every metric recomputed from the episode records, with its scene-bootstrap interval
    (``BOUNDS``); ``results`` is the file itself."""
    agent = r["agent"]
    agg = recompute_aggregates(r["episodes"])
    row: dict[str, Any] = {
        "task_version": r["task"]["version"],
        "dataset_version": r["dataset"]["version"],
        "dataset_hash": r["dataset"]["hash"],
        "agent": agent["name"],
        "agent_version": agent["version"],
        # None becomes "" so that pandas groups and pivots these rows instead of dropping them
        "checkpoint_sha256": agent["checkpoint_sha256"] or "",
        "privileged": agent["privileged"],
        **{key: agent[key] or "" for key in PROVENANCE_FIELDS},
        "git_commit": commit if isinstance(commit := r["environment"].get("git_commit"), str) else "",
        "split": r["split"],
        "status": status,
        "sketch_shuffle": sketch_shuffled(r),
        "episodes": agg["episodes"],
        "errors": agg["errors"],
        "end_time": r["end_time"],
        "file": str(path),
        "reason": reason,
        "used": status != REFUSED,
        "superseded": "",
        "superseded_by": "",
        "reproduced": "",
        "data": data,
        "results": r,
    }
    values = {key: [unit_scale(key) * float(record[key]) for record in r["episodes"]] for key, _ in METRICS}
    intervals = scene_bootstraps(values, [record["scene_id"] for record in r["episodes"]])
    for key, label in METRICS:
        row[label] = agg[key]["mean"]
        row[f"{label} {BOUNDS[0]}"], row[f"{label} {BOUNDS[1]}"] = intervals[key].low, intervals[key].high
    return row


AGENT_BLOCK_IDENTITY = IDENTITY_FIELDS
"""``IDENTITY`` as the keys of a results file's agent block."""
RUN_COLUMNS = [*GROUP, *AGENT, *PROVENANCE, "split", "status", "sketch_shuffle", "episodes", "errors", "end_time",
               "file", "reason", "used", "superseded", "superseded_by", "reproduced", "data", "results",
               *METRIC_COLUMNS]  # fmt: skip
"""The columns of ``runs_table``: ``used`` (on the board: not refused, not superseded), ``reason`` (why a run is
not ranked, or which of several files is used), ``superseded`` (the other files of the same identity, split and
status), ``superseded_by``, ``reproduced`` (``reproduce_rows``), ``data`` (the ``--data`` argument of its dataset)
and ``results`` (the validated file)."""


def record_difference(claimed: EpisodeRecord, replayed: EpisodeRecord) -> str | None:
    """The first field in which two records of one episode differ, wall time and the error's text apart (an error
    must be in both or neither); None when they agree (numbers to 1e-9 relative, 1e-6 absolute)."""
    for key in sorted((set(claimed) | set(replayed)) - {"wall_time"}):
        a, b = claimed.get(key), replayed.get(key)
        if key == "error":
            same = (a is None) == (b is None)
        elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
            same = not isinstance(b, bool) and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-6)
        else:
            same = a == b
        if not same:
            return f"{key}: {_clip(repr(a), 40)} against {_clip(repr(b), 40)}"
    return None


def records_difference(claimed: list[EpisodeRecord], other: list[EpisodeRecord]) -> str | None:
    """Where a record of ``other`` first differs from the record of ``claimed`` with the same index (each must have
    one: ``other`` may hold fewer, a replay of the first episodes); None when they agree."""
    by_index = {record["index"]: record for record in claimed}
    for record in sorted(other, key=lambda rec: rec["index"]):
        mine = by_index.get(record["index"])
        if mine is None:
            return f"episode {record['index']} (no record of it in the file)"
        found = record_difference(mine, record)
        if found:
            return f"episode {record['index']} ({found})"
    return None


def _same_run_difference(a: list[EpisodeRecord], b: list[EpisodeRecord]) -> str | None:
    """Where two files' records differ (they must hold the same episodes); None when they are the same run."""
    if sorted(r["index"] for r in a) != sorted(r["index"] for r in b):
        return "their episodes (the two hold different indices)"
    return records_difference(a, b)


def _supersede(table: pd.DataFrame) -> None:
    """Among files of one identity, split and status, mark all but one as superseded (in place), with why.

    When their records agree, the earliest end time is used (the choice changes no number). When they disagree,
    the earliest is shown with status CONFLICT and none is ranked: an end time is whatever the file says, so no
    rule of the file's own can tell the original from a forged copy.
    """
    used = table[table["used"]]
    for _, same in used.groupby([*GROUP, *AGENT, "split", "status", "sketch_shuffle"], sort=False):
        if len(same) < 2:
            continue
        first, *rest = same.sort_values(["end_time", "file"], kind="stable").index
        chosen = table.at[first, "file"]
        differences = {}
        for i in rest:
            differences[i] = _same_run_difference(table.at[first, "results"]["episodes"],
                                                  table.at[i, "results"]["episodes"])  # fmt: skip
            how = f"records differ at {differences[i]}" if differences[i] else "the same episode records"
            table.loc[i, ["used", "superseded_by", "reason"]] = [False, chosen, f"superseded by {chosen}: {how}"]
        table.at[first, "superseded"] = "; ".join(table.loc[rest, "file"])
        conflict = next((d for d in differences.values() if d), None)
        if conflict:
            table.loc[first, ["status", "reason"]] = [CONFLICT, (
                f"{len(same)} files of this agent on {table.at[first, 'split']} disagree (at {conflict}): none is "
                "ranked; remove the wrong ones")]  # fmt: skip
        else:
            note = f"the earliest of {len(same)} files with the same records"
            table.at[first, "reason"] = "; ".join(filter(None, [table.at[first, "reason"], note]))
        for i in rest:
            warnings.warn(f"{table.at[i, 'file']}: {table.at[i, 'reason']}", stacklevel=3)


def runs_table(paths: Iterable[str | Path], data_dirs: Iterable[str | Path] = ()) -> pd.DataFrame:
    """One row per results file found (``RUN_COLUMNS``), with its status and reason; a file that cannot be read or
    fails a check is a REFUSED row (``used`` false) and a warning, never the end of the table.

    Claims are checked against the embedded dataset and those in ``data_dirs`` (``KnownDatasets``).
    """
    files = result_files(paths)
    builtins = builtin_agents() if files else {}
    known = KnownDatasets(data_dirs) if files else None
    rows = []
    for path in files:
        try:
            r = load_results(path)
        except SchemaError as exc:
            warnings.warn(f"skipping {exc}", stacklevel=2)
            reason = str(exc).removeprefix(f"{path}: ")
            rows.append({"file": str(path), "status": REFUSED, "reason": reason, "used": False})
            continue
        status, reason = verdict(r, builtins, known)
        if status == REFUSED:
            warnings.warn(f"skipping {path}: {reason}", stacklevel=2)
        rows.append(_run_row(r, path, status, reason, known.data.get(r["dataset"]["hash"])))
    table = pd.DataFrame(rows, columns=RUN_COLUMNS)
    if table.empty:
        return table
    table["used"] = table["used"].astype(bool)
    _supersede(table)
    return table


def _replay_command(r: ResultsFile, k: int, out: Path, data: str | None) -> list[str]:
    """``skena-bench eval`` for the first ``k`` episodes of the file's split, as the file says it ran."""
    run, agent = r["run"], r["agent"]
    config = task_config(r)
    command = [sys.executable, "-m", "skena_bench.cli", "eval", "--agent", agent["spec"], "--split", r["split"],
               "--episodes", str(k), "--seed", str(run["seed"]), "--out", str(out), "--workers", "1", "--quiet",
               "--renderer", run.get("renderer", "tiny"), "--resolution", str(config.camera.width),
               "--sketch-size", str(config.sketch_size), "--task-version", config.version]  # fmt: skip
    for key in ("step_timeout", "episode_timeout"):
        command += [f"--{key.replace('_', '-')}", str(run.get(key) or 0)]
    if config.rgb:
        command += ["--rgb", "true"]
    if agent["checkpoint"] and Path(agent["checkpoint"]).is_file():
        command += ["--checkpoint", agent["checkpoint"]]
    if data is not None:
        command += ["--data", data]
    return command


def reproduce_run(r: ResultsFile, k: int, data: str | None = None, timeout: float = REPRODUCE_TIMEOUT) -> str:
    """Replay the first ``k`` episodes of a run in a new process and compare them with its records: ``verified``,
    ``differs at episode X (...)``, ``could not run: ...`` or ``not reproducible (human)``.

    The replay runs ``python -m skena_bench.cli eval`` with the run's agent spec, checkpoint (when its file is here;
    the agent's default otherwise), seed, renderer, resolution, sketch size, rgb, timeouts and data; its agent must
    have the run's identity (the same code and weights), and each replayed record must equal the run's record of the
    same index in every field but the wall time and the error's text.
    """
    if r["agent"]["spec"] == HUMAN_SPEC:
        return "not reproducible (human)"
    n = min(k, r["dataset"]["split_episodes"] or k)
    with tempfile.TemporaryDirectory(prefix="skena-reproduce-") as tmp:
        out = Path(tmp) / "replay.json"
        try:
            done = subprocess.run(_replay_command(r, n, out, data), capture_output=True, text=True, timeout=timeout,
                                  stdin=subprocess.DEVNULL)  # fmt: skip
        except subprocess.TimeoutExpired:
            return f"could not run: no result in {timeout:g} s"
        except (OSError, ValueError) as exc:
            return f"could not run: {_clip(exc, 120)}"
        if done.returncode not in (0, 3):  # 3: some episode ended in an agent error, which the records compare
            said = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
            return f"could not run: {_clip(said, 160)}"
        try:
            replay = load_results(out)
        except SchemaError as exc:
            return f"could not run: {_clip(exc, 160)}"
    for key in AGENT_BLOCK_IDENTITY:
        wanted, found = r["agent"][key], replay["agent"][key]
        if wanted != found:
            return f"could not run: the agent here is not the row's (its {key} is {_clip(found, 20)})"
    found = records_difference(r["episodes"], replay["episodes"])
    return f"differs at {found}" if found else "verified"


def reproduce_rows(runs: pd.DataFrame, k: int, timeout: float = REPRODUCE_TIMEOUT) -> pd.Series:
    """``reproduce_run`` of every used ranked (and human) run of ``runs`` (``runs_table``) over its split's first
    ``k`` episodes, one new process each; the ``reproduced`` column ("" for the runs not replayed)."""
    outcome = pd.Series("", index=runs.index, dtype=object)
    if k <= 0 or runs.empty:
        return outcome
    for i, row in runs[runs["used"] & runs["status"].isin([RANKED, HUMAN])].iterrows():
        data = row["data"] if isinstance(row["data"], str) else None  # beside names pandas holds None as NaN
        outcome[i] = reproduce_run(row["results"], k, data, timeout)
    return outcome


def add_sketch_hashes(path: str | Path, known: KnownDatasets | None = None) -> Path:
    """One-off migration of results we ran ourselves: ``path`` rewritten as schema 3 with every record's
    sketch_sha256 derived from the split its label names, and ``run.sketch_hashes`` saying so.

    A schema-2 file does not say which sketch each episode was shown, so loading it gives None (unverified, never
    ranked). Only a file whose provenance is known (it was run on the split its label says, as our committed
    results were) may be migrated this way: each record gets the manifest's sha256 of that episode's sketch file
    in that split (for a sketch-shuffle control, of the episode whose sketch the control showed). Every other value
    is kept. Run once over ``leaderboard/results`` when schema 3 came; kept to say how those hashes were made.
    """
    from skena_bench.eval.runner import write_json_atomic

    path = Path(path)
    r = load_results(path)
    known = known or KnownDatasets()
    facts = known.facts(r["dataset"]["hash"], r["split"])
    if not isinstance(facts, SplitFacts):
        raise SchemaError(f"{path}: its dataset and split are not here to derive sketch hashes from ({facts})")
    sketches = facts.shuffled_sketches if sketch_shuffled(r) else facts.sketches
    for record in r["episodes"]:
        record["sketch_sha256"] = sketches[record["index"]]
    r["run"]["sketch_hashes"] = SKETCH_HASHES_FROM_LABEL
    return write_json_atomic(r, path)


PER_SPLIT_TEXT = ["file", "superseded", "reason", "reproduced"]
"""Text columns of a run kept per split in the board: ``<split> file`` (the file used), ``<split> superseded`` (the
other files of the same identity, split and status), ``<split> reason``, ``<split> reproduced`` (summed up in the
row's ``reproduced``)."""


def _reproduced_summary(row: pd.Series, splits: list[str]) -> str:
    """One row's ``reproduced`` over its splits: ``verified`` when every replayed split is, else what was not."""
    outcomes = [(s, row[f"{s} reproduced"]) for s in splits if row.get(f"{s} reproduced")]
    if outcomes and all(value == "verified" for _, value in outcomes):
        return "verified"
    return "; ".join(f"{s}: {value}" for s, value in outcomes if value != "verified")


def _provenance_summary(row: pd.Series, splits: list[str], key: str) -> str:
    """One row's provenance field over its splits: the one value its files share, else ``split: value`` each."""
    values = {s: str(row[f"{s} {key}"]) for s in splits if row.get(f"{s} file")}  # the splits the row holds
    distinct = set(values.values())
    if len(distinct) <= 1:
        return distinct.pop() if distinct else ""
    return "; ".join(f"{s}: {value or '-'}" for s, value in values.items())


def leaderboard(runs: pd.DataFrame) -> pd.DataFrame:
    """Wide table: one row per identity, dataset and status, ``<split> <metric>`` columns (each with its interval,
    ``<split> <metric> lo`` and ``hi``: ``BOUNDS``), ranked within datasets.

    Only the used runs of ``runs`` (``runs_table``: not refused, not superseded) appear. Only ``ranked`` rows get
    a rank, by mean SR over the val splits (then mean SPL), agents missing a split after complete ones; the rows
    listed apart (partial, modified data, unverified, conflicting, human, user sketches) follow them with no rank,
    then the sketch-shuffle controls (``sketch_shuffle`` true), also with no rank. Per split, the file used, the
    files it superseded and the reason a run is not ranked; ``reproduced`` says what ``reproduce_rows`` found; the
    ``PROVENANCE`` columns say where the agent's code came from (``_provenance_summary``).
    """
    val = runs[runs["used"] & runs["split"].isin(VAL_SPLITS)] if not runs.empty else runs
    if val.empty:
        return pd.DataFrame()
    index = [*GROUP, *AGENT, "status", "sketch_shuffle"]
    keyed = val.astype({"episodes": int}).set_index([*index, "split"])  # int: refused rows made the column float
    numbers = keyed[[*METRIC_COLUMNS, "episodes"]].unstack("split")
    texts = keyed[PER_SPLIT_TEXT + PROVENANCE].unstack("split").fillna("")
    wide = pd.concat([numbers, texts], axis=1)
    wide.columns = [f"{split} {metric}" for metric, split in wide.columns]
    columns = (*METRIC_COLUMNS, "episodes", *PER_SPLIT_TEXT, *PROVENANCE)
    ordered = [f"{s} {m}" for s in VAL_SPLITS for m in columns if f"{s} {m}" in wide]
    wide = wide[ordered].reset_index()
    present = [s for s in VAL_SPLITS if f"{s} SR" in wide]
    for key in PROVENANCE:
        wide[key] = wide.apply(_provenance_summary, axis=1, splits=present, key=key) if len(wide) else ""
        wide = wide.drop(columns=[f"{s} {key}" for s in present])
    wide["reproduced"] = wide.apply(_reproduced_summary, axis=1, splits=present) if len(wide) else ""
    sr = wide[[f"{s} SR" for s in present]]
    spl = wide[[f"{s} SPL" for s in present]]
    wide["splits"] = sr.notna().sum(axis=1)
    wide["mean SR"] = sr.mean(axis=1)
    wide["mean SPL"] = spl.mean(axis=1)
    wide["unranked"] = wide["status"] != RANKED
    wide["incomplete"] = ~wide["status"].isin([RANKED, CONTROL])  # complete controls before partial ones
    # the newest task and dataset first (task v2 before v1, sor-procedural-v3 before v2), then the ranks
    order = {**dict.fromkeys(GROUP, False), "unranked": True, "sketch_shuffle": True, "incomplete": True,
             "splits": False, "mean SR": False, "mean SPL": False}  # fmt: skip
    wide = wide.sort_values(list(order), ascending=list(order.values())).drop(columns="incomplete")
    ranked = ~wide.pop("unranked")
    wide["rank"] = pd.Series(pd.NA, index=wide.index, dtype="Int64")
    wide.loc[ranked, "rank"] = wide[ranked].groupby(GROUP).cumcount() + 1
    front = [*GROUP, "rank", "status", *BOARD_AGENT, "sketch_shuffle", "splits", "mean SR", "mean SPL", "reproduced"]
    return wide[front + [c for c in wide.columns if c not in front]].reset_index(drop=True)


ADJACENT, STYLE_GAP, VS_CONTROL = "adjacent ranks", "low minus high", "agent minus control"
"""The kinds of comparison (``comparisons``): a ranked agent minus the next one below it on a split; an agent on a
low-style split minus on its high-style split (the same episodes in the two sketch styles); an agent minus its
sketch-shuffle control on a split."""
COMPARED = (("success", "SR"), ("spl", "SPL"))
"""The metrics adjacent agents are compared on; style gaps and controls on the first (SR) only."""
STYLE_PAIRS = (("val_seen_low", "val_seen_high"), ("val_unseen_low", "val_unseen_high"))
"""Splits that hold the same episodes (the same episode ids) in the low and the high sketch style (SPEC section 4)."""
COMPARISONS_CSV = "comparisons.csv"
"""The file of ``comparisons``, beside ``leaderboard.csv``."""
COMPARISON_COLUMNS = [*GROUP, "comparison", "split", "a", "b", "a rank", "b rank", "metric", "a mean", "b mean",
                      "difference", "low", "high", "significant", "episodes", "scenes"]  # fmt: skip
"""The columns of ``comparisons.csv``, one row per pair of runs and metric: ``comparison`` its kind (``ADJACENT``,
``STYLE_GAP``, ``VS_CONTROL``), ``split`` the split (for a style gap ``<low split> - <high split>``), ``a`` and ``b``
the two rows' labels as the board shows them and their ranks, ``a mean`` and ``b mean`` the metric over the paired
episodes, ``difference`` the mean of a - b over them with its 95 % interval ``low`` to ``high`` (the scene bootstrap
of ``stats.paired_difference``), ``significant`` whether that interval excludes zero, ``episodes`` and ``scenes``
how many the pairs cover. SR and SPL in percentage points."""


def comparisons(board: pd.DataFrame, runs: pd.DataFrame, labels: pd.Series) -> pd.DataFrame:
    """Paired differences with scene-bootstrap intervals (``COMPARISON_COLUMNS``), per task and dataset table:

    - ``ADJACENT``: per split, the ranked rows that are not privileged, in rank order, each minus the next one below
      it that holds the split, on SR and SPL (a privileged row is an upper bound, not a competitor);
    - ``STYLE_GAP``: every ranked row's SR on a low split minus on the high split of the same episodes;
    - ``VS_CONTROL``: every ranked row's SR minus its sketch-shuffle control's (the row of the same identity; a
      partial control is compared over the episodes it holds), per split.

    Runs are paired by episode id over the episodes both hold. ``board`` is ``leaderboard(runs)``, ``labels`` its
    ``agent_labels``; ``runs`` give each row's episode records.
    """
    if board.empty:
        return pd.DataFrame(columns=COMPARISON_COLUMNS)
    key = [*GROUP, *AGENT, "status", "sketch_shuffle"]
    used = runs[runs["used"]]
    records = {(*row[key], row["split"]): row["results"]["episodes"] for _, row in used.iterrows()}
    found: list[dict[str, Any]] = []

    def compare(kind: str, i: int, j: int, a_split: str, b_split: str, metrics: tuple[tuple[str, str], ...]) -> None:
        a, b = records.get((*board.loc[i, key], a_split)), records.get((*board.loc[j, key], b_split))
        if a is None or b is None:
            return
        split = a_split if a_split == b_split else f"{a_split} - {b_split}"
        a_ids, b_ids = {r["episode_id"] for r in a}, {r["episode_id"] for r in b}
        for field, metric in metrics:
            scale = unit_scale(field)
            try:
                difference = paired_difference(a, b, field, scale)
            except InvalidArgument as exc:
                warnings.warn(f"{labels[i]} against {labels[j]} on {split}: not compared: {exc}", stacklevel=3)
                return
            a_mean = scale * np.mean([r[field] for r in a if r["episode_id"] in b_ids])
            b_mean = scale * np.mean([r[field] for r in b if r["episode_id"] in a_ids])
            found.append({**board.loc[i, GROUP].to_dict(), "comparison": kind, "split": split, "a": labels[i],
                          "b": labels[j], "a rank": board.at[i, "rank"], "b rank": board.at[j, "rank"],
                          "metric": metric, "a mean": a_mean, "b mean": b_mean,
                          "difference": difference.mean, "low": difference.low, "high": difference.high,
                          "significant": difference.excludes_zero, "episodes": difference.episodes,
                          "scenes": difference.scenes})  # fmt: skip

    for _, group in board.groupby(GROUP, sort=False):
        ranked = group[group["status"] == RANKED].sort_values("rank")
        chain = ranked[~ranked["privileged"].astype(bool)]
        for split in VAL_SPLITS:
            holding = [i for i in chain.index if (*board.loc[i, key], split) in records]
            for upper, lower in zip(holding, holding[1:]):
                compare(ADJACENT, upper, lower, split, split, COMPARED)
        for i in ranked.index:
            for low, high in STYLE_PAIRS:
                compare(STYLE_GAP, i, i, low, high, COMPARED[:1])
        controls = group[group["sketch_shuffle"].astype(bool) & group["status"].isin([CONTROL, PARTIAL])]
        for i in ranked.index:
            for j in controls.index[(controls[IDENTITY] == ranked.loc[i, IDENTITY]).all(axis=1)]:
                for split in VAL_SPLITS:
                    compare(VS_CONTROL, i, j, split, split, COMPARED[:1])
    table = pd.DataFrame(found, columns=COMPARISON_COLUMNS)
    return table.astype({"a rank": "Int64", "b rank": "Int64", "significant": bool})


def _difference_cell(row: pd.Series) -> str:
    significant = " significant" if row["significant"] else ""
    return f"{row['difference']:+.1f} [{row['low']:+.1f}, {row['high']:+.1f}]{significant}"


def comparison_cells(rows: pd.DataFrame) -> pd.DataFrame:
    """``comparisons`` of one table as text, one line per pair of runs: ``comparison``, ``split``, ``a``, ``b``, per
    compared metric ``<metric> a - b`` (``+3.0 [+0.5, +6.8] significant``, ``–`` where not compared), ``episodes``."""
    lines = []
    for (kind, split, a, b), pair in rows.groupby(["comparison", "split", "a", "b"], sort=False):
        line = {"comparison": kind, "split": split, "a": a, "b": b}
        by_metric = pair.set_index("metric")
        for _, metric in COMPARED:
            line[f"{metric} a - b"] = _difference_cell(by_metric.loc[metric]) if metric in by_metric.index else "–"
        lines.append(line | {"episodes": str(pair["episodes"].iloc[0])})
    return pd.DataFrame(lines)


def markdown_cell(value: object) -> str:
    """``value`` as text that stays inside one Markdown table cell: no row breaks, no Markdown, no HTML."""
    text = " ".join(str(value).splitlines())
    for char in MARKDOWN_SPECIAL:
        text = text.replace(char, "\\" + char)
    return html.escape(text)


def csv_cell(value: object) -> object:
    """``value`` with a leading ``'`` when a spreadsheet would run it as a formula (text cells only)."""
    return "'" + value if isinstance(value, str) and value.startswith(CSV_FORMULA_START) else value


def _fmt(value, digits: int = 1) -> str:
    return "–" if value is None or (isinstance(value, float) and np.isnan(value)) else f"{value:.{digits}f}"


DISAMBIGUATION: dict[str, Callable[[str], str]] = {
    "checkpoint_sha256": lambda v: f"checkpoint {v[:8]}" if v else "no checkpoint",
}
"""How a label shows each identity field beyond name and version (``IDENTITY``), when rows sharing a name and
version differ in it. Provenance never enters a label: rows differing only there are one row."""


def agent_labels(board: pd.DataFrame) -> pd.Series:
    """Display label per row: ``name version``, plus what tells apart agents sharing both, plus † if privileged,
    plus ``[sketch-shuffle]`` for a sketch-shuffle control."""
    labels = board["agent"] + " " + board["agent_version"]
    for _, same in board.groupby(["agent", "agent_version"]):
        differing = [key for key in DISAMBIGUATION if same[key].nunique() > 1]
        for i, row in same.iterrows():
            if differing:
                labels[i] += " (" + ", ".join(DISAMBIGUATION[key](row[key]) for key in differing) + ")"
    labels = labels + board["privileged"].map({True: " †", False: ""})
    return labels + board["sketch_shuffle"].map({True: CONTROL_LABEL, False: ""})


def _markdown_table(
    rows: pd.DataFrame, first: str, splits: list[str], labels: pd.Series, last: str | None = None
) -> list[str]:
    """Lines of one Markdown table; ``first`` is the column shown before the agent (rank or status), ``last`` one
    shown after the splits (``reproduced``), if any."""
    tail = f" {last} |" if last else ""
    head = f"| {first} | agent | " + " | ".join(f"{s}<br>{' / '.join(m for _, m in METRICS)}" for s in splits) + " |"
    lines = [head + tail, "|---|---|" + "---|" * len(splits) + ("---|" if last else "")]
    for i, row in rows.iterrows():
        cells = []
        for s in splits:
            values = " / ".join(_fmt(row[f"{s} {m}"], 2 if m == "DTG" else 1) for _, m in METRICS)
            n = row[f"{s} episodes"]
            cells.append(values + ("" if np.isnan(n) else f" ({int(n)} ep)"))
        end = f" {markdown_cell(row[last])} |" if last else ""
        lines.append(f"| {markdown_cell(row[first])} | {markdown_cell(labels[i])} | " + " | ".join(cells) + " |" + end)
    return lines


def _reasons(rows: pd.DataFrame, splits: list[str], labels: pd.Series) -> list[str]:
    """Why each run of ``rows`` is listed apart, one Markdown list item per split with a reason."""
    return [f"- {markdown_cell(labels[i])}, {s}: {markdown_cell(row[f'{s} reason'])}"
            for i, row in rows.iterrows() for s in splits if row.get(f"{s} reason")]  # fmt: skip


def file_notes(runs: pd.DataFrame) -> list[tuple[str, list[tuple[str, str]]]]:
    """(heading, [(file, why)]) of the files not on the board: the refused ones, and the superseded ones."""
    if runs.empty:
        return []
    refused = runs[runs["status"] == REFUSED]
    superseded = runs[(runs["status"] != REFUSED) & ~runs["used"]]
    notes = [("Refused files, never ranked", refused),
             ("Superseded files (another file of the same agent, split and status is used)", superseded)]  # fmt: skip
    return [(heading, list(zip(rows["file"], rows["reason"]))) for heading, rows in notes if len(rows)]


FOOTNOTE = (
    "SR, SPL, SoftSPL and SoftSPL-paper in percent, DTG in metres, all recomputed from the episode records. "
    "SoftSPL-paper (SoftSPL as the paper scores it): as SoftSPL but a successful episode's progress counts as 1; "
    "the variant to set beside the paper's tables. † privileged (uses the true map or pose): an upper bound, not a "
    "competitor. Every claim is checked against the dataset: each record's episode id, index, scene, d0 and the "
    "sketch it was shown, the split's hash, and the task config (the task version's at the run's sizes); a file "
    "failing a check is refused, one whose claims cannot be checked here is listed apart as unverified. Only runs "
    "holding every episode of their split once, on unmodified data, are ranked; partial runs and runs on modified "
    "data are listed apart, and so is a person's play (human: it cannot be replayed). Of several files of one agent, "
    "split and status the earliest is used when their records agree; when they disagree none is ranked "
    "(conflicting). [sketch-shuffle] marks a sketch-shuffle control (each episode played with another episode's "
    "sketch of its split): an agent that scores as well there is not using the sketch; controls are never ranked. "
    "A row is an agent's name, declared version and checkpoint sha256; where its code came from (spec, distribution "
    "and version, source sha256, git commit) is provenance, in the CSV's columns and the HTML page's details. "
    "Each number's 95 % interval is a bootstrap over scenes (the scenes resampled, then the episodes within each "
    f"drawn scene; {DRAWS} draws, seed {SEED}), not over episodes, since a split's episodes share few scenes: in the "
    "CSV as `<split> <metric> lo` and `hi`, on the HTML page in the bars and the intervals table.\n"
)
COMPARISON_NOTE = (
    "Differences a - b in percentage points over the episodes both runs hold (paired by episode id), with the 95 % "
    "interval of the same bootstrap over scenes; significant when the interval excludes zero. adjacent ranks: each "
    "ranked agent (privileged ones aside) minus the next one below it; low minus high: an agent on the same episodes "
    "drawn in the low and the high sketch style; agent minus control: an agent minus its sketch-shuffle control. "
    "All of them are in comparisons.csv."
)


def _comparison_markdown(cells: pd.DataFrame) -> list[str]:
    """Lines of the Markdown table of ``comparison_cells``."""
    lines = ["| " + " | ".join(cells.columns) + " |", "|" + "---|" * len(cells.columns)]
    return lines + ["| " + " | ".join(markdown_cell(v) for v in line) + " |" for line in cells.itertuples(index=False)]


def to_markdown(board: pd.DataFrame, runs: pd.DataFrame | None = None, compared: pd.DataFrame | None = None) -> str:
    """The leaderboard as Markdown: per task and dataset version a ranked table, then the runs listed apart with
    their reasons, then (from ``compared``, ``comparisons``, when given) the paired comparisons, then (from ``runs``,
    when given) the files refused or superseded."""
    notes = file_notes(runs) if runs is not None else []
    pairs = dict(tuple(compared.groupby(GROUP))) if compared is not None else {}
    out = []
    if board.empty:
        out.append("No results yet.\n")
    labels = agent_labels(board) if not board.empty else pd.Series(dtype=str)
    for (task, dataset, digest), group in board.groupby(GROUP, sort=False) if not board.empty else ():
        out.append(f"### task v{markdown_cell(task)}, {markdown_cell(dataset)} "
                   f"(dataset hash {markdown_cell(digest[:12])})\n")  # fmt: skip
        splits = [s for s in VAL_SPLITS if f"{s} SR" in group and group[f"{s} SR"].notna().any()]
        ranked = group["status"] == RANKED
        control = group["sketch_shuffle"].astype(bool)
        apart = ~ranked & ~control
        if ranked.any():
            replayed = "reproduced" if group.loc[ranked, "reproduced"].astype(bool).any() else None
            out += [*_markdown_table(group[ranked], "rank", splits, labels, replayed), ""]
        if apart.any():
            out += ["Listed apart, not ranked:\n", *_markdown_table(group[apart], "status", splits, labels), ""]
        if control.any():
            out += ["Sketch-shuffle controls (each episode played with another episode's sketch of its split), "
                    "not ranked:\n", *_markdown_table(group[control], "status", splits, labels), ""]  # fmt: skip
        why = _reasons(group[~ranked], splits, labels)
        if why:
            out += ["Why they are not ranked:\n", *why, ""]
        if (task, dataset, digest) in pairs:
            out += ["Comparisons, paired by episode, with 95 % intervals of a bootstrap over scenes:\n",
                    *_comparison_markdown(comparison_cells(pairs[task, dataset, digest])), "", COMPARISON_NOTE,
                    ""]  # fmt: skip
    for heading, files in notes:
        out += [f"{heading}:\n", *(f"- {markdown_cell(file)}: {markdown_cell(why)}" for file, why in files), ""]
    if not board.empty or notes:
        out.append(FOOTNOTE)
    return "\n".join(out)


def write_leaderboard(
    paths: Iterable[str | Path],
    out_dir: str | Path,
    html_page: bool = False,
    data_dirs: Iterable[str | Path] = (),
    reproduce: int = 0,
) -> tuple[Path, Path, pd.DataFrame]:
    """Build the leaderboard from results files; writes ``leaderboard.csv``, ``comparisons.csv`` (``comparisons``)
    and ``leaderboard.md`` (and, with ``html_page``, ``leaderboard.html``: ``skena_bench.eval.leaderboard_html``).

    Claims are checked against the embedded dataset and the dataset directories ``data_dirs``. With ``reproduce``
    K > 0, every ranked row's split is replayed over its first K episodes (``reproduce_rows``) and the
    ``reproduced`` column says what the replay found; no row is dropped for it.
    """
    runs = runs_table(paths, data_dirs)
    if reproduce > 0:
        runs["reproduced"] = reproduce_rows(runs, reproduce)
    board = leaderboard(runs)
    labels = agent_labels(board) if not board.empty else pd.Series(dtype=str)
    compared = comparisons(board, runs, labels)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv, md = out / "leaderboard.csv", out / "leaderboard.md"
    board.apply(lambda column: column.map(csv_cell)).to_csv(csv, index=False, float_format="%.4f")
    compared.apply(lambda column: column.map(csv_cell)).to_csv(out / COMPARISONS_CSV, index=False, float_format="%.4f")
    md.write_text(to_markdown(board, runs, compared))
    if html_page:
        from skena_bench.eval.leaderboard_html import to_html

        used = runs[runs["used"]] if not runs.empty else runs
        details = [k for k in BOARD_AGENT if k not in AGENT[:2] + ["privileged"]]  # the label says those
        tables = {key: comparison_cells(rows) for key, rows in compared.groupby(GROUP)}
        page = to_html(board, used, labels, FOOTNOTE, GROUP, AGENT, RANKED, CONTROL, file_notes(runs), details,
                       [m for _, m in METRICS], tables, COMPARISON_NOTE)  # fmt: skip
        (out / "leaderboard.html").write_text(page)
    return csv, md, board
