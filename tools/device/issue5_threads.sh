#!/bin/bash
# A short device call for issue 5's split episode: are its planless steps slow because XLA's CPU thread
# pool sleeps between decisions? Session 45 (H200 host, Intel Xeon 16 cores): the episode's decisions
# took 0.53 ms median, 3.4x bench_host_step's back-to-back 0.156 ms (after a cache flush: 0.755).
# On the 2-core CPU no such gap shows. Stages, most telling first:
#   1. bench_host_step.py, the split pieces only (no U-Net compile): decide back to back, after a cache
#      flush, after an untimed Gymnasium step (the episode's pattern), the Gymnasium step;
#   2. the same with XLA's CPU dots single-threaded (--xla_cpu_multi_thread_eigen=false);
#   3. the split 1000-step episode (timing.py --parts ea_split) with that flag, then (EPISODE_DEFAULT=1)
#      under default flags in the same call, so the two compare on one host;
#   4. DD's 1000-step host episode under default flags (--parts dd_host), issue 5's B = 1 reference
#      (session 13, H100, XLA's convolutions: 90.2 s), if time is left.
# Session 45's call (H200, DEADLINE 150, without stage 3's default episode): stage 1 showed no gap after a
# Gymnasium step (0.227 against 0.217 ms), stage 2 none from the flag (0.223), the episode 1.21 s.
# Session 46 (a fresh start, DEADLINE 380): both bench stages ran out of their then 45-s caps (first imports and
# compiles), so they are capped at 80 s now; the three episodes ran (1.24, 1.29 and DD 44.19 s).
# Carry .whl and .data/random_obs_hopper.npy; `bash tools/device/slim_tree.sh on` first.
# $OUT: bench_host_step_{default,single}.json, episode_timing_{single,default,dd}.json, logs.tgz.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-380}; source tools/device/clock.sh  # left, stage, the wheel preflight
RO=.data/random_obs_hopper.npy
SINGLE=--xla_cpu_multi_thread_eigen=false
bench() {  # name : the split pieces into /tmp/bh_<name>
  rm -rf /tmp/bh_$1  # a skipped stage must not pass on an older run's files
  stage 80 python3 experiments/bench_host_step.py --random-obs $RO --conv-impl auto ${EXTRA_BENCH:-} \
    --pieces split_decide,split_decide_cold,split_decide_after_gym,gym --out /tmp/bh_$1 > /tmp/logs/bh_$1.log 2>&1
  echo "bench $1 rc=$? at $(( $(date +%s) - START )) s"
  cp /tmp/bh_$1/bench_host_step.json "$OUT/bench_host_step_$1.json" 2>/dev/null; grep "^|" /tmp/bh_$1/bench_host_step.md 2>/dev/null
}
bench default
XLA_FLAGS=$SINGLE bench single
source tools/device/issue5_lib.sh  # episode NAME [PARTS [CAP]], PIN / EXTRA
XLA_FLAGS=$SINGLE episode single
[ "${EPISODE_DEFAULT:-1}" = 1 ] && episode default
[ "${DD_EPISODE:-1}" = 1 ] && episode dd dd_host 150
for n in bh_default bh_single ep_single ep_default ep_dd; do cp -r /tmp/$n /tmp/logs/ 2>/dev/null; done
tar czf "$OUT/logs.tgz" -C /tmp logs
ls -la "$OUT"
