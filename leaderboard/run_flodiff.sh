#!/usr/bin/env bash
# Evaluate the shipped FloDiff checkpoint on all 400 episodes of each val split and its sketch-shuffle control,
# then rebuild the leaderboard and FloDiff's model card.
# Usage: bash leaderboard/run_flodiff.sh [WORKERS]   (default 2). Finished files are kept; --resume continues a
# killed run where it stopped. The fast renderer is what FloDiff was trained with (depth only).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
WORKERS=${1:-2}
for control in "" --sketch-shuffle; do  # the real runs first, then the controls
  for split in val_seen_low val_seen_high val_unseen_low val_unseen_high; do
    out="leaderboard/results/flodiff_${split}${control:+_sketch-shuffle}.json"
    [[ -f "$out" ]] && continue  # finished
    "$BIN/skena-bench" eval --agent flodiff --split "$split" --workers "$WORKERS" --quiet --renderer fast \
      --out "$out" --resume $control
  done
done
"$BIN/skena-bench" leaderboard leaderboard/results --out leaderboard
"$BIN/python" -m skena_baselines.flodiff.report leaderboard/results \
  $( [[ -f leaderboard/flodiff_probe.txt ]] && echo --probe leaderboard/flodiff_probe.txt )
