#!/bin/bash
# One device call when only one is likely, most wanted first, each stage cut to what is left of
# DEADLINE seconds: timing.py (paper-size U-Net, random weights, unrolled line searches: B = 1000
# and 50 batched DD vs EA, a short DD episode, then EA's 1000-step episode again), env speed with
# unrolled line searches and a fixed count of Newton iterations at B = 1 and 8192 (session 7 timed
# both without the fixed count), bench_training (paper-size U-Net float32 and bfloat16 at batch
# 256 and 32, sampling B = 1 / 100, ensemble).
# $OUT gets 8 files at most: timing.py's 6 files, bench_env json, logs.tgz (logs + the rest).
set -u
export JAXPLAN_GIT_COMMIT=${JAXPLAN_GIT_COMMIT:-$(cat COMMIT 2>/dev/null)}  # tools/device/make_snapshot.sh wrote it
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-560}; source tools/device/clock.sh  # left, stage, the wheel preflight

# Session 7 timed ea_episode (9.70 s, H100) and the env at B = 1 / 8192: next call, the batched rows and DD's episode first.
stage ${TIMING_SECONDS:-300} python3 experiments/timing.py --unroll-ls --delta 0.92061 --parts ${TIMING_PARTS:-batched,dd_episode,ea_episode} \
  --batch 1000 50 --batched-steps 5 10 --dd-episode-steps 40 --out "$OUT" > /tmp/logs/timing.log 2>&1
echo "timing rc=$?"; grep -v warp /tmp/logs/timing.log | tail -2; cat "$OUT/timing.md"
stage ${ENV_SECONDS:-130} python3 experiments/bench_env.py --no-gym --batch ${ENV_BATCHES:-1 8192} --steps 100 --ls-iterations 8 --unroll-ls --fixed-newton ${FIXED_NEWTON:-8} --out /tmp/envb --tag ls8_unrolled_newton${FIXED_NEWTON:-8} > /tmp/logs/bench_env.log 2>&1
echo "env rc=$?"; cp /tmp/envb/*.json "$OUT"/; cat /tmp/envb/*.md
stage ${BENCH_SECONDS:-130} python3 experiments/bench_training.py --out /tmp/logs/bt --batches 256 32 --dtypes float32 bfloat16 --sample-batches 1 100 --steps-per-call 20 --calls 3 --parts diffusion,sampling,ensemble > /tmp/logs/bench_training.log 2>&1
echo "bench rc=$?"; cat /tmp/logs/bt/bench_training.md
tar czf "$OUT/logs.tgz" -C /tmp logs; ls -la "$OUT"
