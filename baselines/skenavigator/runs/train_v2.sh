#!/usr/bin/env bash
# Issue 27: SkeNavigator on task v2 and sor-procedural-v3, one variant per run, from the repository root:
#   bash baselines/skenavigator/runs/train_v2.sh VARIANT            # full, map, depth or rgbd: starts the run
#   bash baselines/skenavigator/runs/train_v2.sh VARIANT --resume   # continues it from its committed checkpoint
# The same budget for every variant (BC, 5 DAgger rounds of 400 episodes, 1 M PPO steps). The demonstrations are
# not committed (10 GB): the first step remakes them byte for byte (18 min on the 2-core machine for depth; RGB-D
# needs its own, drawn by the tiny renderer) and skips when they are complete.
set -euo pipefail
cd "$(dirname "$0")/../../.."
VARIANT=${1:?give the variant: full, map, depth or rgbd}
shift
DEMOS=runs/demos-v3-t2
RENDER=()
if [ "$VARIANT" = rgbd ]; then
  DEMOS=runs/demos-v3-t2-rgb
  RENDER=(--renderer tiny)
fi
if ! { [ -f $DEMOS/index.json ] && grep -q '"complete": true' $DEMOS/index.json; }; then
  COLLECT=(--split train --episodes 20000 --out $DEMOS --workers 2 --resolution 64 --sketch-size 128
           --task-version 2 --shard-episodes 200)
  [ "$VARIANT" = rgbd ] && COLLECT+=(--rgb --renderer tiny)
  [ -d $DEMOS ] && COLLECT+=(--resume)
  skena-bench demos collect "${COLLECT[@]}"
fi
python -m skena_baselines.skenavigator.train --out baselines/skenavigator/runs/v2-$VARIANT --variant $VARIANT \
  --task-version 2 --demos $DEMOS --holdout-episodes 200 --holdout-every 250 \
  --bc-updates 4000 --bc-episodes 16 \
  --dagger-rounds 5 --dagger-episodes 400 --dagger-updates 300 --dagger-max-steps 250 \
  --total-steps 1000000 --num-envs 4 \
  --torch-threads 2 --checkpoint-minutes 5 --seed 0 "${RENDER[@]}" "$@"
