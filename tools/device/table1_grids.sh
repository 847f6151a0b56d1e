#!/bin/bash
# Issue 6, second of two back-to-back device calls (after tools/device/table1_train.sh, on the still-warm
# machine): Table I's grids (experiments/evaluate_grid.py, NLL ensemble) for the datasets in GRIDS
# (default the two the first call leaves: hopper-ME on its committed diffuser, walker2d-MR), in PAR
# queues side by side on the one GPU (default 1: one after another), each cut to what is left of DEADLINE. Diffusers from runs/device_models/dd_<env>-<dataset>.msgpack (the
# first call's, kept on the warm machine), else .data/dd/ (carried), else the committed one; the committed
# NLL ensembles (for the default: `slim_tree.sh on` keeping hopper-medium-expert/diffuser_dim32.msgpack and
# both datasets' ensemble_nll.msgpack, 41 MiB with the wheels, measured); the persistent XLA cache in runs/jax_cache/ (hopper's and walker2d's
# grid programs, compiled by the first call). $OUT: summary.md, results.tar (each grid's evaluate.json,
# grid.png and log), and the diffusers named in RETURN (default the fifth, walker2d-medium-replay's).
# HEADS (default nll; e.g. "mse" or "nll mse"): which committed ensembles each dataset's grids use; a GRIDS
# entry NAME:HEAD (e.g. hopper-medium:mse) names its own.
set -u
OUT=${OUT:-/tmp/out}; rm -rf /tmp/summary.md /tmp/grid /tmp/logs  # the first call's, already back
mkdir -p "$OUT" /tmp/logs /tmp/grid
DEADLINE=${DEADLINE:-560}; source tools/device/clock.sh  # left, stage, the wheel preflight
export JAX_COMPILATION_CACHE_DIR=$PWD/runs/jax_cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
A=jaxplan/assets/models
source tools/device/grid_lib.sh  # grid ENV DS DD ENS CAP [ARGS...]
GRIDS=${GRIDS:-hopper-medium-expert walker2d-medium-replay}
PAR=${PAR:-1}  # one grid after another: side by side each ran 2-3x slower (size_and_grids.sh says where measured)
export GFRAC=$(python3 -c "print(round(0.9 / $PAR, 2))")
ls runs/device_models runs/jax_cache 2>/dev/null | head -20
# PAR queues, the grids dealt to them in GRIDS' order; each queue runs its grids one after another.
names=($GRIDS); pids=()
for (( q = 0; q < PAR; q++ )); do
  ( for (( j = q; j < ${#names[@]}; j += PAR )); do
      name=${names[$j]%%:*}; env=${name%%-*}; ds=${name#*-}
      heads=${HEADS:-nll}; [[ ${names[$j]} == *:* ]] && heads=${names[$j]#*:}  # GRIDS entry NAME:HEAD
      dd=runs/device_models/dd_$name.msgpack; [ -f "$dd" ] || dd=.data/dd/dd_$name.msgpack
      [ -f "$dd" ] || dd=$A/$name/diffuser_dim32.msgpack  # committed (all six since session 43)
      for head in $heads; do  # one grid per committed ensemble head, one after another
        grid "$env" "$ds" "$dd" "$A/$name/ensemble_$head.msgpack" $(( DEADLINE - ${RESERVE_S:-10} ))
      done
    done ) &
  pids+=($!)
done
wait "${pids[@]}"
for name in ${RETURN:-walker2d-medium-replay}; do cp runs/device_models/dd_$name.msgpack "$OUT/" 2>/dev/null; done
cp /tmp/summary.md "$OUT/" 2>/dev/null
cp -r /tmp/grid /tmp/logs/ 2>/dev/null
tar cf "$OUT/results.tar" -C /tmp logs
cat /tmp/summary.md 2>/dev/null
ls -la "$OUT"
