#!/bin/bash
# One device call for issue 2 after session 20: does MJX's RK4 loop rolled (LocomotionConfig.rk4_unroll=1,
# the CPU default since session 20: 26-35% faster compiles and 7-53% faster steps on the 2-core CPU) also pay
# on the GPU, where the default stays MJX's unroll of 3? Hopper, unrolled line searches (session 7's best:
# 394,293 env-steps/s at B = 8192, 134 at B = 1), B = 8192 first (the 1M goal), then B = 1.
# Carry .whl; run `bash tools/device/slim_tree.sh on` first. $OUT gets bench_env_rk4_b{8192,1}.{json,md}, logs.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
DEADLINE=${DEADLINE:-420}; source tools/device/clock.sh  # left, stage, the wheel preflight
for b in 8192 1; do
  stage 240 python3 experiments/bench_env.py --no-gym --env hopper --batch $b --steps 100 --ls-iterations 8 --unroll-ls \
    --rk4-unroll 3 1 --out "$OUT" --tag rk4_b$b > /tmp/logs/rk4_b$b.log 2>&1
  echo "B=$b rc=$?"
done
tail -n 3 /tmp/logs/rk4_b*.log | grep -v -i warp
cat "$OUT"/bench_env_rk4_b*.md 2>/dev/null
