#!/bin/bash
# One device call for issue 5 with conv_impl="auto" (session 43: GEMM convolutions 3-5x faster than
# XLA's at 100-500 rows on the H100, slower at 2000), most telling first:
#   1. batched EA and DD at B = 1000, MJX with unrolled line searches, float32, --conv-impl auto: EA's
#      compacted sub-batches (126-500 rows) run as GEMMs, DD's 2000-row calls on XLA's convolutions.
#      Does EA/DD come under 1.5 (1 - saved) + 0.02 (session 13 with XLA's: 0.905 against 0.601)?
#   2. EA's 1000-step host-env episode, split (decision on the host CPU) and one jitted step per env step,
#      auto (GEMMs at 2 rows) (session 13: 4.18 s with XLA's convolutions, one jitted step);
#   3. bench_host_step.py: one planless step piece by piece (never run on a GPU);
#   4. batched at B = 50 with auto (session 13 with XLA's: 0.301 against 0.227).
# Carry .whl and .data/random_obs_hopper.npy (python experiments/timing.py --save-random-obs ...);
# `bash tools/device/slim_tree.sh on` first (random weights: no checkpoint needed).
# Session 44 (H100): stage 1 took 227 s alone (compiles 56 and 88 s, 5 steps x 2 runs each), so its cap is
# 330 s (240 cut EA); the whole call then needs DEADLINE ~600 for stage 4 (B = 50), or run stage 4 in a call of its own.
# $OUT: batched_timing_auto_b1000.json, episode_timing_split_auto.json, bench_host_step.json,
# batched_timing_auto_b50.json, results.tgz (logs and markdown).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-560}; source tools/device/clock.sh  # left, stage, the wheel preflight
RO="--random-obs .data/random_obs_hopper.npy"
common="experiments/timing.py --delta ${DELTA:-0.92061} --chunk 20 $RO --conv-impl auto"
stage 330 python3 $common --unroll-ls --parts batched --batch 1000 --batched-steps 5 --timed-runs 2 \
  --out /tmp/b1000 > /tmp/logs/batched_b1000.log 2>&1; echo "batched_b1000 rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/b1000/batched_timing.json "$OUT/batched_timing_auto_b1000.json" 2>/dev/null; cat /tmp/b1000/timing.md 2>/dev/null
stage 110 python3 $common --parts ea_split,ea_host --out /tmp/split > /tmp/logs/host_split.log 2>&1
echo "host_split rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/split/episode_timing.json "$OUT/episode_timing_split_auto.json" 2>/dev/null; cat /tmp/split/timing.md 2>/dev/null
stage 80 python3 experiments/bench_host_step.py $RO --conv-impl auto --out /tmp/bhs > /tmp/logs/bench_host_step.log 2>&1
echo "bench_host_step rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/bhs/bench_host_step.json "$OUT/" 2>/dev/null; cat /tmp/bhs/bench_host_step.md 2>/dev/null
stage 200 python3 $common --unroll-ls --parts batched --batch 50 --batched-steps 10 --timed-runs 2 \
  --out /tmp/b50 > /tmp/logs/batched_b50.log 2>&1; echo "batched_b50 rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/b50/batched_timing.json "$OUT/batched_timing_auto_b50.json" 2>/dev/null; cat /tmp/b50/timing.md 2>/dev/null
cp -r /tmp/b1000 /tmp/split /tmp/bhs /tmp/b50 /tmp/logs/ 2>/dev/null
tar czf "$OUT/results.tgz" -C /tmp logs
ls -la "$OUT"
