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
# run NAME CAP DIR JSON OUTFILE ARGS...: one stage, `python3 ARGS --out DIR` cut to CAP s, its log in
# /tmp/logs/NAME.log, then DIR/JSON copied to $OUT/OUTFILE.
run() {
  local name=$1 cap=$2 dir=$3 json=$4 outfile=$5; shift 5
  stage "$cap" python3 "$@" --out "$dir" > /tmp/logs/$name.log 2>&1
  echo "$name rc=$?"; cp "$dir/$json" "$OUT/$outfile" 2>/dev/null
}
common="experiments/timing.py --delta ${DELTA:-0.92061} --chunk 20 $RO"
run batched_bf16 240 /tmp/b_bf16 batched_timing.json batched_timing_bf16.json $common --unroll-ls --sample-dtype bfloat16 --parts batched --batch 1000 --batched-steps 5
run bhs_float32 90 /tmp/bhs_float32 bench_host_step.json bench_host_step_float32.json experiments/bench_host_step.py --sample-dtype float32 $RO
run host_bf16 120 /tmp/th_bf16 episode_timing.json episode_timing_bf16.json $common --sample-dtype bfloat16 --parts ea_host,dd_host --dd-episode-steps 300
run bhs_bfloat16 90 /tmp/bhs_bfloat16 bench_host_step.json bench_host_step_bfloat16.json experiments/bench_host_step.py --sample-dtype bfloat16 $RO
run batched50_bf16 200 /tmp/b50_bf16 batched_timing.json batched_timing_bf16_b50.json $common --unroll-ls --sample-dtype bfloat16 --parts batched --batch 50 --batched-steps 10
run batched_f32 250 /tmp/b_f32 batched_timing.json batched_timing_f32.json $common --unroll-ls --parts batched --batch 1000 --batched-steps 10
cp -r /tmp/bhs_* /tmp/th_bf16 /tmp/b_bf16 /tmp/b50_bf16 /tmp/b_f32 /tmp/logs/ 2>/dev/null
tar czf "$OUT/logs.tgz" -C /tmp logs
cat /tmp/bhs_*/bench_host_step.md 2>/dev/null; cat /tmp/th_bf16/timing.md /tmp/b_bf16/timing.md /tmp/b50_bf16/timing.md /tmp/b_f32/timing.md 2>/dev/null
