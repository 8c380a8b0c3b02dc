"""sketchnav's numbers for its README: results beside the controls, paired by episode with a scene bootstrap, the
goal belief's error along the episodes, and the failures by cause.

    python -m skena_baselines.sketchnav.report leaderboard/results --traces runs/sketchnav/rec \\
        --figure docs/sketchnav_goal_error.png --out baselines/sketchnav/results.md

``leaderboard/results`` holds the results files (``sketchnav_<split>.json`` and the ``_sketch-shuffle`` controls);
``--traces`` the ``--record`` directories of the real runs, one per split (``<traces>/<split>/*.json``), as
``leaderboard/run_sketchnav.sh`` writes them.

- **Paired differences** (agent minus control, or one split's agent minus another's on the same episodes) with a
  95 % interval from a bootstrap over scenes: the scenes are resampled, then the episodes within each drawn scene
  (SPEC section 5's intervals, ``skena_bench.eval.stats``; 400 unseen episodes come from only 11 scenes).
- **Goal error at steps 0, 25, 50, 100, 200**: the distance between the belief's goal and the true goal, in the
  start frame, metres. An episode that ended before step k counts with its last estimate (what it stopped on), so
  the curve is over the same episodes at every step. Step 0 is the prior's mode: one constant scale times the
  marker offset, turned by the heading.
- **Failures by cause**, from each failed episode's last estimate: off by more than 1 m mostly along the
  start-goal direction (wrong scale) or mostly across it (wrong rotation or shape); within 1 m but the goal not
  reached in the step budget (a door the sketch shows that the scene blocks, a detour the sketch hides, the
  planner caught in a loop); STOP called at the estimate with the goal still more than 1 m away by the floor (the
  estimate on the wrong side of a wall, a goal in a room drawn too small); the agent raised an error.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from skena_bench.dataset.splits import VAL_SPLITS

STEPS = (0, 25, 50, 100, 200)
CAUSES = (
    "wrong scale",
    "wrong rotation or shape",
    "estimate right, goal not reached in time",
    "stopped at the estimate, goal > 1 m away",
    "agent error",
)


def load(directory: Path, agent: str) -> dict[tuple[str, bool], dict[str, Any]]:
    """(split, sketch_shuffle) -> results of ``agent`` in ``directory``."""
    found = {}
    for path in sorted(directory.glob("*.json")):
        data = json.loads(path.read_text())
        if data.get("agent", {}).get("name") == agent and "episodes" in data:
            found[(data["split"], bool(data["run"].get("sketch_shuffle", False)))] = data
    return found


def paired(
    a: dict[str, Any], b: dict[str, Any], key: str = "success", scale: float = 100.0
) -> tuple[float, float, float]:
    """(mean, low, high) of ``a - b`` per episode, paired by episode id, with the leaderboard's scene bootstrap."""
    from skena_bench.eval.stats import paired_difference

    interval = paired_difference(a["episodes"], b["episodes"], key, scale)
    return interval.mean, interval.low, interval.high


def traces(directory: Path) -> list[dict[str, Any]]:
    return [d for p in sorted(directory.glob("*.json")) if (d := json.loads(p.read_text())).get("format")]


def goal_errors(runs: list[dict[str, Any]]) -> np.ndarray:
    """(episodes, len(STEPS)) goal errors, metres, each episode's last estimate carried past its end."""
    out = np.full((len(runs), len(STEPS)), np.nan)
    for i, d in enumerate(runs):
        goals = [g for g in d["trace"].get("goal", []) if g is not None]
        if not goals:
            continue
        true = d["goal"]["start_frame"]
        for j, k in enumerate(STEPS):
            out[i, j] = math.dist(goals[min(k, len(goals) - 1)], true)
    return out


def cause(d: dict[str, Any]) -> str | None:
    """Why a traced episode failed (``CAUSES``), or None when it succeeded."""
    record = d["record"]
    if record.get("success"):
        return None
    if record.get("error"):
        return CAUSES[4]
    goals = [g for g in d["trace"].get("goal", []) if g is not None]
    if not goals:
        return CAUSES[4]
    est, true = np.asarray(goals[-1]), np.asarray(d["goal"]["start_frame"])
    if np.linalg.norm(est - true) > 1.0:
        radial = abs(np.linalg.norm(est) - np.linalg.norm(true))
        across = np.linalg.norm(true) * abs(math.remainder(math.atan2(est[1], est[0]) - math.atan2(true[1], true[0]),
                                                           2 * math.pi))  # fmt: skip
        return CAUSES[0] if radial >= across else CAUSES[1]
    return CAUSES[3] if record.get("called_stop") else CAUSES[2]


