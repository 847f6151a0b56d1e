#!/bin/bash
# One device call for issue 2: the batched hopper env at B = 1 and 8192 with unrolled line searches
# and a fixed Newton count (no data-dependent loop left in a step, experiments/step_loops.py), first
# with XLA's default flags, then with CUDA-graph command buffers that also capture while loops and
# conditionals (possible now that every loop's trip count is known), then, if time is left, the
# session-7 baseline (unrolled line searches, while-loop Newton) at B = 1 on the same card.
# Each stage is cut to what is left of DEADLINE seconds; bench_env.py writes after every row.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
START=$(date +%s); DEADLINE=${DEADLINE:-400}
python3 -c "import mujoco, mujoco.mjx, brax, gymnasium" > /tmp/logs/preflight.log 2>&1 || { echo "preflight failed:"; grep -v warp /tmp/logs/preflight.log | tail -3; exit 1; }
left() { local l=$(( DEADLINE - ($(date +%s) - START) )); [ "$l" -lt "$1" ] && echo "$l" || echo "$1"; }
stage() { local t; t=$(left "$1"); shift; if [ "$t" -le 10 ]; then echo "skipped (no time): $*"; return 1; fi; timeout "$t" "$@"; }
N=${FIXED_NEWTON:-8}
CMDBUF=${CMDBUF:---xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL}
common="experiments/bench_env.py --no-gym --steps 100 --ls-iterations 8 --unroll-ls --out $OUT"
stage 150 python3 $common --batch ${ENV_BATCHES:-1 8192} --fixed-newton $N --tag ls8_unrolled_newton${N} > /tmp/logs/env_default.log 2>&1
echo "default flags rc=$?"
XLA_FLAGS="$CMDBUF" stage 150 python3 $common --batch ${ENV_BATCHES:-1 8192} --fixed-newton $N --tag ls8_unrolled_newton${N}_cmdbuf > /tmp/logs/env_cmdbuf.log 2>&1
echo "command buffers ($CMDBUF) rc=$?"
stage 90 python3 $common --batch 1 --tag ls8_unrolled_baseline > /tmp/logs/env_baseline.log 2>&1
echo "baseline rc=$?"
for f in /tmp/logs/env_*.log; do echo "== $f"; grep -v -i warp "$f" | tail -4; done
tar czf "$OUT/logs.tgz" -C /tmp logs
cat "$OUT"/*.md
