"""Results files to a leaderboard: one row per agent identity, the four val splits side by side.

Nothing a file claims is taken on trust. Every number is recomputed from the episode
records (``validate`` has already refused files whose records break the metric formulas
or whose aggregates disagree with them). A split is ranked only when the file holds
every episode of that split exactly once, on data that matched its manifest; other runs
are listed apart. Rows are ranked only against rows of the same task version and dataset
(version and full hash). A row is an agent's full identity, not its display name, and a
file claiming a built-in agent's name must be that built-in. A second submission of the
same identity, split and status replaces the older one, with a warning. A sketch-shuffle control (a run
whose every episode was shown another episode's sketch, ``run.sketch_shuffle``) is never ranked: it is listed
apart, as a control beside the agent's real result, and the CSV's ``sketch_shuffle`` column marks it.
"""

from __future__ import annotations

import html
import unicodedata
import warnings
from collections.abc import Callable, Iterable
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from skena_bench.agents import builtin_agents
from skena_bench.dataset.splits import VAL_SPLITS
from skena_bench.dataset.store import Dataset, DatasetError
from skena_bench.eval.schema import AgentBlock, ResultsFile, SchemaError, load_results, recompute_aggregates

METRICS = (("success", "SR"), ("spl", "SPL"), ("soft_spl", "SoftSPL"), ("soft_spl_paper", "SoftSPL-paper"),
           ("dtg", "DTG"))  # fmt: skip
GROUP = ["task_version", "dataset_version", "dataset_hash"]
IDENTITY = ["agent", "agent_version", "spec", "distribution", "distribution_version", "source_sha256",
            "checkpoint_sha256"]  # fmt: skip
"""What makes two rows the same agent. source_sha256 is in it: it hashes the bytes of the defining file, which an
install copies unchanged, so it differs only where the code differs (a local edit under an unchanged version)."""
AGENT = [*IDENTITY, "privileged"]
RANKED, PARTIAL, MODIFIED = "ranked", "partial", "modified data"
"""A run's status: only ranked runs are ranked; the others are listed apart."""
CONTROL = "sketch-shuffle control"
"""The status of a complete sketch-shuffle run on unmodified data: a control, listed apart, never ranked (a partial
or modified-data control keeps that status; its ``sketch_shuffle`` column says it is a control)."""
USER_SKETCHES = "user sketches"
"""The status of a run on user-drawn sketches (``run.user_sketches``): its own subset of a split, never ranked."""
CONTROL_LABEL = " [sketch-shuffle]"
"""Appended to the label of every sketch-shuffle row in the Markdown."""
BUILTIN_DISTRIBUTION = "skena-bench"
CSV_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
"""First characters that make a spreadsheet read a CSV cell as a formula."""
MARKDOWN_SPECIAL = "\\`*_[]|~"
"""Characters that start Markdown syntax inside a table cell; backslash first so it escapes only itself."""


def result_files(paths: Iterable[str | Path]) -> list[Path]:
    """Results files named, or found (``*.json``) under the directories named."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(q for q in p.rglob("*.json") if not q.name.startswith("."))
        elif p.is_file():
            files.append(p)
        else:
            raise FileNotFoundError(f"no results file or directory {p}")
    return files


def _plain(name: str) -> str:
    """A name as a reader sees it: NFKC, invisible characters dropped, case and surrounding space ignored."""
    visible = "".join(c for c in unicodedata.normalize("NFKC", name) if not unicodedata.category(c).startswith("C"))
    return visible.strip().casefold()


def impersonation(agent: AgentBlock, builtins: dict[str, bool]) -> str | None:
    """Why ``agent`` falsely claims to be a built-in agent; None when it claims none or is that built-in.

    ``builtins`` maps the built-in names to their privileged flag (``agents.builtin_agents()``); a built-in's
    display name is its registered name.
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


def _complete(r: ResultsFile, embedded_hash: str | None, embedded_ids: Callable[[str], frozenset[str] | None]) -> bool:
    """Whether the file holds every episode of its split exactly once (validate already refused repeats).

    On the embedded dataset the episode ids must be the split's; on another dataset, whose episodes this
    skena-bench cannot list, the indices must be 0..split_episodes-1.
    """
    records = r["episodes"]
    if r["dataset"]["hash"] == embedded_hash:
        return {record["episode_id"] for record in records} == embedded_ids(r["split"])
    n = r["dataset"]["split_episodes"]
    return n is not None and sorted(record["index"] for record in records) == list(range(n))


def _embedded_hash() -> str | None:
    """The embedded dataset's hash, read now (it changes whenever the dataset is rebuilt); None if unreadable."""
    try:
        return Dataset().hash
    except DatasetError as exc:
        warnings.warn(f"the embedded dataset cannot be read ({exc}); no file counts as run on it", stacklevel=3)
        return None


def _embedded_split_ids(split: str) -> frozenset[str] | None:
    """Episode ids of one split of the embedded dataset; None when the dataset has no such split."""
    try:
        return frozenset(e.episode_id for e in Dataset().split(split).episodes)
    except (DatasetError, ValueError):  # an unknown or unmaterialised split: nothing to be complete against
        return None


