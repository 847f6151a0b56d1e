#!/bin/bash
# Device call: env latency/throughput with the line searches unrolled (jaxplan/envs/unrolled_solver.py),
# then experiments/timing.py (paper-size U-Net, random weights) on that env: EA and DD episodes,
# batched B=50/1000, DT's 100 steps.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
timeout 100 python3 experiments/bench_env.py --no-gym --batch 1 1024 8192 --steps 100 --ls-iterations 8 --unroll-ls --out /tmp/envb --tag ls8_unrolled 2>&1 | grep -v warp | tail -1; cp /tmp/envb/*.json "$OUT"/ 2>/dev/null; cat /tmp/envb/*.md
timeout ${TIMING_SECONDS:-450} python3 experiments/timing.py --unroll-ls --delta 0.92061 --dd-episode-steps 300 --batched-steps 20 10 --out "$OUT" 2>&1 | grep -v warp > "$OUT/timing.log"
tail -3 "$OUT/timing.log"; cat "$OUT/timing.md"
