#!/bin/bash
# A short device call for issue 5's split episode: does pinning the process to one core (or two) bring
# the episode's decisions near bench_host_step's back-to-back time? Session 46 (H200 host, Intel Xeon
# 16 cores): the decision took 0.469 ms median inside the episode, where session 45's bench gave 0.156
# back to back and 0.655-0.755 after a cache flush. The ensemble's weights are 5.5 MB (f32), so a
# decision that finds them out of cache reads them from memory; XLA:CPU may also run it on another
# thread each call. Stages, each the split 1000-step episode (timing.py --parts ea_split) on one host:
#   1. default (the baseline, in the same call);  2. XLA:CPU computations inline in the calling thread
#   (timing.py --cpu-inline: no hand-off to a worker thread per decision);  3. taskset -c 0;  4. both;
#   5. taskset -c 0,1;  6. bench_host_step's split pieces under taskset -c 0, if time is left.
# Carry .whl and .data/random_obs_hopper.npy; `bash tools/device/slim_tree.sh on` first.
# $OUT: episode_timing_<variant>.json, bench_host_step_core0.json, logs.tgz.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-320}; source tools/device/clock.sh  # left, stage, the wheel preflight
RO=.data/random_obs_hopper.npy
source tools/device/issue5_lib.sh  # episode NAME [PARTS [CAP]], PIN / EXTRA
command -v taskset > /dev/null || echo "no taskset: the pinned stages run unpinned"
episode default ea_split 80
EXTRA=--cpu-inline episode inline ea_split 80
PIN=0 episode core0 ea_split 80
PIN=0 EXTRA=--cpu-inline episode inline_core0 ea_split 80
PIN=0,1 episode core01 ea_split 80
rm -rf /tmp/bh_core0; stage 80 taskset -c 0 python3 experiments/bench_host_step.py --random-obs $RO --conv-impl auto \
  --pieces split_decide,split_decide_cold,split_decide_after_gym,gym --out /tmp/bh_core0 > /tmp/logs/bh_core0.log 2>&1
echo "bench core0 rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/bh_core0/bench_host_step.json "$OUT/bench_host_step_core0.json" 2>/dev/null; grep "^|" /tmp/bh_core0/bench_host_step.md 2>/dev/null
for n in ep_default ep_inline ep_core0 ep_inline_core0 ep_core01 bh_core0; do cp -r /tmp/$n /tmp/logs/ 2>/dev/null; done
tar czf "$OUT/logs.tgz" -C /tmp logs
ls -la "$OUT"
