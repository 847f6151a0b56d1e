#!/bin/bash
# Device call: B=1 env latency with XLA's full while-loop unrolling, DD/ensemble training and
# plan-sampling speed (bench_training), planner wall-clock at B=50 and 1000 (bench_planners).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
XLA_FLAGS="--xla_gpu_enable_while_loop_unrolling=WHILE_LOOP_UNROLLING_FULL_UNROLL" timeout 70 python3 experiments/bench_env.py --no-gym --batch 1 --steps 100 --ls-iterations 8 --out "$OUT" --tag ls8_unroll 2>&1 | grep -v warp | tail -2
timeout 300 python3 experiments/bench_training.py --out "$OUT" --batches 64 --sample-batches 1 50 --steps-per-call 50 --calls 3 2>&1 | grep -v warp > "$OUT/bench_training.log"; tail -5 "$OUT/bench_training.log"
timeout 170 python3 experiments/bench_planners.py --batch 50 1000 --dd-steps 3 2 --ea-steps 100 20 --delta 0.92061 --out "$OUT" 2>&1 | grep -v warp | tail -4
cat "$OUT"/bench_env_ls8_unroll.md "$OUT"/bench_training.md "$OUT"/bench_planners.md 2>/dev/null
