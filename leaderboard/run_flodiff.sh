#!/usr/bin/env bash
# Evaluate the shipped FloDiff checkpoint on all 400 episodes of each val split and its sketch-shuffle control,
# then rebuild the leaderboard and FloDiff's model card.
# Usage: bash leaderboard/run_flodiff.sh [WORKERS] [CONTROL_EPISODES]   (default: the machine's cores, and 400).
# Finished files are kept; --resume continues a killed run where it stopped. The fast renderer is what FloDiff was
# trained with (depth only). Episodes are played 16 at a time per worker (the agent's batch_size, eval --batch), with
# the records of one at a time; 400 episodes of a split took 11.3 minutes on the 2-core machine (val_seen_low), so
# the 4 x 400 runs and their 4 x 400 controls take about an hour and a half. CONTROL_EPISODES=50 plays the first 50
# of each control only.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
WORKERS=${1:-$(nproc)}
CONTROL_EPISODES=${2:-400}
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
