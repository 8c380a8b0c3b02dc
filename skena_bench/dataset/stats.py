"""Describing a built dataset: counts, distances, rooms crossed, strokes per sketch, seen against unseen; a figure."""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import ks_2samp

from skena_bench.core import SketchStyle
from skena_bench.dataset.splits import VAL_SPLITS, Split
from skena_bench.dataset.store import Dataset
from skena_bench.errors import InvalidArgument
from skena_bench.plotting import pyplot, save_figure

DISTANCE_BINS = (5, 10, 15, 20, 25, 30)
VAL_GROUPS = ("val_seen", "val_unseen")


def dataset_stats(dataset: Dataset) -> dict[str, Any]:
    """Per split: episodes, scenes, geodesic distance histogram, rooms crossed, strokes per sketch; and val_seen
    against val_unseen (``seen_vs_unseen``)."""
    out: dict[str, Any] = {"dataset": dataset.version, "hash": dataset.hash, "splits": {}}
    out["scenes"] = {g: sum(1 for s in dataset.manifest.scenes.values() if s.group == g) for g in ("seen", "unseen")}
    for name in dataset.split_names():
        split = dataset.manifest.splits[name]
        entry: dict[str, Any] = {k: v for k, v in dataclasses.asdict(split).items() if v is not None}
        if name in VAL_SPLITS or split.materialised:
            eps = dataset.split(name).episodes
            d = np.array([e.geodesic_distance for e in eps])
            rooms = np.array([len(set(e.rooms)) for e in eps])
            entry["geodesic_histogram"] = np.histogram(d, bins=DISTANCE_BINS)[0].tolist()
            entry["geodesic_mean"] = float(d.mean())
            entry["rooms_crossed_mean"] = float(rooms.mean())
            entry["rooms_crossed_max"] = int(rooms.max())
            entry["distinct_scenes"] = len({e.scene_id for e in eps})
            if Split(name).is_val:
                strokes = np.array([e.info["strokes"] for e in eps])
                entry["strokes_mean"] = float(strokes.mean())
                entry["strokes_range"] = [int(strokes.min()), int(strokes.max())]
        out["splits"][name] = entry
    out["seen_vs_unseen"] = seen_vs_unseen(dataset)
    out["quality"] = dict(dataset.manifest.quality)
    return out


def seen_vs_unseen(dataset: Dataset) -> dict[str, Any]:
    """The val groups side by side: per group the scenes its episodes lie in, episodes per scene (min, median,
    max), mean d0 and the d0 histogram (over the d0 strata's bins, or 5 m bins for a dataset without), and a
    two-sample Kolmogorov-Smirnov test of the two groups' d0 (``scipy.stats.ks_2samp``: a p-value well above 0.05
    says nothing tells the distributions apart)."""
    strata = dataset.manifest.config.d0_strata
    edges = [float(e) for e in (strata.edges if strata is not None else DISTANCE_BINS)]
    out: dict[str, Any] = {"edges": edges, "stratified": strata is not None, "groups": {}}
    d0 = {}
    for group in VAL_GROUPS:
        eps = dataset.split(f"{group}_low").episodes  # both styles share the episodes
        d0[group] = np.array([e.geodesic_distance for e in eps])
        per_scene = sorted(Counter(e.scene_id for e in eps).values())
        out["groups"][group] = {
            "episodes": len(eps),
            "scenes": len(per_scene),
            "episodes_per_scene": [per_scene[0], float(np.median(per_scene)), per_scene[-1]],
            "geodesic_mean": float(d0[group].mean()),
            "geodesic_histogram": np.histogram(d0[group], bins=edges)[0].tolist(),
        }
    test = ks_2samp(d0["val_seen"], d0["val_unseen"])
    out["ks_statistic"], out["ks_pvalue"] = float(test.statistic), float(test.pvalue)
    return out


def format_stats(stats: dict[str, Any]) -> str:
    """The stats as a Markdown table."""
    bins = " | ".join(f"{a}-{b} m" for a, b in zip(DISTANCE_BINS, DISTANCE_BINS[1:]))
    lines = [
        f"{stats['dataset']}  (hash {stats['hash'][:16]}...)  scenes: {stats['scenes']['seen']} seen, "
        f"{stats['scenes']['unseen']} unseen",
        "",
        f"| split | episodes | scenes | mean d0 (m) | {bins} | rooms crossed (mean / max) "
        "| strokes per sketch (mean, range) |",
        "|---|---|---|---|" + "---|" * (len(DISTANCE_BINS) - 1) + "---|---|",
    ]
    for name, e in stats["splits"].items():
        if "geodesic_histogram" not in e:
            lines.append(f"| {name} | {e['episodes']} (on demand) | {e['scenes']} |" + " |" * (len(DISTANCE_BINS) + 2))
            continue
        hist = " | ".join(str(v) for v in e["geodesic_histogram"])
        strokes = (
            f"{e['strokes_mean']:.1f} ({e['strokes_range'][0]}-{e['strokes_range'][1]})" if "strokes_mean" in e else ""
        )
        lines.append(
            f"| {name} | {e['episodes']} | {e['distinct_scenes']} | {e['geodesic_mean']:.1f} | {hist} | "
            f"{e['rooms_crossed_mean']:.1f} / {e['rooms_crossed_max']} | {strokes} |"
        )
    lines += ["", *_format_seen_vs_unseen(stats["seen_vs_unseen"])]
    q = stats["quality"]
    if q:
        lines += ["", "quality checks: " + ", ".join(f"{k} {v}" for k, v in q.items())]
    return "\n".join(lines)


