"""The leaderboard as one self-contained HTML page (``skena-bench leaderboard --html``): no script or style from
elsewhere, so it opens from disk and can be mailed or published as it is.

Per task and dataset version: the ranked table (click a column head to sort; privileged rows marked †, controls
and partial runs in their own tables), each row's details (its identity and where its code came from: spec,
distribution and version, source sha256, checkpoint sha256, git commit), each row's 95 % intervals (a bootstrap over
scenes), the paired comparisons (adjacent ranks, low minus high, agent minus control), per val split a bar chart of
SR and SPL with their intervals, and per agent SR against the episode's geodesic distance (the episode records
binned by distance); under them the files refused or superseded, with why. Every name is escaped (``html.escape``); the
charts are inline SVG drawn here. Nothing is read from disk here: the records come from the runs table, as the
leaderboard checked them.
"""

from __future__ import annotations

import html
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from skena_bench.dataset.splits import VAL_SPLITS

DISTANCE_BINS = (5.0, 10.0, 15.0, 20.0, 30.0)
"""Edges (metres) of the geodesic-distance bins of the SR-against-distance chart (the episodes' 5-30 m range)."""
COLORS = ("#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2", "#edc948", "#b07aa1", "#ff9da7", "#9c755f")

STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em; color: #222; max-width: 1400px; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: right; }
th { background: #f3f3f3; cursor: pointer; user-select: none; }
td.agent, th.agent { text-align: left; }
tr.privileged td { color: #777; font-style: italic; }
.charts { display: flex; flex-wrap: wrap; gap: 1em; }
.note { color: #555; font-size: 0.85em; max-width: 60em; }
table.details td { text-align: left; font-size: 0.85em; }
table.details code { word-break: break-all; }
"""

SORT_SCRIPT = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  table.querySelectorAll("th").forEach(function (th, column) {
    th.addEventListener("click", function () {
      var body = table.tBodies[0], rows = Array.from(body.rows);
      var ascending = th.dataset.order !== "asc";
      th.dataset.order = ascending ? "asc" : "desc";
      rows.sort(function (a, b) {
        var x = a.cells[column].dataset.value, y = b.cells[column].dataset.value;
        var nx = parseFloat(x), ny = parseFloat(y);
        var c = (isNaN(nx) || isNaN(ny)) ? String(x).localeCompare(String(y)) : nx - ny;
        return ascending ? c : -c;
      });
      rows.forEach(function (row) { body.appendChild(row); });
    });
  });
});
"""


def _esc(value: object) -> str:
    return html.escape(str(value), quote=True)


def _number(value: object, digits: int = 1) -> tuple[str, str]:
    """(shown text, sort key) of a table value; a missing value shows a dash and sorts last."""
    if value is None or (isinstance(value, float) and np.isnan(value)) or value is pd.NA:
        return "-", "-1e9"
    return f"{float(value):.{digits}f}", f"{float(value):.6f}"


def _table(rows: pd.DataFrame, labels: pd.Series, first: str, splits: list[str]) -> str:
    head = [f"<th>{_esc(first)}</th>", '<th class="agent">agent</th>', "<th>mean SR</th>"]
    for s in splits:
        head += [f"<th>{_esc(s)} {m}</th>" for m in ("SR", "SPL", "SoftSPL", "DTG")]
    body = []
    for i, row in rows.iterrows():
        shown = row[first] if first != "rank" or pd.notna(row[first]) else "-"
        cells = [f'<td data-value="{_esc(shown)}">{_esc(shown)}</td>',
                 f'<td class="agent" data-value="{_esc(labels[i])}">{_esc(labels[i])}</td>']  # fmt: skip
        text, key = _number(row.get("mean SR"))
        cells.append(f'<td data-value="{key}">{text}</td>')
        for s in splits:
            for m in ("SR", "SPL", "SoftSPL", "DTG"):
                text, key = _number(row.get(f"{s} {m}"), 2 if m == "DTG" else 1)
                cells.append(f'<td data-value="{key}">{text}</td>')
        css = ' class="privileged"' if bool(row["privileged"]) else ""
        body.append(f"<tr{css}>" + "".join(cells) + "</tr>")
    return ('<table class="sortable"><thead><tr>' + "".join(head) + "</tr></thead><tbody>" + "".join(body)
            + "</tbody></table>")  # fmt: skip


def details_table(rows: pd.DataFrame, labels: pd.Series, keys: list[str]) -> str:
    """A folded table of each row's ``keys`` (its identity and provenance columns, as the CSV has them), full
    values: the label says which agent, the details where its code came from."""
    head = '<th class="agent">agent</th><th>status</th>' + "".join(f"<th>{_esc(k)}</th>" for k in keys)
    body = []
    for i, row in rows.iterrows():
        cells = [f'<td class="agent">{_esc(labels[i])}</td>', f"<td>{_esc(row['status'])}</td>"]
        cells += [f"<td><code>{_esc(row[k])}</code></td>" if row[k] else "<td>-</td>" for k in keys]
        body.append("<tr>" + "".join(cells) + "</tr>")
    return ('<details><summary>Details: each row\'s identity (name, version, checkpoint) and provenance</summary>'
            '<table class="details"><thead><tr>' + head + "</tr></thead><tbody>" + "".join(body)
            + "</tbody></table></details>")  # fmt: skip


def intervals_table(rows: pd.DataFrame, labels: pd.Series, splits: list[str], metrics: Sequence[str]) -> str:
    """A folded table of each row's 95 % intervals (``<split> <metric> lo`` and ``hi``): ``mean [lo, hi]`` per split
    and metric."""
    head = '<th class="agent">agent</th><th>status</th>'
    head += "".join(f"<th>{_esc(s)} {_esc(m)}</th>" for s in splits for m in metrics)
    body = []
    for i, row in rows.iterrows():
        cells = [f'<td class="agent">{_esc(labels[i])}</td>', f"<td>{_esc(row['status'])}</td>"]
        for s in splits:
            for m in metrics:
                digits = 2 if m == "DTG" else 1
                mean, low, high = (_number(row.get(f"{s} {m}{end}"), digits)[0] for end in ("", " lo", " hi"))
                cells.append(f"<td>{mean} [{low}, {high}]</td>" if mean != "-" else "<td>-</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return ("<details><summary>Intervals: each number's 95 % interval, a bootstrap over scenes (scenes resampled, "
            'then episodes within each drawn scene)</summary><table class="details"><thead><tr>' + head
            + "</tr></thead><tbody>" + "".join(body) + "</tbody></table></details>")  # fmt: skip


def comparisons_table(cells: pd.DataFrame) -> str:
    """A sortable table of paired comparisons, one line per pair (``leaderboard.comparison_cells``, all text)."""
    head = "".join(f'<th class="agent">{_esc(c)}</th>' if c in ("a", "b") else f"<th>{_esc(c)}</th>"
                   for c in cells.columns)  # fmt: skip
    body = []
    for line in cells.itertuples(index=False):
        row = [f'<td class="agent" data-value="{_esc(v)}">{_esc(v)}</td>' if c in ("a", "b")
               else f'<td data-value="{_esc(v)}">{_esc(v)}</td>' for c, v in zip(cells.columns, line)]  # fmt: skip
        body.append("<tr>" + "".join(row) + "</tr>")
    return ('<table class="sortable comparisons"><thead><tr>' + head + "</tr></thead><tbody>" + "".join(body)
            + "</tbody></table>")  # fmt: skip


def bar_chart(split: str, runs: pd.DataFrame, labels: dict[str, str]) -> str:
    """Inline SVG: SR and SPL (percent) of each agent on ``split``, best SR first, with whiskers from their 95 %
    intervals (``SR lo`` to ``SR hi``: the bootstrap over scenes)."""
    rows = runs[runs["split"] == split].sort_values("SR", ascending=False, kind="stable")
    width, height, left, bottom, top = 560, 60 + 26 * max(len(rows), 1), 230, 30, 24
    scale = (width - left - 20) / 100.0
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" role="img" '
             f'aria-label="SR and SPL on {_esc(split)}">',
             f'<text x="4" y="16" font-size="13" font-weight="bold">{_esc(split)}: SR (dark) and SPL '
             '(light), % with 95 % intervals</text>']  # fmt: skip
    for k, (_, row) in enumerate(rows.iterrows()):
        y = top + 26 * k
        parts.append(f'<text x="{left - 6}" y="{y + 15}" font-size="11" text-anchor="end">'
                     f"{_esc(labels.get(row['key'], row['agent']))}</text>")  # fmt: skip
        for j, (metric, color) in enumerate((("SR", "#2b5d8a"), ("SPL", "#8fb5d9"))):
            mean, lo, hi = float(row[metric]), float(row[f"{metric} lo"]), float(row[f"{metric} hi"])
            yy = y + 2 + 10 * j
            parts.append(f'<rect x="{left}" y="{yy}" width="{mean * scale:.1f}" height="9" fill="{color}">'
                         f"<title>{metric} {mean:.1f} [{lo:.1f}, {hi:.1f}]</title></rect>")  # fmt: skip
            parts.append(f'<line x1="{left + lo * scale:.1f}" x2="{left + hi * scale:.1f}" y1="{yy + 4.5}" '
                         f'y2="{yy + 4.5}" stroke="#000" stroke-width="1"/>')  # fmt: skip
    axis_y = height - bottom + 6
    parts.append(f'<line x1="{left}" x2="{left + 100 * scale:.1f}" y1="{axis_y}" y2="{axis_y}" stroke="#888"/>')
    for tick in (0, 25, 50, 75, 100):
        x = left + tick * scale
        parts.append(f'<text x="{x:.1f}" y="{axis_y + 14}" font-size="10" text-anchor="middle">{tick}</text>')
    parts.append("</svg>")
    return "".join(parts)


def success_by_distance(results: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(SR % per distance bin, episodes per bin) over the episode records of the results files ``results`` (errors
    count as failures)."""
    successes = np.zeros(len(DISTANCE_BINS) - 1)
    counts = np.zeros(len(DISTANCE_BINS) - 1)
    for r in results:
        for record in r["episodes"]:
            k = int(np.searchsorted(DISTANCE_BINS, record["geodesic_distance"], side="right")) - 1
            k = min(max(k, 0), len(counts) - 1)
            counts[k] += 1
            successes[k] += float(record["success"] or 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, 100.0 * successes / counts, np.nan), counts


def distance_chart(series: list[tuple[str, np.ndarray, np.ndarray]]) -> str:
    """Inline SVG: SR (%) against geodesic distance, one line per agent."""
    width, height, left, right, top, bottom = 660, 300, 50, 250, 30, 40
    plot_w, plot_h = width - left - right, height - top - bottom
    centres = [(a + b) / 2 for a, b in zip(DISTANCE_BINS[:-1], DISTANCE_BINS[1:])]
    span = DISTANCE_BINS[-1] - DISTANCE_BINS[0]

    def xy(d: float, sr: float) -> tuple[float, float]:
        return left + (d - DISTANCE_BINS[0]) / span * plot_w, top + plot_h * (1 - sr / 100.0)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" role="img" '
             'aria-label="SR against geodesic distance">',
             f'<text x="{left}" y="16" font-size="13" font-weight="bold">SR (%) against the episode\'s geodesic '
             "distance (m), all val splits</text>",
             f'<rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}" fill="none" stroke="#888"/>']  # fmt: skip
    for edge in DISTANCE_BINS:
        x, _ = xy(edge, 0)
        parts.append(f'<text x="{x:.1f}" y="{top + plot_h + 14}" font-size="10" text-anchor="middle">{edge:g}</text>')
    for tick in (0, 50, 100):
        _, y = xy(DISTANCE_BINS[0], tick)
        parts.append(f'<text x="{left - 6}" y="{y + 3:.1f}" font-size="10" text-anchor="end">{tick}</text>')
    for k, (label, rates, counts) in enumerate(series):
        color = COLORS[k % len(COLORS)]
        points = [xy(c, r) for c, r in zip(centres, rates) if not np.isnan(r)]
        if points:
            path = " ".join(f"{x:.1f},{y:.1f}" for x, y in points)
            parts.append(f'<polyline points="{path}" fill="none" stroke="{color}" stroke-width="2"/>')
            for (x, y), n in zip(points, counts[~np.isnan(rates)]):
                parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="3" fill="{color}"><title>{_esc(label)}: '
                             f"{int(n)} episodes</title></circle>")  # fmt: skip
        ly = top + 14 * k + 8
        parts.append(f'<rect x="{left + plot_w + 10}" y="{ly - 8}" width="10" height="10" fill="{color}"/>'
                     f'<text x="{left + plot_w + 24}" y="{ly + 1}" font-size="11">{_esc(label)}</text>')  # fmt: skip
    parts.append("</svg>")
    return "".join(parts)


def to_html(
    board: pd.DataFrame,
    runs: pd.DataFrame,
    labels: pd.Series,
    footnote: str,
    group_keys: list[str],
    agent_keys: list[str],
    ranked: str,
    control: str,
    notes: Iterable[tuple[str, list[tuple[str, str]]]] = (),
    details: Iterable[str] = (),
    metrics: Sequence[str] = (),
    comparisons: Mapping[tuple, pd.DataFrame] | None = None,
    comparison_note: str = "",
) -> str:
    """The whole page for a leaderboard ``board`` (``leaderboard.leaderboard()``) and its used ``runs``
    (``runs_table()``, with their ``results``): ``group_keys`` are the columns that make one table (task and
    dataset), ``agent_keys`` an agent's identity (its last one the privileged flag), ``ranked`` and ``control`` the
    status of ranked rows and of sketch-shuffle controls (the leaderboard module's ``GROUP``, ``AGENT``, ``RANKED``
    and ``CONTROL``), ``notes`` the files not on the board (``leaderboard.file_notes``: heading, [(file, why)]),
    ``details`` the columns of each row's details (identity and provenance; none: no details), ``metrics`` the
    metrics whose intervals (``<split> <metric> lo`` and ``hi``) the intervals table shows (none: no table),
    ``comparisons`` each table's paired comparisons as text (``leaderboard.comparison_cells``, by the ``group_keys``
    values) and ``comparison_note`` what they mean."""
    GROUP, AGENT, RANKED, CONTROL = group_keys, agent_keys, ranked, control  # noqa: N806 - as the module names them

    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">', "<title>skena-bench leaderboard</title>",
           f"<style>{STYLE}</style></head><body>", "<h1>skena-bench leaderboard</h1>"]  # fmt: skip
    if board.empty:
        out.append("<p>No results yet.</p>")
    else:
        runs = runs.copy()
        runs["key"] = runs[AGENT[:-1]].astype(str).agg("|".join, axis=1) + "|" + runs["sketch_shuffle"].astype(str)
        board_keys = board[AGENT[:-1]].astype(str).agg("|".join, axis=1) + "|" + board["sketch_shuffle"].astype(str)
        label_of = dict(zip(board_keys, labels))
    for (task, dataset, digest), group in board.groupby(GROUP, sort=False) if not board.empty else ():
        out.append(f"<h2>task v{_esc(task)}, {_esc(dataset)} (dataset hash {_esc(str(digest)[:12])})</h2>")
        splits = [s for s in VAL_SPLITS if f"{s} SR" in group and group[f"{s} SR"].notna().any()]
        is_ranked = group["status"] == RANKED
        is_control = group["sketch_shuffle"].astype(bool)
        apart = ~is_ranked & ~is_control
        if is_ranked.any():
            out.append(_table(group[is_ranked], labels, "rank", splits))
        if apart.any():
            out += ["<h3>Listed apart, not ranked</h3>", _table(group[apart], labels, "status", splits)]
        if is_control.any():
            out += ["<h3>Sketch-shuffle controls, not ranked</h3>",
                    _table(group[is_control], labels, "status", splits)]  # fmt: skip
        if details:
            out.append(details_table(group, labels, list(details)))
        if metrics:
            out.append(intervals_table(group, labels, splits, metrics))
        compared = (comparisons or {}).get((task, dataset, digest))
        if compared is not None and len(compared):
            out += ["<h3>Comparisons, paired by episode</h3>", comparisons_table(compared),
                    f'<p class="note">{_esc(comparison_note)}</p>']  # fmt: skip
        mine = runs[(runs["task_version"] == task) & (runs["dataset_version"] == dataset)
                    & (runs["dataset_hash"] == digest)]  # fmt: skip
        charts = [bar_chart(s, mine[mine["status"].isin([RANKED, CONTROL])], label_of) for s in splits]
        out += ['<div class="charts">', *charts, "</div>"]
        series = []
        for key, rows in mine[mine["status"].isin([RANKED, CONTROL]) & mine["split"].isin(VAL_SPLITS)].groupby("key"):
            rates, counts = success_by_distance(list(rows["results"]))
            series.append((label_of.get(key, str(key)), rates, counts))
        out.append(distance_chart(series))
    for heading, files in notes:
        items = "".join(f"<li>{_esc(file)}: {_esc(why)}</li>" for file, why in files)
        out += [f"<h3>{_esc(heading)}</h3>", f'<ul class="note">{items}</ul>']
    out += [f'<p class="note">{_esc(footnote)}</p>', f"<script>{SORT_SCRIPT}</script>", "</body></html>"]
    return "\n".join(out) + "\n"
