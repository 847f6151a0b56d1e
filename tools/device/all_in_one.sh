#!/bin/bash
# One device call when only one is likely: env speed with unrolled line searches, timing.py
# (paper-size U-Net, random weights; DD's episode shortened), then bench_training (paper-size
# U-Net float32 at batch 32/256, sampling B=1/100, ensemble; bfloat16 at batch 256).
# $OUT gets 8 files at most: bench_env json, timing.py's 6 files, logs.tgz (logs + bench_training).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
timeout ${ENV_SECONDS:-75} python3 experiments/bench_env.py --no-gym --batch 1 8192 --steps 100 --ls-iterations 8 --unroll-ls --out /tmp/envb --tag ls8_unrolled > /tmp/logs/bench_env.log 2>&1; cp /tmp/envb/*.json "$OUT"/; cat /tmp/envb/*.md
timeout ${TIMING_SECONDS:-300} python3 experiments/timing.py --unroll-ls --delta 0.92061 --dd-episode-steps 100 --batched-steps 10 5 --out "$OUT" > /tmp/logs/timing.log 2>&1
echo "timing rc=$?"; grep -v warp /tmp/logs/timing.log | tail -2; cat "$OUT/timing.md"
timeout ${BENCH_SECONDS:-150} python3 experiments/bench_training.py --out /tmp/logs/bt --batches 32 256 --dtypes float32 --sample-batches 1 100 --steps-per-call 20 --calls 3 --parts diffusion,sampling,ensemble > /tmp/logs/bench_training.log 2>&1
echo "bench rc=$?"; cat /tmp/logs/bt/bench_training.md
timeout ${BF16_SECONDS:-50} python3 experiments/bench_training.py --out /tmp/logs/bt16 --batches 256 --dtypes bfloat16 --steps-per-call 20 --calls 3 --parts diffusion > /tmp/logs/bench_training_bf16.log 2>&1
echo "bf16 rc=$?"; cat /tmp/logs/bt16/bench_training.md
tar czf "$OUT/logs.tgz" -C /tmp logs; ls -la "$OUT"
