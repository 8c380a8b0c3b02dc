#!/usr/bin/env bash
# Issue 25: sketchnav, the training-free navigator, on the four val splits (all 400 episodes, as a user types the
# command: the auto renderer, a worker per core) with its traces recorded for the goal-error figure and the failure
# table, then its sketch-shuffle control on all 400 episodes of each split. Each run is timed; the times of the
# committed runs are in leaderboard/run_sketchnav.log. Then:
#   python -m skena_baselines.sketchnav.report leaderboard/results --traces runs/sketchnav/rec \
#       --figure docs/sketchnav_goal_error.png --out baselines/sketchnav/results.md \
#       --summary baselines/sketchnav/traces_summary.json
# Rerun to resume: a finished file is kept, --resume continues a killed run.
cd "$(dirname "$0")/.."
B=${BIN:-.venv/bin}/skena-bench
mkdir -p leaderboard/results runs/sketchnav/rec
t() { local s; s=$(date +%s); "$@"; local rc=$?; echo "TIME $(( $(date +%s) - s )) s rc $rc :: $*"; }
for split in val_seen_low val_seen_high val_unseen_low val_unseen_high; do
  [[ -f leaderboard/results/sketchnav_${split}.json ]] ||
    t "$B" eval --agent sketchnav --split $split --out leaderboard/results/sketchnav_${split}.json --resume --quiet \
      --record runs/sketchnav/rec/$split
done
for split in val_seen_low val_seen_high val_unseen_low val_unseen_high; do
  [[ -f leaderboard/results/sketchnav_${split}_sketch-shuffle.json ]] ||
    t "$B" eval --agent sketchnav --split $split --sketch-shuffle --out leaderboard/results/sketchnav_${split}_sketch-shuffle.json \
      --resume --quiet
done