def figure(errors: dict[str, np.ndarray], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for split, e in errors.items():
        line = axes[0].plot(STEPS, np.nanmedian(e, axis=0), marker="o", label=split)[0]
        q1, q3 = np.nanpercentile(e, [25, 75], axis=0)
        axes[0].fill_between(STEPS, q1, q3, color=line.get_color(), alpha=0.12)
        axes[1].plot(STEPS, 100 * np.nanmean(e <= 1.0, axis=0), marker="o", label=split)
    axes[0].set(xlabel="step", ylabel="goal error, m (median, quartiles)", title="sketchnav's goal belief")
    axes[1].set(xlabel="step", ylabel="% of episodes within 1 m", ylim=(0, 100), title="estimates within 1 m")
    for ax in axes:
        ax.set_xticks(STEPS)
        ax.grid(alpha=0.3)
    axes[1].legend(loc="lower right", fontsize=8)
    fig.text(0.01, 0.01, "step 0: one constant scale x the marker offset (the prior's mode); an episode that "
             "ended counts with its last estimate", fontsize=7)  # fmt: skip
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", type=Path)
    ap.add_argument("--agent", default="sketchnav")
    ap.add_argument("--traces", type=Path, help="the --record directories, one per split")
    ap.add_argument("--figure", type=Path)
    ap.add_argument("--out", type=Path, help="write the Markdown here too")
    ap.add_argument("--summary", type=Path, help="write each traced episode's goal errors and cause here (JSON)")
    a = ap.parse_args(argv)
    found = load(a.results, a.agent)
    lines = ["| split | SR % | SPL % | SoftSPL % | DTG m | SR control % | SR minus control (95 %, scenes) | episodes |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for split in VAL_SPLITS:
        data, control = found.get((split, False)), found.get((split, True))
        if data is None:
            continue
        ag = data["aggregates"]
        diff = "-"
        sr_control = "-"
        if control is not None:
            m, lo, hi = paired(data, control)
            diff = f"{m:+.1f} [{lo:+.1f}, {hi:+.1f}]"
            sr_control = f"{control['aggregates']['success']['mean']:.1f} ({len(control['episodes'])} ep.)"
        lines.append(f"| {split} | {ag['success']['mean']:.1f} | {ag['spl']['mean']:.1f} | "
                     f"{ag['soft_spl']['mean']:.1f} | {ag['dtg']['mean']:.2f} | {sr_control} | {diff} | "
                     f"{len(data['episodes'])} |")  # fmt: skip
    lines += [
        "",
        "Low minus high, paired by episode (the same episodes in two styles), SR points, 95 % scene bootstrap:",
        "",
    ]
    for group in ("val_seen", "val_unseen"):
        low, high = found.get((f"{group}_low", False)), found.get((f"{group}_high", False))
        if low and high:
            m, lo, hi = paired(low, high)
            verdict = "above zero" if lo > 0 else ("below zero" if hi < 0 else "not different from zero")
            lines.append(f"- {group}: {m:+.1f} [{lo:+.1f}, {hi:+.1f}] ({verdict})")
    if a.traces:
        errors, table, per_episode = {}, {}, {}
        for split in VAL_SPLITS:
            d = a.traces / split
            if not d.is_dir():
                continue
            runs = traces(d)
            errors[split] = goal_errors(runs)
            table[split] = Counter(c for r in runs if (c := cause(r)) is not None)
            per_episode[split] = {
                r["episode_id"]: {"goal_error": dict(zip(map(str, STEPS), np.round(e, 3).tolist())), "cause": cause(r)}
                for r, e in zip(runs, errors[split])
            }
        header = "| split | " + " | ".join(f"step {k}" for k in STEPS) + " |"
        lines += ["", "Goal error of the belief, metres, median (% within 1 m), the same episodes at every step:", "",
                  header, "|---|" + "---|" * len(STEPS)]  # fmt: skip
        for split, e in errors.items():
            cells = [
                f"{np.nanmedian(e[:, j]):.2f} ({100 * np.nanmean(e[:, j] <= 1.0):.0f} %)" for j in range(len(STEPS))
            ]
            lines.append(f"| {split} ({len(e)} ep.) | " + " | ".join(cells) + " |")
        lines += ["", "Failures by cause (episodes):", "", "| cause | " + " | ".join(table) + " |",
                  "|---|" + "---|" * len(table)]  # fmt: skip
        for c in CAUSES:
            lines.append(f"| {c} | " + " | ".join(str(table[s][c]) for s in table) + " |")
        lines.append("| all failures | " + " | ".join(str(sum(table[s].values())) for s in table) + " |")
        if a.figure:
            figure(errors, a.figure)
        if a.summary:
            a.summary.write_text(json.dumps({"steps": list(STEPS), "splits": per_episode}, indent=0) + "\n")
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        a.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