def _format_seen_vs_unseen(comparison: dict[str, Any]) -> list[str]:
    """The val groups' scenes, episodes per scene and d0 histograms as a Markdown table, and the KS test's line."""
    edges = comparison["edges"]
    bins = " | ".join(f"{a:g}-{b:g}" for a, b in zip(edges, edges[1:]))
    how = "the d0 strata's bins" if comparison["stratified"] else "no d0 strata: 5 m bins"
    lines = [
        f"val_seen against val_unseen (d0 in m, {how}):",
        "",
        f"| group | episodes | scenes | episodes per scene (min / median / max) | mean d0 (m) | {bins} |",
        "|---|---|---|---|---|" + "---|" * (len(edges) - 1),
    ]
    for group, g in comparison["groups"].items():
        low, median, high = g["episodes_per_scene"]
        hist = " | ".join(str(v) for v in g["geodesic_histogram"])
        lines.append(f"| {group} | {g['episodes']} | {g['scenes']} | {low} / {median:g} / {high} | "
                     f"{g['geodesic_mean']:.2f} | {hist} |")  # fmt: skip
    lines += ["", f"two-sample Kolmogorov-Smirnov test of d0, val_seen against val_unseen: statistic "
              f"{comparison['ks_statistic']:.4f}, p-value {_p_value(comparison['ks_pvalue'])}"]  # fmt: skip
    return lines


def _p_value(p: float) -> str:
    """A p-value for a person: three decimals, or two significant digits below 0.001."""
    return f"{p:.3f}" if p >= 0.001 else f"{p:.1e}"


def _figure_problem(out: Path, formats: dict[str, str]) -> str | None:
    """Why the figure cannot be written to ``out`` (a folder, no picture format, a file on the way), or None."""
    if out.is_dir():
        return f"is a folder; give a file name such as {out / 'stats.png'}"
    if out.suffix.lower().lstrip(".") not in formats:
        return f"has no picture format matplotlib writes ({out.suffix or 'no suffix'}); end it in .png, .pdf or .svg"
    blocking = [p for p in out.parents if p.exists() and not p.is_dir()]
    return f"cannot be written: {blocking[0]} is a file, not a folder" if blocking else None


def stats_figure(dataset: Dataset, out: str | Path) -> Path:
    """Histograms of d0 (val_seen against val_unseen, the KS test in the title), rooms crossed and strokes per
    sketch for the val splits."""
    out = Path(out)
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    problem = _figure_problem(out, fig.canvas.get_supported_filetypes())
    if problem:
        plt.close(fig)
        raise InvalidArgument(f"--figure {out} {problem}")
    comparison = seen_vs_unseen(dataset)
    for name in VAL_SPLITS:
        eps, split = dataset.split(name).episodes, Split(name)
        if split.style is SketchStyle.LOW:  # both styles share the episodes: their distances and rooms once
            # outlines, not filled bars: two equal histograms stay two lines
            axes[0].hist([e.geodesic_distance for e in eps], bins=np.arange(5, 31, 1), histtype="step", lw=1.8,
                         linestyle="-" if split.group == "val_seen" else "--", label=split.group)  # fmt: skip
            axes[1].hist([len(set(e.rooms)) for e in eps], bins=np.arange(1.5, 9.5, 1), alpha=0.5, label=split.group)
        axes[2].hist([e.info["strokes"] for e in eps], bins=30, alpha=0.5, label=name)
    axes[0].set_title(f"d0: KS statistic {comparison['ks_statistic']:.3f}, p = {_p_value(comparison['ks_pvalue'])}",
                      fontsize=10)  # fmt: skip
    axes[0].set_xlabel("geodesic start-goal distance d0 (m)")
    axes[1].set_xlabel("rooms crossed by the shortest path")
    axes[2].set_xlabel("strokes (high) / polygon vertices (low) per sketch")
    for ax in axes:
        ax.set_ylabel("episodes")
        ax.legend()
    return save_figure(fig, out, f"{dataset.version}: val splits")
