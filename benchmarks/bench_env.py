"""Env steps/s and raw renderer frames/s at 64, 128 and 256 px (same as `skena-bench bench`).

Run: python benchmarks/bench_env.py [--steps 300] [--out bench.json]
"""

import sys

from skena_bench.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