def sketch_shuffled(r: ResultsFile) -> bool:
    """Whether the run is a sketch-shuffle control (files written before the option existed are not)."""
    return bool(r["run"].get("sketch_shuffle", False))


def _status(r: ResultsFile, complete: bool) -> str:
    """RANKED, CONTROL, USER_SKETCHES, PARTIAL or MODIFIED: data that did not match its manifest outranks
    completeness, a run on user sketches is its own subset, and a complete sketch-shuffle run is a control."""
    if not r["dataset"]["comparable"]:
        return MODIFIED
    if r["run"].get("user_sketches"):
        return USER_SKETCHES
    if not complete:
        return PARTIAL
    return CONTROL if sketch_shuffled(r) else RANKED


def _run_row(r: ResultsFile, path: Path, status: str) -> dict[str, Any]:
    """One run as a table row; every metric recomputed from the episode records."""
    agent = r["agent"]
    agg = recompute_aggregates(r["episodes"])
    row: dict[str, Any] = {
        "task_version": r["task"]["version"],
        "dataset_version": r["dataset"]["version"],
        "dataset_hash": r["dataset"]["hash"],
        "agent": agent["name"],
        "agent_version": agent["version"],
        # None becomes "" so that pandas groups and pivots these rows instead of dropping them
        **{key: agent[key] or "" for key in IDENTITY[2:]},
        "privileged": agent["privileged"],
        "split": r["split"],
        "status": status,
        "sketch_shuffle": sketch_shuffled(r),
        "episodes": agg["episodes"],
        "errors": agg["errors"],
        "end_time": r["end_time"],
        "file": str(path),
    }
    for key, label in METRICS:
        row[label] = agg[key]["mean"]
        row[f"{label} ci95"] = agg[key]["ci95"]
    return row


def runs_table(paths: Iterable[str | Path]) -> pd.DataFrame:
    """One row per results file, newest kept per identity, split and status; refused files warned about, skipped."""
    files = result_files(paths)
    builtins = builtin_agents() if files else {}
    embedded_hash = _embedded_hash() if files else None
    embedded_ids = cache(_embedded_split_ids)
    rows = []
    for path in files:
        try:
            r = load_results(path)
        except SchemaError as exc:
            warnings.warn(f"skipping {exc}", stacklevel=2)
            continue
        refused = impersonation(r["agent"], builtins)
        if refused:
            warnings.warn(f"skipping {path}: {refused}", stacklevel=2)
            continue
        rows.append(_run_row(r, path, _status(r, _complete(r, embedded_hash, embedded_ids))))
    columns = [*GROUP, *AGENT, "split", "status", "sketch_shuffle", "episodes", "errors", "end_time", "file"]
    table = pd.DataFrame(rows, columns=columns + [c for _, m in METRICS for c in (m, f"{m} ci95")])
    if table.empty:
        return table
    table = table.sort_values("end_time", kind="stable")
    # status and sketch_shuffle are part of the key: a partial or modified run never replaces a complete one of the
    # same identity, nor a sketch-shuffle control the agent's real result (or the other way round)
    dup = table.duplicated([*GROUP, *AGENT, "split", "status", "sketch_shuffle"], keep="last")
    for _, row in table[dup].iterrows():
        warnings.warn(
            f"{row['file']}: an older submission of {row['agent']} {row['agent_version']} ({row['spec']}) on "
            f"{row['split']}{' (sketch-shuffle control)' if row['sketch_shuffle'] else ''}; the newest one is used",
            stacklevel=2,
        )
    return table[~dup].reset_index(drop=True)


def leaderboard(runs: pd.DataFrame) -> pd.DataFrame:
    """Wide table: one row per identity, dataset and status, ``<split> <metric>`` columns, ranked within datasets.

    Only ``ranked`` rows get a rank, by mean SR over the val splits (then mean SPL), agents missing a split
    after complete ones; partial and modified-data rows follow them with no rank, then the sketch-shuffle
    controls (``sketch_shuffle`` true), also with no rank.
    """
    val = runs[runs["split"].isin(VAL_SPLITS)]
    if val.empty:
        return pd.DataFrame()
    index = [*GROUP, *AGENT, "status", "sketch_shuffle"]
    wide = val.set_index([*index, "split"])[[m for _, m in METRICS] + ["episodes"]].unstack("split")
    wide.columns = [f"{split} {metric}" for metric, split in wide.columns]
    ordered = [f"{s} {m}" for s in VAL_SPLITS for m in (*[m for _, m in METRICS], "episodes") if f"{s} {m}" in wide]
    wide = wide[ordered].reset_index()
    sr = wide[[c for c in wide.columns if c.endswith(" SR")]]
    spl = wide[[c for c in wide.columns if c.endswith(" SPL")]]
    wide["splits"] = sr.notna().sum(axis=1)
    wide["mean SR"] = sr.mean(axis=1)
    wide["mean SPL"] = spl.mean(axis=1)
    wide["unranked"] = wide["status"] != RANKED
    wide["incomplete"] = ~wide["status"].isin([RANKED, CONTROL])  # complete controls before partial ones
    order = {**dict.fromkeys(GROUP, True), "unranked": True, "sketch_shuffle": True, "incomplete": True,
             "splits": False, "mean SR": False, "mean SPL": False}  # fmt: skip
    wide = wide.sort_values(list(order), ascending=list(order.values())).drop(columns="incomplete")
    ranked = ~wide.pop("unranked")
    wide["rank"] = pd.Series(pd.NA, index=wide.index, dtype="Int64")
    wide.loc[ranked, "rank"] = wide[ranked].groupby(GROUP).cumcount() + 1
    front = [*GROUP, "rank", "status", *AGENT, "sketch_shuffle", "splits", "mean SR", "mean SPL"]
    return wide[front + [c for c in wide.columns if c not in front]].reset_index(drop=True)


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
    "spec": lambda v: v,
    "distribution": lambda v: v or "no distribution",
    "distribution_version": lambda v: v or "no version",
    "source_sha256": lambda v: f"source {v[:8]}" if v else "source unknown",
    "checkpoint_sha256": lambda v: f"checkpoint {v[:8]}" if v else "no checkpoint",
}
"""How a label shows each identity field, when rows sharing a name and version differ in it."""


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


