#!/bin/bash
# The parameter probe of baselines/sketchnav/README.md: every setting on the same 100 train episodes per style
# (train episodes drawn by seed 5000 + index; val is never touched). Writes OUT/<style>_<setting>.json.
#   bash baselines/sketchnav/sweep.sh OUT
set -e
out=${1:?give an output directory}
py=${PYTHON:-.venv/bin/python}
mkdir -p "$out"
probe() { local name=$1; shift; "$py" -m skena_baselines.sketchnav.probe --episodes 100 --seed 5000 "$@" \
          --out "$out/$name.json" 2>/dev/null | tee -a "$out/summary.jsonl"; }
for style in low high; do
  for r in 0.4 0.6 0.8; do
    for looks in 0 1; do
      probe "${style}_stop${r}_looks${looks}" --style $style --set stop_radius=$r --set arrival_looks=$looks
    done
  done
  for sigma in 0.1 0.25; do
    probe "${style}_sigma${sigma}" --style $style --set belief.sigma=$sigma
  done
done
