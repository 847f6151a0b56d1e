#!/bin/bash
# Device call: B=1 env latency with XLA's full while-loop unrolling, then experiments/timing.py
# (paper-size U-Net, random weights): EA and DD episodes, batched B=50/1000, DT's 100 steps.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
XLA_FLAGS="--xla_gpu_enable_while_loop_unrolling=WHILE_LOOP_UNROLLING_FULL_UNROLL" timeout 70 python3 experiments/bench_env.py --no-gym --batch 1 --steps 100 --ls-iterations 8 --out /tmp/envb --tag ls8_unroll 2>&1 | grep -v warp | tail -2; cp /tmp/envb/*.json "$OUT"/ 2>/dev/null; cat /tmp/envb/*.md
timeout ${TIMING_SECONDS:-470} python3 experiments/timing.py --delta 0.92061 --dd-episode-steps 300 --batched-steps 20 10 --out "$OUT" 2>&1 | grep -v warp > "$OUT/timing.log"
tail -3 "$OUT/timing.log"; cat "$OUT/timing.md"
