"""Results files to a leaderboard: one row per agent, the four val splits side by side.

Rows are ranked only against rows of the same task version and dataset (version and
hash); a second submission for the same agent, version, split and benchmark
versions replaces the older one, with a warning.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from skena_bench.dataset.splits import VAL_SPLITS
from skena_bench.eval.schema import SchemaError, load_results

METRICS = (("success", "SR"), ("spl", "SPL"), ("soft_spl", "SoftSPL"), ("dtg", "DTG"))
GROUP = ["task_version", "dataset_version", "dataset_hash"]
AGENT = ["agent", "agent_version", "privileged"]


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


def runs_table(paths: Iterable[str | Path]) -> pd.DataFrame:
    """One row per results file (newest kept per agent, split and versions); invalid files warned about and skipped."""
    rows = []
    for path in result_files(paths):
        try:
            r = load_results(path)
        except SchemaError as exc:
            warnings.warn(f"skipping {exc}", stacklevel=2)
            continue
        agg = r["aggregates"]
        row = {
            "task_version": r["task"]["version"],
            "dataset_version": r["dataset"]["version"],
            "dataset_hash": r["dataset"]["hash"][:12],
            "agent": r["agent"]["name"],
            "agent_version": r["agent"]["version"],
            "privileged": r["agent"]["privileged"],
            "split": r["split"],
            "episodes": agg["episodes"],
            "errors": agg["errors"],
            "end_time": r["end_time"],
            "file": str(path),
        }
        for key, label in METRICS:
            row[label] = agg[key]["mean"]
            row[f"{label} ci95"] = agg[key]["ci95"]
        rows.append(row)
    columns = [*GROUP, *AGENT, "split", "episodes", "errors", "end_time", "file"]
    table = pd.DataFrame(rows, columns=columns + [c for _, m in METRICS for c in (m, f"{m} ci95")])
    if table.empty:
        return table
    table = table.sort_values("end_time")
    key = [*GROUP, "agent", "agent_version", "split"]
    dup = table.duplicated(key, keep="last")
    for _, row in table[dup].iterrows():
        warnings.warn(
            f"{row['file']}: an older submission of {row['agent']} {row['agent_version']} on {row['split']}; "
            "the newest one is used",
            stacklevel=2,
        )
    return table[~dup].reset_index(drop=True)


def leaderboard(runs: pd.DataFrame) -> pd.DataFrame:
    """Wide table: one row per agent and benchmark version, ``<split> <metric>`` columns, ranked within versions.

    Rank is by mean SR over the val splits (then mean SPL); agents missing a split rank after complete ones.
    """
    val = runs[runs["split"].isin(VAL_SPLITS)]
    if val.empty:
        return pd.DataFrame()
    wide = val.pivot_table(index=GROUP + AGENT, columns="split", values=[m for _, m in METRICS] + ["episodes"],
                           aggfunc="first")  # fmt: skip
    wide.columns = [f"{split} {metric}" for metric, split in wide.columns]
    ordered = [f"{s} {m}" for s in VAL_SPLITS for m in (*[m for _, m in METRICS], "episodes") if f"{s} {m}" in wide]
    wide = wide[ordered].reset_index()
    sr = wide[[c for c in wide.columns if c.endswith(" SR")]]
    spl = wide[[c for c in wide.columns if c.endswith(" SPL")]]
    wide["splits"] = sr.notna().sum(axis=1)
    wide["mean SR"] = sr.mean(axis=1)
    wide["mean SPL"] = spl.mean(axis=1)
    wide = wide.sort_values(
        [*GROUP, "splits", "mean SR", "mean SPL"], ascending=[True, True, True, False, False, False]
    )
    wide["rank"] = wide.groupby(GROUP).cumcount() + 1
    front = [*GROUP, "rank", *AGENT, "splits", "mean SR", "mean SPL"]
    return wide[front + [c for c in wide.columns if c not in front]].reset_index(drop=True)


def _fmt(value, digits: int = 1) -> str:
    return "–" if value is None or (isinstance(value, float) and np.isnan(value)) else f"{value:.{digits}f}"


def to_markdown(board: pd.DataFrame) -> str:
    """The leaderboard as Markdown, one table per task and dataset version."""
    if board.empty:
        return "No results yet.\n"
    out = []
    for (task, dataset, digest), group in board.groupby(GROUP, sort=True):
        out.append(f"### task v{task}, {dataset} (dataset hash {digest})\n")
        splits = [s for s in VAL_SPLITS if f"{s} SR" in group]
        head = "| rank | agent | " + " | ".join(f"{s}<br>SR / SPL / SoftSPL / DTG" for s in splits) + " |"
        out += [head, "|---|---|" + "---|" * len(splits)]
        for _, row in group.iterrows():
            name = f"{row['agent']} {row['agent_version']}" + (" †" if row["privileged"] else "")
            cells = []
            for s in splits:
                metrics = " / ".join(_fmt(row[f"{s} {m}"], 2 if m == "DTG" else 1) for _, m in METRICS)
                n = row[f"{s} episodes"]
                cells.append(metrics + ("" if np.isnan(n) else f" ({int(n)} ep)"))
            out.append(f"| {row['rank']} | {name} | " + " | ".join(cells) + " |")
        out.append("")
    out.append("SR, SPL and SoftSPL in percent, DTG in metres. † privileged (uses the true map or pose): an upper "
               "bound, not a competitor.\n")  # fmt: skip
    return "\n".join(out)


def write_leaderboard(paths: Iterable[str | Path], out_dir: str | Path) -> tuple[Path, Path, pd.DataFrame]:
    """Build the leaderboard from results files; writes ``leaderboard.csv`` and ``leaderboard.md``."""
    board = leaderboard(runs_table(paths))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv, md = out / "leaderboard.csv", out / "leaderboard.md"
    board.to_csv(csv, index=False, float_format="%.4f")
    md.write_text(to_markdown(board))
    return csv, md, board
