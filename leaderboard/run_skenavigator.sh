#!/usr/bin/env bash
# Evaluate the shipped SkeNavigator checkpoints on all 400 episodes of each val split, the full model's
# sketch-shuffle control, and a recorded run of val_unseen_high for DAGP's goal error; then rebuild the leaderboard.
# Usage: bash leaderboard/run_skenavigator.sh [WORKERS] [AGENTS...]   (default: 2 skenavigator skenavigator-depth)
# The fast renderer is pixel-exact against the reference TinyRenderer for depth (README, Speed) and is what the
# agents were trained with; --resume makes a killed run continue where it stopped, and finished files are kept.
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
    [[ -f "leaderboard/results/${agent}_${split}.json" ]] && continue  # finished
    extra=()
    if [[ "$agent" == skenavigator && "$split" == val_unseen_high ]]; then extra=(--record "$RECORD"); fi
    renderer=fast
    if [[ "$agent" == *rgbd ]]; then renderer=tiny; fi  # the fast renderer draws depth only
    "$BIN/skena-bench" eval --agent "$agent" --split "$split" --workers "$WORKERS" --quiet --renderer "$renderer" \
      --out "leaderboard/results/${agent}_${split}.json" --resume "${extra[@]}"
  done
done
# The control: the full model with each episode's sketch swapped for another episode's (after the real runs).
if [[ " ${AGENTS[*]} " == *" skenavigator "* ]]; then
  for split in val_unseen_high val_unseen_low val_seen_high val_seen_low; do
    [[ -f "leaderboard/results/skenavigator_${split}_sketch-shuffle.json" ]] && continue
    "$BIN/skena-bench" eval --agent skenavigator --split "$split" --workers "$WORKERS" --quiet --renderer fast \
      --sketch-shuffle --out "leaderboard/results/skenavigator_${split}_sketch-shuffle.json" --resume
  done
fi
"$BIN/skena-bench" leaderboard leaderboard/results --out leaderboard
"$BIN/python" -m skena_baselines.skenavigator.report leaderboard/results --agents random "${AGENTS[@]}" \
  $( [[ -d "$RECORD" ]] && echo --traces "$RECORD" )
