#!/bin/bash
# One device call for issue 6's Table I: experiments/evaluate_grid.py (DD, Static, EA by validation return,
# EA calibrated, one batched rollout each) for every "env:dataset:diffuser:ensemble" in EVALS, one after
# another, each cut to what is left of DEADLINE (tools/device/grid_lib.sh's `grid`: thresholds by the
# ensemble's head, V / R validation and reported episodes, CHUNKS sampler sizes). XLA's persistent
# compilation cache is on, so datasets of one env with the same network shapes compile once.
# table1_train.sh / table1_grids.sh run the grids side by side instead; this runs any list of models.
# $OUT gets grid.tgz (each run's evaluate.json, grid.png, log) and summary.md.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/grid
DEADLINE=${DEADLINE:-540}; source tools/device/clock.sh  # left, stage, the wheel preflight
export JAX_COMPILATION_CACHE_DIR=$PWD/runs/jax_cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
source tools/device/grid_lib.sh  # grid ENV DS DD ENS CAP [ARGS...]
for spec in ${EVALS:?EVALS="env:dataset:diffuser:ensemble ..."}; do
  IFS=: read -r env ds dd ens <<< "$spec"
  grid "$env" "$ds" "$dd" "$ens" "${CAP:-300}"
done
cp /tmp/summary.md "$OUT/" 2>/dev/null
cp /tmp/logs/grid_*.log /tmp/grid/ 2>/dev/null
tar czf "$OUT/grid.tgz" -C /tmp grid
