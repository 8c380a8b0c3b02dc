"""The ``skena-bench`` command line: thin wrappers over typed functions."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from skena_bench.metrics import format_table

EXAMPLES = {
    "rollout": "example: skena-bench rollout --agent expert --episodes 5 --out runs/demo.json",
    "bench": "example: skena-bench bench --steps 300",
}


def _rollout(args: argparse.Namespace) -> int:
    from skena_bench.rollout import RolloutConfig, run_rollouts, write_json_atomic

    config = RolloutConfig(
        agent=args.agent, episodes=args.episodes, seed=args.seed, resolution=args.resolution, renderer=args.renderer
    )
    result = run_rollouts(config, progress=not args.quiet)
    for r in result["episodes"]:
        print(
            f"{r['episode_id']:<26} d0={r['geodesic_distance']:5.2f} m  steps={r['steps']:3d}  "
            f"success={int(r['success'])}  spl={r['spl']:.3f}  dtg={r['dtg']:.2f} m"
        )
    print(f"\nagent={config.agent}  task v{result['task_version']}  fresh procedural episodes (seed {config.seed})")
    print(format_table(result["aggregates"]))
    if args.out:
        path = write_json_atomic(result, args.out)
        print(f"wrote {path}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from skena_bench.bench import format_report, run_benchmark

    report = run_benchmark(
        resolutions=tuple(args.resolutions), steps=args.steps, seed=args.seed, renderer=args.renderer
    )
    print(format_report(report))
    if args.out:
        from skena_bench.rollout import write_json_atomic

        print(f"wrote {write_json_atomic(report, args.out)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser, one subcommand per job."""
    parser = argparse.ArgumentParser(prog="skena-bench", description="Sketch-map navigation benchmark.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "rollout",
        help="play fresh episodes with a built-in policy and print the metrics",
        epilog=EXAMPLES["rollout"],
    )
    p.add_argument("--agent", choices=["expert", "random"], default="expert", help="policy to roll out")
    p.add_argument("--episodes", type=int, default=5, help="number of episodes")
    p.add_argument("--seed", type=int, default=0, help="episode i is reset with seed+i")
    p.add_argument("--resolution", type=int, default=128, help="depth resolution in pixels (32..640)")
    p.add_argument("--renderer", choices=["tiny", "egl"], default="tiny", help="PyBullet renderer")
    p.add_argument("--out", help="write the per-episode records and aggregates to this JSON file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_rollout)

    b = sub.add_parser("bench", help="measure env steps/s and raw render frames/s", epilog=EXAMPLES["bench"])
    b.add_argument("--resolutions", type=int, nargs="+", default=[64, 128, 256], help="square image sizes")
    b.add_argument("--steps", type=int, default=300, help="steps timed per resolution")
    b.add_argument("--seed", type=int, default=0, help="seed of the benchmark episodes and actions")
    b.add_argument("--renderer", choices=["tiny", "egl"], default="tiny", help="PyBullet renderer")
    b.add_argument("--out", help="also write the numbers as JSON")
    b.set_defaults(func=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``skena-bench`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, RuntimeError, FileNotFoundError) as exc:
        print(f"skena-bench {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
