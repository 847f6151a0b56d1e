#!/bin/bash
# Since session 43 those five diffusers are committed (jaxplan/assets/models/*/diffuser_dim32.msgpack, 21,900-
# 31,600 steps): to train them further, run train_models.sh with DDS="env:.data/packed/<name>.hdf5:<committed
# path>" (two per call with `slim_tree.sh on` keeping them); for their Table I grids, table1_grids.sh with GRIDS.
# Issue 6, one device call that stands alone (session 21): the five diffusers Table I still lacks, side by
# side (tools/device/train_models.sh, TRAIN_DEADLINE s, default 300), then the grids of the datasets in
# GRIDS (default the four whose NLL ensembles fit the tree beside the packed datasets: hopper-medium,
# hopper-medium-replay, walker2d-medium-expert, walker2d-medium) side by side on the one GPU, each cut to
# what is left of DEADLINE. Meanwhile, beside the training, one warm-up grid per env on a 100-step
# throwaway diffuser over 100 steps fills the persistent XLA cache (runs/jax_cache/) with the grid
# programs the real grids then reuse (same shapes; the warm-ups' rows are not results).
# tools/device/table1_grids.sh, on the still-warm machine, runs the rest (hopper-ME, walker2d-MR) from
# runs/device_models/ (git-ignored, kept between calls).
# Carry .whl and .data/packed (pack_datasets.py); `slim_tree.sh on` keeping GRIDS' ensemble_nll.msgpack
# (59 MiB in all when this was written; 62.5 MiB in session 34 with mujoco 4.2.0's wheels: 25.6 tree + 36.9 carry). $OUT: the diffusers of GRIDS (dd_<env>-<dataset>.msgpack: 64 MiB come back per call,
# so the fifth, walker2d-MR's, waits in runs/device_models/), summary.md, results.tar (logs, grids).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs /tmp/grid runs/device_models
DEADLINE=${DEADLINE:-560}; source tools/device/clock.sh  # left, stage, the wheel preflight
export JAX_COMPILATION_CACHE_DIR=$PWD/runs/jax_cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
A=jaxplan/assets/models; P=.data/packed
source tools/device/grid_lib.sh  # grid ENV DS DD ENS CAP [ARGS...]
GRIDS=${GRIDS:-hopper-medium hopper-medium-replay walker2d-medium-expert walker2d-medium}
DDS=""
for ds in hopper-medium hopper-medium-replay walker2d-medium-expert walker2d-medium walker2d-medium-replay; do
  DDS="$DDS ${ds%%-*}:$P/$ds.hdf5:none"
done
( DEADLINE=${TRAIN_DEADLINE:-300} OUT=/tmp/train_out DDS="$DDS" bash tools/device/train_models.sh > /tmp/logs/train.log 2>&1
  echo "training done at $(( $(date +%s) - START )) s" ) &
train=$!
# Warm-ups: per env a 100-step throwaway diffuser, then its grid over 100 steps with a real ensemble.
warm() {
  local env=$1 ds=$2
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.06 timeout 150 python3 experiments/train_diffuser.py --dataset $P/$env-$ds.hdf5 --env $env \
    --workdir /tmp/dd_warm_$env --dim 32 --steps 100 --no-progress --export /tmp/warm_$env.msgpack > /tmp/logs/warm_$env.log 2>&1
  echo "warm-up diffuser $env rc=$? at $(( $(date +%s) - START )) s"
  GFRAC=0.06 grid $env warmup /tmp/warm_$env.msgpack $A/$env-$ds/ensemble_nll.msgpack 200 --steps 100
}
warm hopper medium & w1=$!
warm walker2d medium & w2=$!
wait $train; grep -v -i warp /tmp/logs/train.log | tail -12
# The diffusers go into $OUT as soon as they exist, so a call cut short before the grids end still returns them.
for name in $GRIDS; do cp runs/device_models/dd_$name.msgpack "$OUT/" 2>/dev/null; done
wait $w1 $w2
cp /tmp/train_out/logs.tgz /tmp/logs/train_logs.tgz 2>/dev/null
export GFRAC=0.2; pids=()
for name in $GRIDS; do
  env=${name%%-*}; ds=${name#*-}
  grid "$env" "$ds" runs/device_models/dd_$name.msgpack "$A/$name/ensemble_nll.msgpack" $(( DEADLINE - 25 )) &
  pids+=($!)
done
wait "${pids[@]}"
cp /tmp/summary.md "$OUT/" 2>/dev/null
cp -r /tmp/grid /tmp/logs/ 2>/dev/null
tar cf "$OUT/results.tar" -C /tmp logs
cat /tmp/summary.md 2>/dev/null
ls -la "$OUT" runs/device_models
