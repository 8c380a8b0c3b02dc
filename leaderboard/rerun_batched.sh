#!/usr/bin/env bash
# Issue 23: the learned agents' committed results re-run with the batched path, as a user types the command (the
# auto renderer, a worker per core, the agent's batch of 16), each run timed; the times of the committed re-runs
# are in leaderboard/rerun_batched.log. Compare the records with the committed ones, file by file:
#   python benchmarks/compare_records.py files leaderboard/results results
# Rerun to resume: a finished file is kept, --resume continues a killed run.
cd "$(dirname "$0")/.."
B=${BIN:-.venv/bin}/skena-bench
t() { local s; s=$(date +%s); "$@"; local rc=$?; echo "TIME $(( $(date +%s) - s )) s rc $rc :: $*"; }
for agent in skenavigator flodiff; do
  for split in val_unseen_high val_seen_low val_seen_high val_unseen_low; do
    [[ -f results/${agent}_${split}.json ]] || t "$B" eval --agent $agent --split $split --resume
  done
done
for split in val_seen_low val_seen_high val_unseen_low val_unseen_high; do  # FloDiff's controls, all 400 episodes
  [[ -f results/flodiff_${split}_sketch-shuffle.json ]] ||
    t "$B" eval --agent flodiff --split $split --sketch-shuffle --renderer fast --resume --quiet
done
