"""Build skena-bench's wheel and check it stays under the size limit (issue 26: 60 MB with two embedded datasets).

    python benchmarks/wheel_size.py [--limit-mb 60] [--out FILE]

Runs ``pip wheel --no-deps --no-build-isolation`` on the project into a temporary folder and prints the wheel's
size, and its uncompressed bytes by top folder (the embedded datasets, the shipped weights, the code). Exits 1 when
the wheel is over ``--limit-mb`` (MB = 10^6 bytes), so that a change that embeds too much fails here, not in a
user's install. About 20 s on one core.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import zipfile
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def group_of(name: str) -> str:
    """The part of the package a wheel member belongs to: ``skena_bench/data/<dataset>``, a weights folder, or the
    top folder."""
    parts = name.split("/")
    if parts[:2] == ["skena_bench", "data"] and len(parts) > 3:
        return "/".join(parts[:3])
    if "weights" in parts:
        return "/".join(parts[: parts.index("weights") + 1])
    return parts[0] if len(parts) > 1 else "(top level)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--limit-mb", type=float, default=60.0, help="largest wheel allowed, in MB (10^6 bytes)")
    ap.add_argument("--out", type=Path, help="write the sizes as JSON here too")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", tmp, str(ROOT)]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            print(f"pip wheel failed ({done.returncode}):\n{done.stderr[-2000:]}", file=sys.stderr)
            return 2
        [wheel] = [p for p in Path(tmp).glob("skena_bench-*.whl")]
        size = wheel.stat().st_size
        with zipfile.ZipFile(wheel) as zf:
            raw, packed = Counter(), Counter()
            for info in zf.infolist():
                raw[group_of(info.filename)] += info.file_size
                packed[group_of(info.filename)] += info.compress_size
    print(f"{wheel.name}: {size / 1e6:.1f} MB (limit {a.limit_mb:g} MB)")
    for group, n in packed.most_common():
        print(f"  {group:<45} {n / 1e6:7.2f} MB packed, {raw[group] / 1e6:7.2f} MB unpacked")
    if a.out:
        report = {"wheel": wheel.name, "bytes": size, "limit_mb": a.limit_mb, "packed_bytes": dict(packed),
                  "unpacked_bytes": dict(raw), "command": "python benchmarks/wheel_size.py"}  # fmt: skip
        a.out.write_text(json.dumps(report, indent=1) + "\n")
    if size > a.limit_mb * 1e6:
        print(f"the wheel is over {a.limit_mb:g} MB: embed less, or ship the rest as a download", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
