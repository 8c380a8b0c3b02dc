"""FloDiff's model card, from the shipped checkpoint and the committed results files.

    python -m skena_baselines.flodiff.report leaderboard/results --probe PROBE.log

Writes ``weights/flodiff.md``: the exact commands (from the arguments saved in the checkpoint), seed, samples seen,
wall time, machine, the curve, the STOP rule and how it was chosen (``--probe``: the probe's printed lines), and the
evaluation table of every val split with its sketch-shuffle control, with SR and SPL intervals compared against
Random's and SkeNavigator's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

from skena_baselines.skenavigator.report import interval, load_results, row, sha256

from skena_bench.dataset.splits import VAL_SPLITS

AGENT = "flodiff"


def command_of(args: dict[str, Any]) -> str:
    """The training command that reproduces a run, from its saved arguments (defaults left out)."""
    from skena_baselines.flodiff.train import Args

    defaults = {f.name: f.default for f in dataclasses.fields(Args)}
    parts = ["python -m skena_baselines.flodiff.train --out RUN --demos DEMOS"]
    for key, value in args.items():
        if key in ("out", "demos", "resume", "halt_after_updates") or defaults.get(key) == value:
            continue
        flag = "--" + key.replace("_", "-")
        parts.append(flag if value is True else f"{flag} {value}")
    return " ".join(parts)


def comparison(results: dict, split: str) -> str:
    """Whether FloDiff's SR and SPL intervals lie clear above Random's, and where it stands against SkeNavigator."""
    mine = results.get((AGENT, split, False))
    if mine is None:
        return ""
    words = []
    for other in ("random", "skenavigator"):
        theirs = results.get((other, split, False))
        if theirs is None:
            continue
        for key in ("success", "spl"):
            lo, hi = interval(mine["aggregates"][key])
            other_lo, other_hi = interval(theirs["aggregates"][key])
            verdict = "clear above" if lo > other_hi else "clear below" if hi < other_lo else "overlapping"
            words.append(f"{'SR' if key == 'success' else 'SPL'} {verdict} {other}")
    control = results.get((AGENT, split, True))
    if control is not None:
        above = interval(mine["aggregates"]["success"])[0] > interval(control["aggregates"]["success"])[1]
        words.append(f"SR {'clear above' if above else 'NOT clear above'} its sketch-shuffle control")
    return f"- {split}: " + "; ".join(words)


def model_card(results: dict, weights: Path, machine: str, probe: str) -> str:
    import torch

    path = weights / f"{AGENT}.pt"
    saved = torch.load(path, map_location="cpu", weights_only=True)
    meta = saved["meta"]
    lines = [
        "# Model card: `flodiff`",
        "",
        f"File: `{AGENT}.pt` ({path.stat().st_size / 1e6:.1f} MB, float16 EMA weights, computed in float32; sha256 "
        f"`{sha256(path)}`). Architecture: `FloDiffConfig` `{json.dumps(saved['config'], sort_keys=True)}`.",
        "",
        "FloNa's FloDiff with the sketch in the floor plan's place (SkeNa's adaptation): a condition encoder (a "
        "quarter-width NatureCNN per depth frame where FloDiff has EfficientNet-B0, a second CNN over the sketch "
        "stacked with the current frame, a token of pose and markers, a 2-layer transformer, mean-pooled), a 1-D "
        "U-Net with FiLM conditioning over 8 future waypoints, diffusers' DDPM scheduler (10 steps, "
        "squaredcos_cap_v2, epsilon, clipped), a distance head; loss 1e-3 * distance + (1 - 1e-3) * noise.",
        "",
        "## How it was trained",
        "",
        "```bash",
        "skena-bench demos collect --out DEMOS --episodes 4000 --workers 2 --sketch-size 128 --seed 0",
        command_of(meta["args"]),
        f"python -m skena_baselines.flodiff.export RUN --stop-distance {meta['stop_distance']} "
        f"--replan-every {meta['replan_every']}",
        "```",
        "",
        f"- seed {meta['seed']}; {meta['updates']:,} updates; {meta['samples']:,} samples seen (windows of the "
        f"expert's train-split demonstrations, with repeats); wall time {meta['wall_s'] / 60:.0f} min (with other "
        "training and evaluation jobs sharing the two cores).",
        f"- Machine: {machine}.",
        "- Imitation only, as published: no RL, no DAgger. Train split only; no val episode was used for training "
        "or for choosing anything.",
        f"- Decision rule: STOP when the distance head's estimate is at most {meta['stop_distance']} m; re-plan every "
        f"{meta['replan_every']} steps (or at once after a blocked step or a used-up plan).",
        "",
        f"![training curve]({AGENT}_curve.png)",
        "",
        "## Evaluation (`bash leaderboard/rerun_flodiff_v2.sh`: all 400 episodes of each val split; the "
        "sketch-shuffle controls on the number of episodes the last column gives; ms/step is agent and env together "
        "in one of 2 workers, an episode's wall time over the batch it was played in; each run's time, and what else "
        "ran on the machine beside it, in `leaderboard/rerun_flodiff_v2.log`: the controls shared it)",
        "",
        "| split | SR % | SPL % | SoftSPL % | DTG m | steps | ms/step | episodes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for split in VAL_SPLITS:
        for shuffled in (False, True):
            data = results.get((AGENT, split, shuffled))
            if data is not None:
                lines.append(row(split + (" (sketch-shuffle)" if shuffled else ""), data))
    lines += ["", "95 % intervals compared:", ""]
    lines += [c for c in (comparison(results, s) for s in VAL_SPLITS) if c]
    if probe:
        lines += ["", "Choosing the STOP distance (30 train episodes, indices 50000-50029, never val; "
                  "`python -m skena_baselines.flodiff.probe RUN/model.pt --stop-distance ...`):", "", "```",
                  probe.strip(), "```"]  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from skena_baselines.flodiff.agent import WEIGHTS

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("results", type=Path, help="directory of results files")
    parser.add_argument("--probe", type=Path, help="the output of the STOP-distance probe, quoted in the card")
    parser.add_argument("--machine", default="2-core x86 CPU, 24 GB, no GPU (the project's development machine)",
                        help="the training machine")  # fmt: skip
    args = parser.parse_args(argv)
    probe = args.probe.read_text() if args.probe else ""
    card = model_card(load_results(args.results), WEIGHTS, args.machine, probe)
    (WEIGHTS / f"{AGENT}.md").write_text(card)
    print(card)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
