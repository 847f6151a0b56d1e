#!/bin/bash
# Issue 2, MuJoCo Warp (session 48), call A of two on one warm machine. warp-lang's warp.so (289 MB; 78 MB
# as xz) passes the 64-MiB tree: call A carries its first 40 MB (.wA: part_aa and warp's Python files) and
# stashes them in runs/warp/ (git-ignored, kept on a warm machine); call B (warp_b.sh) carries the rest.
# Meanwhile this call times the XLA env (session 7's best: unrolled line searches) at B = 8192 on this
# card, the baseline for call B's warp rows. Carry .whl and .wA; LEAN=1 slim_tree.sh on first.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" runs/warp
cp .wA/* runs/warp/ && echo "stashed: $(ls runs/warp | tr '\n' ' ')"
DEADLINE=${DEADLINE:-400}; source tools/device/clock.sh
for e in ${ENVS:-hopper walker2d}; do
  stage 200 python3 experiments/bench_env.py --no-gym --env $e --batch 8192 --steps 100 --unroll-ls \
    --out "$OUT" --tag jax_${e}_b8192 > /tmp/logs/jax_$e.log 2>&1
  echo "$e rc=$?"; tail -n 2 /tmp/logs/jax_$e.log | grep -v -i warp
done
cat "$OUT"/bench_env_jax_*.md 2>/dev/null
