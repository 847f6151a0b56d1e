#!/bin/bash
# One device call for issues 5 and 2 that needs no dataset (session 21, while the CPU makes them):
#   1. issue 5: batched EA and DD at B = 1000 with bfloat16 sampling (timing.py --sample-dtype bfloat16,
#      MJX, unrolled line searches): does bf16 bring EA/DD under 1.5 (1 - saved) + 0.02?
#   2. issue 2: bench_env hopper B = 8192 with MJX's RK4 unroll of 3 against the rolled loop (1);
#   3. issue 5: the host-env EA 1000-step episode (and a 300-step DD one) with bfloat16 sampling.
# Carry .whl and .data/random_obs_hopper.npy; `bash tools/device/slim_tree.sh on` first.
# $OUT: batched_timing_bf16.json, bench_env_rk4_b8192.{json,md}, episode_timing_bf16.json, results.tgz.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-520}; source tools/device/clock.sh  # left, stage, the wheel preflight
RO="--random-obs .data/random_obs_hopper.npy"
common="experiments/timing.py --delta ${DELTA:-0.92061} --chunk 20 $RO"
stage 230 python3 $common --unroll-ls --sample-dtype bfloat16 --parts batched --batch 1000 --batched-steps 5 \
  --out /tmp/b_bf16 > /tmp/logs/batched_bf16.log 2>&1; echo "batched_bf16 rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/b_bf16/batched_timing.json "$OUT/batched_timing_bf16.json" 2>/dev/null
stage 160 python3 experiments/bench_env.py --no-gym --env hopper --batch 8192 --steps 100 --ls-iterations 8 --unroll-ls \
  --rk4-unroll 3 1 --out /tmp/rk4 --tag rk4_b8192 > /tmp/logs/rk4_b8192.log 2>&1; echo "rk4 rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/rk4/bench_env_rk4_b8192.* "$OUT/" 2>/dev/null
stage 120 python3 $common --sample-dtype bfloat16 --parts ea_host,dd_host --dd-episode-steps 300 \
  --out /tmp/th_bf16 > /tmp/logs/host_bf16.log 2>&1; echo "host_bf16 rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/th_bf16/episode_timing.json "$OUT/episode_timing_bf16.json" 2>/dev/null
cp -r /tmp/b_bf16 /tmp/rk4 /tmp/th_bf16 /tmp/logs/ 2>/dev/null
tar czf "$OUT/results.tgz" -C /tmp logs
cat /tmp/b_bf16/timing.md /tmp/th_bf16/timing.md /tmp/rk4/*.md 2>/dev/null
ls -la "$OUT"
