#!/bin/bash
# One device call for issue 5 after session 13's findings: on the H100 a float32 U-Net forward takes
# as long at 200 rows as at 2000 (24 ms: cuDNN's float32 convs leave the TF32 rate below ~2000 rows),
# so EA's compacted sub-batches cost DD's time at B = 1000 (ratio 0.905 against a bound of 0.601),
# while bfloat16 scales (2.5 ms at 200 rows, 14.7 ms at 2000). This call, in this order (a short
# DEADLINE drops the last stages):
#   1. batched EA and DD at B = 1000 with bfloat16 sampling (MJX, unrolled line searches);
#   2. one host-env B = 1 step taken apart (experiments/bench_host_step.py), float32;
#   3. the host-env EA (1000 steps) and DD (300 steps) episodes with bfloat16 sampling;
#   4. bench_host_step in bfloat16, batched bf16 at B = 50, float32 at B = 1000 over 10 steps.
# Carry .whl and .data/random_obs_hopper.npy; run `bash tools/device/slim_tree.sh on` first.
# $OUT gets bench_host_step_{float32,bfloat16}.json, episode_timing_bf16.json, batched_timing_{bf16,bf16_b50,f32}.json,
# logs.tgz (8 files at most).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-540}; source tools/device/clock.sh  # left, stage, the wheel preflight
RO="--random-obs .data/random_obs_hopper.npy"
bhs() {  # bench_host_step DTYPE CAP
  stage $2 python3 experiments/bench_host_step.py --sample-dtype $1 $RO --out /tmp/bhs_$1 > /tmp/logs/bhs_$1.log 2>&1
  echo "bench_host_step $1 rc=$?"; cp /tmp/bhs_$1/bench_host_step.json "$OUT"/bench_host_step_$1.json 2>/dev/null
}
common="experiments/timing.py --delta ${DELTA:-0.92061} --chunk 20 $RO"
# Stages in order of what issue 5 needs most (a short DEADLINE drops the last ones): the B = 1000 ratio
# in bfloat16, then the B = 1 step taken apart, the bf16 host episodes, B = 50, float32 B = 1000.
stage 240 python3 $common --unroll-ls --sample-dtype bfloat16 --parts batched --batch 1000 --batched-steps 5 --out /tmp/b_bf16 > /tmp/logs/batched_bf16.log 2>&1
echo "batched bf16 B=1000 rc=$?"; cp /tmp/b_bf16/batched_timing.json "$OUT"/batched_timing_bf16.json 2>/dev/null
bhs float32 90
stage 120 python3 $common --sample-dtype bfloat16 --parts ea_host,dd_host --dd-episode-steps 300 --out /tmp/th_bf16 > /tmp/logs/host_bf16.log 2>&1
echo "host episodes bf16 rc=$?"; cp /tmp/th_bf16/episode_timing.json "$OUT"/episode_timing_bf16.json 2>/dev/null
bhs bfloat16 90
stage 200 python3 $common --unroll-ls --sample-dtype bfloat16 --parts batched --batch 50 --batched-steps 10 --out /tmp/b50_bf16 > /tmp/logs/batched50_bf16.log 2>&1
echo "batched bf16 B=50 rc=$?"; cp /tmp/b50_bf16/batched_timing.json "$OUT"/batched_timing_bf16_b50.json 2>/dev/null
stage 250 python3 $common --unroll-ls --parts batched --batch 1000 --batched-steps 10 --out /tmp/b_f32 > /tmp/logs/batched_f32.log 2>&1
echo "batched f32 rc=$?"; cp /tmp/b_f32/batched_timing.json "$OUT"/batched_timing_f32.json 2>/dev/null
cp -r /tmp/bhs_* /tmp/th_bf16 /tmp/b_bf16 /tmp/b50_bf16 /tmp/b_f32 /tmp/logs/ 2>/dev/null
tar czf "$OUT/logs.tgz" -C /tmp logs
cat /tmp/bhs_*/bench_host_step.md 2>/dev/null; cat /tmp/th_bf16/timing.md /tmp/b_bf16/timing.md /tmp/b50_bf16/timing.md /tmp/b_f32/timing.md 2>/dev/null
