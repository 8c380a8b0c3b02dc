"""Do two trees of the code play the same episodes the same way? Records of agents before and after a change.

    python benchmarks/compare_records.py run --out before.json [--agents random oracle skenavigator flodiff]
        [--episodes 50] [--workers 2]
    python benchmarks/compare_records.py diff before.json after.json
    python benchmarks/compare_records.py files leaderboard/results results [--names 'flodiff_*.json']

``run`` evaluates each agent on the first N episodes of every val split with the runner (seed 0, each agent at
its own sizes) and keeps the episode records; ``diff`` compares two such files record by record on every field
but the wall time, and exits 1 on any difference, naming the first few. A refactor that claims to change no
behaviour must give ``no differences``. ``files`` compares results files of the same name in two folders (a
committed run and its re-run) the same way, where both hold the same episodes; a file whose episodes differ in
number is reported apart (a control re-run on more episodes: its first records are compared).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

IGNORED = ("wall_time",)
"""Record fields that differ between two runs of the same code (the machine's speed)."""


def run(agents: list[str], episodes: int, workers: int, out: Path, renderer: str) -> None:
    from skena_bench.dataset.splits import VAL_SPLITS
    from skena_bench.eval.runner import EvalConfig, run_eval

    found: dict[str, dict[str, list[dict]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for agent in agents:
            for split in VAL_SPLITS:
                t0 = time.perf_counter()
                config = EvalConfig(agent=agent, split=split, episodes=episodes, workers=workers, renderer=renderer,
                                    out=str(Path(tmp) / f"{agent}_{split}.json"))  # fmt: skip
                results, _ = run_eval(config, progress=False)
                found.setdefault(agent, {})[split] = results["episodes"]
                sr = results["aggregates"]["success"]["mean"]
                print(f"{agent} on {split}: {episodes} episodes, SR {sr:.1f} %, {time.perf_counter() - t0:.0f} s",
                      flush=True)  # fmt: skip
    out.write_text(json.dumps({"episodes": episodes, "renderer": renderer, "records": found}, indent=0) + "\n")
    print(f"wrote {out}")


def differences(before: dict, after: dict) -> list[str]:
    """Each place where the two files' records differ (fields in ``IGNORED`` aside)."""
    found = []
    a, b = before["records"], after["records"]
    for agent in sorted(set(a) | set(b)):
        if agent not in a or agent not in b:
            found.append(f"{agent}: only in {'after' if agent in b else 'before'}")
            continue
        for split in sorted(set(a[agent]) | set(b[agent])):
            ra, rb = a[agent].get(split, []), b[agent].get(split, [])
            if len(ra) != len(rb):
                found.append(f"{agent} {split}: {len(ra)} records before, {len(rb)} after")
            for x, y in zip(ra, rb):
                keys = sorted((set(x) | set(y)) - set(IGNORED))
                changed = [k for k in keys if x.get(k) != y.get(k)]
                if changed:
                    k = changed[0]
                    found.append(f"{agent} {split} {x.get('episode_id')}: {', '.join(changed)} differ "
                                 f"({k}: {x.get(k)!r} before, {y.get(k)!r} after)")  # fmt: skip
    return found


def results_as_records(folder: Path, names: str, other: Path) -> tuple[dict, dict]:
    """Both folders' results files named ``names`` that each holds, as two ``run`` files keyed by file name."""
    a: dict[str, dict[str, list[dict]]] = {}
    b: dict[str, dict[str, list[dict]]] = {}
    for path in sorted(folder.glob(names)):
        twin = other / path.name
        if not twin.is_file():
            continue
        first, second = json.loads(path.read_text())["episodes"], json.loads(twin.read_text())["episodes"]
        if len(first) != len(second):
            print(f"{path.name}: {len(first)} episodes against {len(second)}; the first {min(len(first), len(second))}"
                  " are compared")  # fmt: skip
            n = min(len(first), len(second))
            first, second = first[:n], second[:n]
        a[path.name], b[path.name] = {"": first}, {"": second}
    return {"records": a}, {"records": b}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="play the agents and keep their records")
    r.add_argument("--agents", nargs="+", default=["random", "oracle", "skenavigator", "flodiff"])
    r.add_argument("--episodes", type=int, default=50, help="the first N episodes of every val split")
    r.add_argument("--workers", type=int, default=2)
    r.add_argument("--renderer", default="fast", help="depth renderer (fast: as the shipped learned results)")
    r.add_argument("--out", required=True, type=Path)
    d = sub.add_parser("diff", help="compare two files of records")
    d.add_argument("before", type=Path)
    d.add_argument("after", type=Path)
    f = sub.add_parser("files", help="compare the results files of one name in two folders")
    f.add_argument("before", type=Path, help="a folder of results files (e.g. leaderboard/results)")
    f.add_argument("after", type=Path, help="a folder of their re-runs")
    f.add_argument("--names", default="*.json", help="which files (a glob)")
    args = parser.parse_args()
    if args.command == "run":
        run(args.agents, args.episodes, args.workers, args.out, args.renderer)
        return 0
    if args.command == "files":
        before, after = results_as_records(args.before, args.names, args.after)
        print(f"{len(before['records'])} results files in both folders")
        found = differences(before, after)
    else:
        found = differences(json.loads(args.before.read_text()), json.loads(args.after.read_text()))
    for line in found[:20]:
        print(line)
    if len(found) > 20:
        print(f"... and {len(found) - 20} more")
    print("no differences" if not found else f"{len(found)} differences")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
