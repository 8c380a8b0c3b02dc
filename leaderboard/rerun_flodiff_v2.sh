#!/usr/bin/env bash
# Issue 23: FloDiff version 2's results, as a user types the command (the auto renderer, a worker per core, the
# agent's batch of 16), each run timed: the four val splits first (the 30-minute target is their sum), then the four
# sketch-shuffle controls on all 400 episodes. The times of the committed runs are in leaderboard/rerun_flodiff_v2.log
# (the machine and what else ran on it said there). Compare the records with version 1's, file by file:
#   python benchmarks/compare_records.py files OLD_RESULTS results --names 'flodiff_*.json'
# Rerun to resume: a finished file is kept, --resume continues a killed run.
cd "$(dirname "$0")/.."
B=${BIN:-.venv/bin}/skena-bench
mkdir -p results
t() { local s; s=$(date +%s); "$@"; local rc=$?; echo "TIME $(( $(date +%s) - s )) s rc $rc :: $*"; }
for split in val_unseen_low val_seen_low val_seen_high val_unseen_high; do
  [[ -f results/flodiff_${split}.json ]] || t "$B" eval --agent flodiff --split $split --out results/flodiff_${split}.json --resume --quiet
done
for split in val_seen_low val_seen_high val_unseen_low val_unseen_high; do
  [[ -f results/flodiff_${split}_sketch-shuffle.json ]] ||
    t "$B" eval --agent flodiff --split $split --sketch-shuffle --out results/flodiff_${split}_sketch-shuffle.json --resume --quiet
done
