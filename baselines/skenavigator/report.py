"""Tables for SkeNavigator's model card and the README, from results files and ``--record`` traces.

    python -m skena_baselines.skenavigator.report leaderboard/results --agents random skenavigator \\
        [--traces DIR]

Prints, per split, each agent's SR, SPL, SoftSPL and DTG with their 95 % confidence half-widths, steps and
milliseconds per step (each episode's wall time, reset and env included, over its steps), the sketch-shuffle
controls beside the real runs, and whether each agent's SR and SPL intervals lie clear above the first agent's
(the baseline). With ``--traces`` (a ``--record`` directory of the full model), DAGP's mean goal error at
steps 0, 25, 50, 100 and 200.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

from skena_bench.dataset.splits import VAL_SPLITS

STEPS = (0, 25, 50, 100, 200)


def load_results(directory: Path) -> dict[tuple[str, str, bool], dict[str, Any]]:
    """(agent name, split, sketch_shuffle) -> results, for every results file in ``directory``."""
    found = {}
    for path in sorted(directory.glob("*.json")):
        data = json.loads(path.read_text())
        if "aggregates" not in data:
            continue
        key = (data["agent"]["name"], data["split"], bool(data["run"].get("sketch_shuffle", False)))
        found[key] = data
    return found


def interval(aggregate: dict[str, float]) -> tuple[float, float]:
    """The 95 % confidence interval (the aggregates are percentages, DTG metres)."""
    return aggregate["mean"] - aggregate["ci95"], aggregate["mean"] + aggregate["ci95"]


def row(name: str, data: dict[str, Any]) -> str:
    a = data["aggregates"]
    steps = sum(e["steps"] for e in data["episodes"])
    # an episode's wall time in a batched run is shared with the batch's other episodes, played in lockstep
    wall = sum(e["wall_time"] for e in data["episodes"]) / data["run"].get("batch", 1)
    ms = 1000 * wall / max(steps, 1)
    return (
        f"| {name} | {a['success']['mean']:.1f} ± {a['success']['ci95']:.1f} "
        f"| {a['spl']['mean']:.1f} ± {a['spl']['ci95']:.1f} | {a['soft_spl']['mean']:.1f} "
        f"| {a['dtg']['mean']:.2f} | {a['steps']['mean']:.0f} | {ms:.1f} | {a['episodes']} |"
    )


def tables(results: dict[tuple[str, str, bool], dict[str, Any]], agents: list[str]) -> str:
    lines = []
    for split in VAL_SPLITS:
        lines += [f"**{split}**", "", "| agent | SR % | SPL % | SoftSPL % | DTG m | steps | ms/step | episodes |",
                  "|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for agent in agents:
            for shuffled in (False, True):
                data = results.get((agent, split, shuffled))
                if data is not None:
                    lines.append(row(agent + (" (sketch-shuffle)" if shuffled else ""), data))
        lines.append("")
        base = results.get((agents[0], split, False))
        for agent in agents[1:]:
            data = results.get((agent, split, False))
            if base is None or data is None:
                continue
            verdicts = []
            for key in ("success", "spl"):
                above = interval(data["aggregates"][key])[0] > interval(base["aggregates"][key])[1]
                verdicts.append(f"{key} {'clear above' if above else 'NOT clear above'} {agents[0]}")
            control = results.get((agent, split, True))
            if control is not None:
                above = interval(data["aggregates"]["success"])[0] > interval(control["aggregates"]["success"])[1]
                verdicts.append(f"SR {'clear above' if above else 'NOT clear above'} its sketch-shuffle control")
            lines += [f"{agent}: " + "; ".join(verdicts) + " (95 % intervals)", ""]
    return "\n".join(lines)


def goal_error_table(directory: Path) -> str:
    from skena_bench.eval.record import goal_error_by_step

    rows = goal_error_by_step(directory, STEPS)
    out = ["| step | episodes still running | mean goal error (m) |", "|---|---|---|"]
    for r in rows:
        error = "-" if r["mean_error"] is None else f"{r['mean_error']:.2f}"
        out.append(f"| {r['step']} | {r['episodes']} | {error} |")
    return "\n".join(out)


def command_of(args: dict[str, Any]) -> str:
    """The training command that reproduces a run, from its saved arguments (defaults left out)."""
    from skena_baselines.skenavigator.train import Args

    defaults = {f.name: f.default for f in dataclasses.fields(Args)}
    parts = ["python -m skena_baselines.skenavigator.train"]
    for key, value in args.items():
        if key in ("resume", "halt_after_updates") or (key in defaults and defaults[key] == value):
            continue
        flag = "--" + key.replace("_", "-")
        parts.append(flag if value is True else f"{flag} {value}")
    return " \\\n    ".join(parts)


def model_card(agent: str, results: dict, weights: Path, notes: str) -> str:
    """The model card of a shipped checkpoint: how it was made, and what it scored (from the results files)."""
    import torch

    saved = torch.load(weights / f"{agent}.pt", map_location="cpu", weights_only=True)
    meta = saved["meta"]
    train_args = meta["args"]
    lines = [
        f"# Model card: `{agent}` ({meta['variant']} variant)",
        "",
        f"File: `{agent}.pt` ({(weights / f'{agent}.pt').stat().st_size / 1e6:.1f} MB, float16 weights, computed in "
        f"float32; sha256 `{sha256(weights / f'{agent}.pt')}`). Architecture: `ModelConfig` "
        f"`{json.dumps(saved['config'], sort_keys=True)}`.",
        "",
        "## How it was trained",
        "",
        "```bash",
        "skena-bench demos collect --out DEMOS --episodes 4000 --workers 2 --sketch-size 128 --seed 0"
        + (" --rgb --renderer tiny" if meta["variant"] == "rgbd" else ""),
        command_of(train_args).replace(str(train_args.get("demos")), "DEMOS").replace(str(train_args["out"]), "RUN"),
        f"python -m skena_baselines.skenavigator.export RUN --agent {agent} --stop-threshold "
        f"{meta.get('stop_threshold')}",
        "```",
        "",
        f"- seed {meta['seed']}; {meta['updates']} updates; {meta['samples']:,} imitation samples seen "
        f"(demonstrations and DAgger, with repeats); {meta['env_steps']:,} env steps (DAgger and PPO); wall time "
        f"{meta['wall_s'] / 60:.0f} min (with other training and evaluation jobs sharing the two cores).",
        f"- `stop_threshold` {meta.get('stop_threshold')} (see the README: chosen on 30 train episodes).",
        f"- Machine: {notes}",
        "- Train split only; no val episode was used for training or for choosing anything.",
        "- Deviation from the paper: the behaviour-cloning and DAgger warm start before PPO (SPEC section 7).",
        "",
        f"![training curve]({agent}_curve.png)",
        "",
        "## Evaluation (all 400 episodes of each val split, `bash leaderboard/run_skenavigator.sh`)",
        "",
    ]
    for split in VAL_SPLITS:
        for shuffled in (False, True):
            data = results.get((agent, split, shuffled))
            if data is not None and not lines[-1].startswith("|"):
                lines += ["| split | SR % | SPL % | SoftSPL % | DTG m | steps | ms/step | episodes |",
                          "|---|---|---|---|---|---|---|---|"]  # fmt: skip
            if data is not None:
                lines.append(row(split + (" (sketch-shuffle)" if shuffled else ""), data))
    return "\n".join(lines) + "\n"


def sha256(path: Path) -> str:
    from skena_bench.core import sha256_file

    return sha256_file(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("results", type=Path, help="directory of results files")
    parser.add_argument("--agents", nargs="+", default=["random", "skenavigator"], help="agent names; the first "
                        "is the baseline the others are compared with")  # fmt: skip
    parser.add_argument("--traces", type=Path, help="a --record directory with DAGP traces")
    parser.add_argument("--card", help="write the model card of this shipped agent beside its weights")
    parser.add_argument("--machine", default="2-core x86 CPU, 24 GB, no GPU (the project's development machine)",
                        help="the training machine, for the model card")  # fmt: skip
    args = parser.parse_args(argv)
    results = load_results(args.results)
    if args.card:
        from skena_baselines.skenavigator.agent import WEIGHTS

        card = model_card(args.card, results, WEIGHTS, args.machine)
        (WEIGHTS / f"{args.card}.md").write_text(card)
        print(card)
        return 0
    print(tables(results, args.agents))
    if args.traces:
        print(goal_error_table(args.traces))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
