#!/usr/bin/env bash
# Issue 27: SkeNavigator (full) on task v2 and sor-procedural-v3, run from the repository root. The same command
# starts the run and, with --resume appended (bash this-file --resume), continues it from the committed
# checkpoint.pt exactly. The demonstrations are not committed (10 GB): the first line remakes them byte for byte
# (18 min on the 2-core machine; it skips when they are complete and refuses other settings).
set -euo pipefail
cd "$(dirname "$0")/../../.."
DEMOS=runs/demos-v3-t2
[ -f $DEMOS/index.json ] && grep -q '"complete": true' $DEMOS/index.json || \
  skena-bench demos collect --split train --episodes 20000 --out $DEMOS --workers 2 --resolution 64 \
    --sketch-size 128 --task-version 2 --shard-episodes 200 $([ -d $DEMOS ] && echo --resume)
python -m skena_baselines.skenavigator.train --out baselines/skenavigator/runs/v2-full --variant full \
  --task-version 2 --demos $DEMOS --holdout-episodes 200 --holdout-every 250 \
  --bc-updates 4000 --bc-episodes 16 \
  --dagger-rounds 5 --dagger-episodes 400 --dagger-updates 300 --dagger-max-steps 250 \
  --total-steps 1000000 --num-envs 4 \
  --torch-threads 2 --checkpoint-minutes 5 --seed 0 "$@"
