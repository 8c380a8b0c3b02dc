#!/usr/bin/env bash
# Re-create the committed baseline results (all 400 episodes of each val split) and the leaderboard.
# Usage: bash leaderboard/run_baselines.sh [WORKERS]
# Neither baseline reads the depth image, so the fast renderer (pixel-exact against tiny, see the README) is used.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
WORKERS=${1:-2}
for agent in random oracle; do
  for split in val_seen_low val_seen_high val_unseen_low val_unseen_high; do
    "$BIN/skena-bench" eval --agent "$agent" --split "$split" --workers "$WORKERS" --quiet --renderer fast \
      --out "leaderboard/results/${agent}_${split}.json" --resume
  done
done
"$BIN/skena-bench" leaderboard leaderboard/results --out leaderboard
