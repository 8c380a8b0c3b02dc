#!/usr/bin/env bash
# Evaluate the shipped FloDiff checkpoint on all 400 episodes of each val split and its sketch-shuffle control,
# then rebuild the leaderboard and FloDiff's model card.
# Usage: bash leaderboard/run_flodiff.sh [WORKERS] [CONTROL_EPISODES]   (default 2 and 50). Finished files are
# kept; --resume continues a killed run where it stopped. The fast renderer is what FloDiff was trained with (depth
# only). The sketch-shuffle controls play the first CONTROL_EPISODES of each split (FloDiff takes about 12 ms a step
# and its failures run the full 500 steps, so 4 x 400 episodes take about an hour here; the controls are a test of
# whether the sketch is used, for which 50 episodes give intervals far enough apart). CONTROL_EPISODES=400 plays
# them whole.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
WORKERS=${1:-2}
CONTROL_EPISODES=${2:-50}
for control in "" --sketch-shuffle; do  # the real runs first, then the controls
  for split in val_seen_low val_seen_high val_unseen_low val_unseen_high; do
    out="leaderboard/results/flodiff_${split}${control:+_sketch-shuffle}.json"
    [[ -f "$out" ]] && continue  # finished
    episodes=()
    if [[ -n "$control" && "$CONTROL_EPISODES" != 400 ]]; then episodes=(--episodes "$CONTROL_EPISODES"); fi
    "$BIN/skena-bench" eval --agent flodiff --split "$split" --workers "$WORKERS" --quiet --renderer fast \
      --out "$out" --resume $control "${episodes[@]}"
  done
done
"$BIN/skena-bench" leaderboard leaderboard/results --out leaderboard
"$BIN/python" -m skena_baselines.flodiff.report leaderboard/results \
  $( [[ -f leaderboard/flodiff_probe.txt ]] && echo --probe leaderboard/flodiff_probe.txt )
