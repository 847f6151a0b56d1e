#!/bin/bash
# One device call for what session 59 could not run (issue 6): Table II's DT row with the env on the host
# and on MJX (experiments/timing.py --parts dt_host,dt; random weights of the DT paper's size, B = 1),
# then the ensemble-size ablation with MSE members, as the paper's (experiments/ablation_ensemble.py: all
# member subsets of each M, one batch) on hopper medium-expert's committed diffuser and MSE ensemble, in
# what is left of DEADLINE. Keep those two model files in the tree: slim_tree.sh on
# jaxplan/assets/models/hopper-medium-expert/{diffuser_dim32,ensemble_mse}.msgpack
# Env: DEADLINE, DT_SECONDS (timing's cap), ABL_SUBSETS (10: all of them), ABL_EPISODES, ABL_STEPS, ABL_DELTA
# (0.02: the MSE head's validation-chosen delta in Table I), ABL_ENS.
# $OUT: timing_dt.tar (timing.py's files), ablation.tar (ablation_ensemble.py's), logs.tgz, summary.md.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-540}; source tools/device/clock.sh  # left, stage, the wheel preflight
M=jaxplan/assets/models/hopper-medium-expert
RO=.data/random_obs_hopper.npy  # made on the CPU: python experiments/timing.py --save-random-obs $RO (carry .data/random_obs_hopper.npy)
rm -rf /tmp/tdt /tmp/abl
t0=$(date +%s)
stage ${DT_SECONDS:-150} python3 experiments/timing.py --env hopper --parts dt_host,dt $( [ -f $RO ] && echo --random-obs $RO ) \
  --out /tmp/tdt > /tmp/logs/timing_dt.log 2>&1
echo "timing dt_host,dt rc=$? in $(( $(date +%s) - t0 )) s" | tee /tmp/summary.md
cat /tmp/tdt/timing.md >> /tmp/summary.md 2>/dev/null
tar cf "$OUT/timing_dt.tar" -C /tmp tdt 2>/dev/null
t0=$(date +%s)
stage $(( DEADLINE - 15 )) python3 experiments/ablation_ensemble.py --env hopper --diffuser $M/diffuser_dim32.msgpack \
  --ensemble ${ABL_ENS:-$M/ensemble_mse.msgpack} --delta ${ABL_DELTA:-0.02} --subsets ${ABL_SUBSETS:-10} \
  --episodes ${ABL_EPISODES:-30} --steps ${ABL_STEPS:-1000} --no-progress --out /tmp/abl > /tmp/logs/ablation.log 2>&1
echo "ablation rc=$? in $(( $(date +%s) - t0 )) s" | tee -a /tmp/summary.md
grep -v -i warp /tmp/logs/ablation.log | tail -12 >> /tmp/summary.md
tar cf "$OUT/ablation.tar" -C /tmp abl 2>/dev/null
cp /tmp/summary.md "$OUT/"; tar czf "$OUT/logs.tgz" -C /tmp logs
cat /tmp/summary.md
