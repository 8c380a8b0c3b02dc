#!/usr/bin/env bash
# Issue 26: every shipped agent re-run on the embedded sor-procedural-v3 (all 400 episodes of each val split).
#   task v2 (the paper's, markers only; leaderboard/results/v3/): random, oracle, sketchnav and its sketch-shuffle
#   control; task v1 (the heading arrow drawn at load; leaderboard/results/v3-task1/): skenavigator and flodiff
#   (their weights were trained with the heading, so they play task v1 only), SkeNavigator's ablations and its
#   sketch-shuffle control, and sketchnav, random and oracle beside them.
# Each run is timed; the times of the committed runs are in leaderboard/run_v3.log. Rerun to resume: a finished
# file is kept, --resume continues a killed run. Then: skena-bench leaderboard leaderboard/results --out leaderboard --html
cd "$(dirname "$0")/.."
B=${BIN:-.venv/bin}/skena-bench
SPLITS="val_seen_low val_seen_high val_unseen_low val_unseen_high"
V2=leaderboard/results/v3 V1=leaderboard/results/v3-task1
mkdir -p $V2 $V1
t() { local s; s=$(date +%s); "$@"; local rc=$?; echo "TIME $(( $(date +%s) - s )) s rc $rc :: $*"; }
run() {  # run OUT ARGS...: one eval unless its results file is there
  local out=$1; shift
  [[ -f $out ]] || t "$B" eval "$@" --out "$out" --resume --quiet
}
for split in $SPLITS; do
  for agent in random oracle; do run $V2/${agent}_$split.json --agent $agent --split $split --renderer fast; done
done
for split in $SPLITS; do run $V2/sketchnav_$split.json --agent sketchnav --split $split; done
for split in $SPLITS; do run $V1/skenavigator_$split.json --agent skenavigator --split $split --task-version 1; done
for split in $SPLITS; do
  run $V2/sketchnav_${split}_sketch-shuffle.json --agent sketchnav --split $split --sketch-shuffle
done
for split in $SPLITS; do run $V1/sketchnav_$split.json --agent sketchnav --split $split --task-version 1; done
for split in $SPLITS; do run $V1/flodiff_$split.json --agent flodiff --split $split --task-version 1; done
for split in $SPLITS; do
  for agent in random oracle; do
    run $V1/${agent}_$split.json --agent $agent --split $split --renderer fast --task-version 1
  done
done
for split in $SPLITS; do
  run $V1/skenavigator_${split}_sketch-shuffle.json --agent skenavigator --split $split --task-version 1 --sketch-shuffle
  for agent in skenavigator-depth skenavigator-map skenavigator-rgbd; do
    run $V1/${agent}_$split.json --agent $agent --split $split --task-version 1
  done
done
