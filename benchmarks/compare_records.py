"""Whether two directories of results files hold the same episode records (wall time aside).

Usage: python benchmarks/compare_records.py BEFORE_DIR AFTER_DIR
Used to show that a refactor changed no episode: evaluate the same agents on the same episodes
before and after (e.g. `skena-bench eval --agent random --split val_seen_low --episodes 50 --out
before/random_val_seen_low.json`, for every agent and split), then compare. Exits 1 on any difference.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def records(path: Path) -> str:
    """The file's episode records without wall_time, as canonical JSON."""
    episodes = json.loads(path.read_text())["episodes"]
    return json.dumps([{k: v for k, v in r.items() if k != "wall_time"} for r in episodes], sort_keys=True)


def main() -> int:
    before, after = map(Path, sys.argv[1:3])
    differ = 0
    for old in sorted(before.glob("*.json")):
        new = after / old.name
        same = new.is_file() and records(old) == records(new)
        differ += not same
        print(f"{old.name}: {'identical' if same else 'DIFFERENT' if new.is_file() else 'missing after'}")
    print("all identical" if not differ else f"{differ} file(s) differ")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
