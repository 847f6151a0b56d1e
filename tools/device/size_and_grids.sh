#!/bin/bash
# Issue 6, the second of two back-to-back device calls (after tools/device/train_models.sh on the still-warm
# machine, whose exports wait in runs/device_models/): Table I's grids for the datasets in GRIDS (as
# table1_grids.sh: NAME:HEAD entries, NAME_TAG:HEAD for a tagged training run's dd_NAME_TAG.msgpack, each grid's diffuser runs/device_models/dd_NAME.msgpack when the first
# call trained one, else .data/dd/dd_NAME.msgpack (carried), else the committed one) in PAR queues, and beside them one more queue that compares U-Net
# sizes: experiments/evaluate.py (METHODS, default DD and EA-NLL at SIZE_DELTA, SIZE_EPISODES episodes, the
# same seeds for each) for every diffuser in SIZES (paths; default the first call's dim-32 and dim-128
# hopper-medium runs from scratch), with the committed ensemble SIZE_ENS.
# $OUT: summary.md (every grid's and evaluation's table), results.tar (their JSON, plots and logs).
# Env: GRIDS, PAR (grid queues, default 1), DEADLINE, SIZES, SIZE_ENV, SIZE_DATASET, SIZE_ENS, SIZE_DELTA, SIZE_EPISODES,
# GRID_ARGS (more evaluate_grid.py flags for every grid, e.g. "--target-return 0.7").
# RESERVE_S (default 10): seconds of DEADLINE kept after the last grid for the summary and the tar; each grid and
# evaluation may run to DEADLINE - RESERVE_S (session 70 lost a grid cut at 900 of 1,000 steps under the old 30).
# Give the device call's timeout DEADLINE + about 15 s for the wheel install before the clock starts.
set -u
OUT=${OUT:-/tmp/out}; rm -rf /tmp/summary.md /tmp/grid /tmp/size /tmp/logs  # the first call's, already back
mkdir -p "$OUT" /tmp/logs /tmp/grid /tmp/size
DEADLINE=${DEADLINE:-560}; source tools/device/clock.sh  # left, stage, the wheel preflight
export JAX_COMPILATION_CACHE_DIR=$PWD/runs/jax_cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
A=jaxplan/assets/models
source tools/device/grid_lib.sh  # grid ENV DS DD ENS CAP [ARGS...]
GRIDS=${GRIDS-hopper-medium-expert:nll hopper-medium-expert:mse}  # GRIDS= (empty): no grids
SIZES=${SIZES-runs/device_models/dd_hopper-medium_dim32.msgpack runs/device_models/dd_hopper-medium_dim128.msgpack}  # SIZES= : none
SIZE_ENV=${SIZE_ENV:-hopper}; SIZE_DATASET=${SIZE_DATASET:-medium}
SIZE_ENS=${SIZE_ENS:-$A/$SIZE_ENV-$SIZE_DATASET/ensemble_nll.msgpack}
# PAR defaults to 1 (one grid after another): side by side each grid ran 2-3x slower, so two took longer
# than one after the other (session 64, H100: hopper medium-expert's grid took 464 s beside another as a
# fresh machine's first call, hopper medium's and walker2d medium-expert's 148 and 229 s alone once warm;
# session 66, H200: the same two grids side by side were cut at 400 of 1,000 steps after 301 s, alone they took 187 and 197 s).
names=($GRIDS); PAR=${PAR:-1}; [ ${#names[@]} -eq 0 ] && PAR=0
export GFRAC=${GFRAC:-$(python3 -c "print(round(0.9 / ($PAR + 1), 2))")}  # GFRAC=: set it when another script shares the GPU
ls -la runs/device_models 2>/dev/null
pids=()
for (( q = 0; q < PAR; q++ )); do
  ( for (( j = q; j < ${#names[@]}; j += PAR )); do
      name=${names[$j]%%:*}; base=${name%%_*}; env=${base%%-*}; ds=${base#*-}; head=${names[$j]#*:}; [ "$head" = "${names[$j]}" ] && head=nll
      tag=${name#"$base"}; tag=${tag#_}
      dd=runs/device_models/dd_$name.msgpack; [ -f "$dd" ] || dd=.data/dd/dd_$name.msgpack  # carried
      [ -f "$dd" ] || dd=$A/$base/diffuser_dim32.msgpack
      [ -n "$tag" ] && [ "$dd" = $A/$base/diffuser_dim32.msgpack ] && { echo "grid $name: no tagged run dd_$name.msgpack, skipped" | tee -a /tmp/summary.md; continue; }
      GTAG=$tag grid "$env" "$ds" "$dd" "$A/$base/ensemble_$head.msgpack" $(( DEADLINE - ${RESERVE_S:-10} )) ${GRID_ARGS:-}
    done ) &
  pids+=($!)
done
( for dd in $SIZES; do  # one evaluation per diffuser, one after another
    n=$(basename "$dd" .msgpack); log=/tmp/logs/size_$n.log; t0=$(date +%s)
    [ -f "$dd" ] && [ -f "$SIZE_ENS" ] || { echo "size $n: missing $dd or $SIZE_ENS, skipped" | tee -a /tmp/summary.md; continue; }
    XLA_PYTHON_CLIENT_MEM_FRACTION=$GFRAC stage $(( DEADLINE - ${RESERVE_S:-10} )) python3 experiments/evaluate.py --env "$SIZE_ENV" \
      --dataset-name "$SIZE_DATASET" --diffuser "$dd" --ensemble-nll "$SIZE_ENS" --delta-nll ${SIZE_DELTA:-0.05} \
      --methods ${METHODS:-dd ea_nll} --episodes ${SIZE_EPISODES:-20} --no-progress --out /tmp/size/$n > "$log" 2>&1
    rc=$?
    { echo "### size $n rc=$rc in $(( $(date +%s) - t0 )) s (ended at $(( $(date +%s) - START )) s)"
      grep -v -i warp "$log" | tail -8; echo; } >> /tmp/summary.md
    echo "size $n rc=$rc in $(( $(date +%s) - t0 )) s"
  done ) &
pids+=($!)
wait "${pids[@]}"
cp /tmp/summary.md "$OUT/" 2>/dev/null
cp -r /tmp/grid /tmp/size /tmp/logs/ 2>/dev/null
tar cf "$OUT/results.tar" -C /tmp logs
cat /tmp/summary.md 2>/dev/null
ls -la "$OUT"
