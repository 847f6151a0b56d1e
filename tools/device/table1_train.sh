#!/bin/bash
# Issue 6, first of two back-to-back device calls (session 21): the five diffusers Table I still lacks,
# side by side (tools/device/train_models.sh, TRAIN_DEADLINE s, default 450), and meanwhile hopper
# medium-expert's grid on its committed diffuser (which also fills the persistent XLA cache with the
# hopper grid program that the other hopper datasets reuse) and a walker2d warm-up grid on a 100-step
# throwaway diffuser (same shapes, so the walker2d program is cached too; its rows are not results).
# The second call, tools/device/table1_grids.sh, runs the other grids on the still-warm machine from
# runs/device_models/ (git-ignored, kept between calls) with the cache in runs/jax_cache/.
# Carry .whl and .data/packed (pack_datasets.py); `slim_tree.sh on` keeping hopper-ME's diffuser and
# NLL ensemble (62 MiB in all with the six packed datasets' five). $OUT: four of the five diffusers (dd_<env>-<dataset>.msgpack; 64 MiB come back per call,
# the fifth waits in runs/device_models/ for the second call), summary.md, results.tar (logs, grid).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs /tmp/grid runs/device_models
DEADLINE=${DEADLINE:-560}; source tools/device/clock.sh  # left, stage, the wheel preflight
export JAX_COMPILATION_CACHE_DIR=$PWD/runs/jax_cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
A=jaxplan/assets/models; P=.data/packed
source tools/device/grid_lib.sh  # grid ENV DS DD ENS CAP [ARGS...]
DDS=""
for ds in hopper-medium hopper-medium-replay walker2d-medium-expert walker2d-medium walker2d-medium-replay; do
  DDS="$DDS ${ds%%-*}:$P/$ds.hdf5:none"
done
( DEADLINE=${TRAIN_DEADLINE:-450} OUT=/tmp/train_out DDS="$DDS" bash tools/device/train_models.sh > /tmp/logs/train.log 2>&1
  echo "training done at $(( $(date +%s) - START )) s" ) &
train=$!
# hopper-ME's grid on the committed diffuser, beside the training
( GFRAC=0.12 grid hopper medium-expert $A/hopper-medium-expert/diffuser_dim32.msgpack \
    $A/hopper-medium-expert/ensemble_nll.msgpack $(( DEADLINE - 40 )) ) &
gh=$!
# walker2d warm-up: a 100-step throwaway diffuser and NLL ensemble (the committed ensembles' shapes), then
# their grid over 100 steps (compiles what the real ones run; not results)
( XLA_PYTHON_CLIENT_MEM_FRACTION=0.08 timeout 150 python3 experiments/train_diffuser.py --dataset $P/walker2d-medium-expert.hdf5 \
    --env walker2d --workdir /tmp/dd_warm --dim 32 --steps 100 --no-progress --export /tmp/warm_walker2d.msgpack > /tmp/logs/warm_train.log 2>&1
  echo "warm-up diffuser rc=$? at $(( $(date +%s) - START )) s"
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.08 timeout 150 python3 experiments/train_ensemble.py --dataset $P/walker2d-medium-expert.hdf5 \
    --env walker2d --head nll --workdir /tmp/ens_warm --steps 100 --no-progress --export /tmp/warm_walker2d_nll.msgpack > /tmp/logs/warm_ens.log 2>&1
  echo "warm-up ensemble rc=$? at $(( $(date +%s) - START )) s"
  GFRAC=0.08 grid walker2d warmup /tmp/warm_walker2d.msgpack /tmp/warm_walker2d_nll.msgpack 240 --steps 100 ) &
gw=$!
wait $train
cat /tmp/logs/train.log | grep -v -i warp | tail -12
wait $gh $gw
ls /tmp/train_out
n=0
for f in /tmp/train_out/dd_*.msgpack; do
  [ -f "$f" ] || continue
  case "$f" in *walker2d-medium-replay*) continue ;; esac  # the fifth comes back with the second call
  cp "$f" "$OUT/"; n=$(( n + 1 ))
done
cp /tmp/train_out/logs.tgz /tmp/logs/train_logs.tgz 2>/dev/null
cp /tmp/summary.md "$OUT/" 2>/dev/null
cp -r /tmp/grid /tmp/logs/ 2>/dev/null
tar cf "$OUT/results.tar" -C /tmp logs
cat /tmp/summary.md 2>/dev/null
ls -la "$OUT" runs/device_models