def _markdown_table(rows: pd.DataFrame, first: str, splits: list[str], labels: pd.Series) -> list[str]:
    """Lines of one Markdown table; ``first`` is the column shown before the agent (rank or status)."""
    head = f"| {first} | agent | " + " | ".join(f"{s}<br>{' / '.join(m for _, m in METRICS)}" for s in splits) + " |"
    lines = [head, "|---|---|" + "---|" * len(splits)]
    for i, row in rows.iterrows():
        cells = []
        for s in splits:
            values = " / ".join(_fmt(row[f"{s} {m}"], 2 if m == "DTG" else 1) for _, m in METRICS)
            n = row[f"{s} episodes"]
            cells.append(values + ("" if np.isnan(n) else f" ({int(n)} ep)"))
        lines.append(f"| {markdown_cell(row[first])} | {markdown_cell(labels[i])} | " + " | ".join(cells) + " |")
    return lines


FOOTNOTE = (
    "SR, SPL, SoftSPL and SoftSPL-paper in percent, DTG in metres, all recomputed from the episode records. "
    "SoftSPL-paper (SoftSPL as the paper scores it): as SoftSPL but a successful episode's progress counts as 1; "
    "the variant to set beside the paper's tables. † privileged (uses the true map or pose): an upper bound, not a "
    "competitor. Only runs holding every episode of their split once, on unmodified data, are ranked; partial runs "
    "and runs on modified data are listed apart. [sketch-shuffle] marks a sketch-shuffle control (each episode played "
    "with another episode's sketch of its split): an agent that scores as well there is not using the sketch; "
    "controls are never ranked.\n"
)


def to_markdown(board: pd.DataFrame) -> str:
    """The leaderboard as Markdown: per task and dataset version a ranked table, then the runs listed apart."""
    if board.empty:
        return "No results yet.\n"
    labels = agent_labels(board)
    out = []
    for (task, dataset, digest), group in board.groupby(GROUP, sort=True):
        out.append(f"### task v{markdown_cell(task)}, {markdown_cell(dataset)} "
                   f"(dataset hash {markdown_cell(digest[:12])})\n")  # fmt: skip
        splits = [s for s in VAL_SPLITS if f"{s} SR" in group and group[f"{s} SR"].notna().any()]
        ranked = group["status"] == RANKED
        control = group["sketch_shuffle"].astype(bool)
        apart = ~ranked & ~control
        if ranked.any():
            out += [*_markdown_table(group[ranked], "rank", splits, labels), ""]
        if apart.any():
            out += ["Listed apart, not ranked:\n", *_markdown_table(group[apart], "status", splits, labels), ""]
        if control.any():
            out += ["Sketch-shuffle controls (each episode played with another episode's sketch of its split), "
                    "not ranked:\n", *_markdown_table(group[control], "status", splits, labels), ""]  # fmt: skip
    out.append(FOOTNOTE)
    return "\n".join(out)


def write_leaderboard(
    paths: Iterable[str | Path], out_dir: str | Path, html_page: bool = False
) -> tuple[Path, Path, pd.DataFrame]:
    """Build the leaderboard from results files; writes ``leaderboard.csv`` and ``leaderboard.md`` (and, with
    ``html_page``, ``leaderboard.html``: ``skena_bench.eval.leaderboard_html``)."""
    runs = runs_table(paths)
    board = leaderboard(runs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv, md = out / "leaderboard.csv", out / "leaderboard.md"
    board.apply(lambda column: column.map(csv_cell)).to_csv(csv, index=False, float_format="%.4f")
    md.write_text(to_markdown(board))
    if html_page:
        from skena_bench.eval.leaderboard_html import to_html

        labels = agent_labels(board) if not board.empty else pd.Series(dtype=str)
        page = to_html(board, runs, labels, FOOTNOTE, GROUP, AGENT, RANKED, CONTROL)
        (out / "leaderboard.html").write_text(page)
    return csv, md, board
