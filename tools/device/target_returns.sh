#!/bin/bash
# Issue 6: does the return condition explain a falling planner? experiments/evaluate.py (METHODS, default DD
# only) on one dataset at every target return in TARGETS (default the paper's 0.9 and 0.6, inside walker2d
# medium's labels, whose largest is 0.647), all side by side, the same seeds for each, cut to DEADLINE.
# Runs beside size_and_grids.sh (it keeps its files out of /tmp/logs, which that script clears).
# $OUT: targets.md (each run's table), targets.tar (their JSON and logs).
# Env: ENV, DS, DD (diffuser), ENS (ensemble for actions), TARGETS, EPISODES, METHODS, DEADLINE, GFRAC,
# EXTRA (more evaluate.py flags, e.g. "--steps 5" for a check on the CPU).
set -u
OUT=${OUT:-/tmp/out}; DEADLINE=${DEADLINE:-500}; source tools/device/clock.sh
ENV=${ENV:-walker2d}; DS=${DS:-medium}; A=jaxplan/assets/models
DD=${DD:-$A/$ENV-$DS/diffuser_dim32.msgpack}; ENS=${ENS:-$A/$ENV-$DS/ensemble_nll.msgpack}
TARGETS=${TARGETS:-0.9 0.6}; T=/tmp/target; rm -rf $T; mkdir -p $T/logs "$OUT"
[ -f "$DD" ] && [ -f "$ENS" ] || { echo "target_returns: missing $DD or $ENS" | tee $T/targets.md; cp $T/targets.md "$OUT/"; exit 1; }
pids=()
for t in $TARGETS; do
  ( t0=$(date +%s); log=$T/logs/target_$t.log
    XLA_PYTHON_CLIENT_MEM_FRACTION=${GFRAC:-0.2} stage $(( DEADLINE - 20 )) python3 experiments/evaluate.py --env "$ENV" \
      --dataset-name "$DS" --diffuser "$DD" --ensemble-nll "$ENS" --methods ${METHODS:-dd} --episodes ${EPISODES:-20} \
      --target-return "$t" --no-progress --out $T/target_$t ${EXTRA:-} > "$log" 2>&1
    rc=$?
    { echo "### $ENV-$DS target return $t rc=$rc in $(( $(date +%s) - t0 )) s"; grep -v -i warp "$log" | tail -6; echo; } > $T/summary_$t.md
    echo "target $t rc=$rc in $(( $(date +%s) - t0 )) s" ) &
  pids+=($!)
done
wait "${pids[@]}"
cat $T/summary_*.md > "$OUT/targets.md"; tar cf "$OUT/targets.tar" -C /tmp target
cat "$OUT/targets.md"
