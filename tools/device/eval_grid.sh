#!/bin/bash
# One device call for issue 6's Table I: experiments/evaluate_grid.py (DD, Static, EA by validation return,
# EA calibrated, one batched rollout each) for every "env:dataset:diffuser:ensemble" in EVALS, in order,
# each cut to what is left of DEADLINE. XLA's persistent compilation cache is on, so datasets of one env
# with the same network shapes compile once. Meant for the warm machine right after train_models.sh,
# whose exports wait in runs/device_models/ (dd_<env>-<dataset>.msgpack, ens_<env>-<dataset>_nll.msgpack);
# committed models can be named too (keep them with `slim_tree.sh on PATH...`).
# GRID_NLL / GRID_MSE: the thresholds (default: docs/results.md's NLL and MSE ranges); V / R: validation
# and reported episodes per threshold (default 10 / 50).
# $OUT gets grid.tgz (each run's evaluate.json, grid.png, log) and summary.md.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
DEADLINE=${DEADLINE:-540}; source tools/device/clock.sh  # left, stage, the wheel preflight
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
GRID_NLL=${GRID_NLL:-0.01 0.02 0.05 0.1 0.2 0.5}
GRID_MSE=${GRID_MSE:-0.002 0.005 0.01 0.02 0.05 0.1}
mkdir -p /tmp/grid
for spec in ${EVALS:?EVALS="env:dataset:diffuser:ensemble ..."}; do
  IFS=: read -r env ds dd ens <<< "$spec"
  [ -f "$dd" ] && [ -f "$ens" ] || { echo "$env-$ds: missing $dd or $ens, skipped"; continue; }
  case "$ens" in *mse*) grid=$GRID_MSE; head=mse ;; *) grid=$GRID_NLL; head=nll ;; esac
  dir=/tmp/grid/${env}-${ds}_$head
  t0=$(date +%s)
  stage "${CAP:-300}" python3 experiments/evaluate_grid.py --env "$env" --dataset-name "$ds" --diffuser "$dd" --ensemble "$ens" \
    --grid $grid --validation-episodes ${V:-10} --episodes ${R:-50} --no-progress --out "$dir" > /tmp/logs/grid_${env}-${ds}_$head.log 2>&1
  echo "$env-$ds $head rc=$? in $(( $(date +%s) - t0 )) s"
  grep -v warp /tmp/logs/grid_${env}-${ds}_$head.log | tail -7 | tee -a "$OUT/summary.md"
done
cp /tmp/logs/*.log /tmp/grid/ 2>/dev/null
tar czf "$OUT/grid.tgz" -C /tmp grid
