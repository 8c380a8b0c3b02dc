#!/usr/bin/env bash
# Evaluate the shipped SkeNavigator checkpoints on all 400 episodes of each val split, the full model's
# sketch-shuffle control, and a recorded run of val_unseen_high for DAGP's goal error; then rebuild the leaderboard.
# Usage: bash leaderboard/run_skenavigator.sh [WORKERS] [AGENTS...]   (default: 2 skenavigator skenavigator-depth)
# The fast renderer is pixel-exact against the reference TinyRenderer for depth (README, Speed) and is what the
# agents were trained with; --resume makes a killed run continue where it stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
WORKERS=${1:-2}
shift || true
AGENTS=("${@:-skenavigator skenavigator-depth}")
AGENTS=(${AGENTS[@]})
RECORD=${RECORD:-records/skenavigator_val_unseen_high}
for agent in "${AGENTS[@]}"; do
  for split in val_seen_low val_seen_high val_unseen_low val_unseen_high; do
    extra=()
    if [[ "$agent" == skenavigator && "$split" == val_unseen_high ]]; then extra=(--record "$RECORD"); fi
    "$BIN/skena-bench" eval --agent "$agent" --split "$split" --workers "$WORKERS" --quiet --renderer fast \
      --out "leaderboard/results/${agent}_${split}.json" --resume "${extra[@]}"
    if [[ "$agent" == skenavigator ]]; then
      "$BIN/skena-bench" eval --agent "$agent" --split "$split" --workers "$WORKERS" --quiet --renderer fast \
        --sketch-shuffle --out "leaderboard/results/${agent}_${split}_sketch-shuffle.json" --resume
    fi
  done
done
"$BIN/skena-bench" leaderboard leaderboard/results --out leaderboard
"$BIN/python" -m skena_baselines.skenavigator.report leaderboard/results --agents random "${AGENTS[@]}" \
  $( [[ -d "$RECORD" ]] && echo --traces "$RECORD" )
