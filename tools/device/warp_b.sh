#!/bin/bash
# Issue 2, MuJoCo Warp (session 48), call B: rebuild warp-lang from call A's stash (runs/warp) and .wB, check
# jaxplan's impl="warp" env against Gymnasium v4 (MuJoCo C) on this GPU, then time it (bench_env.py --impl warp).
# Carry .whl and .wB, on the machine call A left warm.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-540}; START=$(date +%s)
[ -f runs/warp/part_aa ] || { echo "no stash: call A did not run on this machine"; exit 3; }
cat runs/warp/part_aa .wB/part_ab > /tmp/warp.so.xz
[ "$(sha256sum /tmp/warp.so.xz | cut -c1-64)" = "$(cat .wB/warp.so.xz.sha256)" ] || { echo "warp.so.xz: sha256 differs"; exit 4; }
tar -xJf runs/warp/warp_py.tar.xz -C /tmp/site && xz -d -c -T0 /tmp/warp.so.xz > /tmp/site/warp/bin/warp.so || exit 5
echo "warp rebuilt in $(( $(date +%s) - START )) s"
source tools/device/clock.sh
python3 -c "import warp; warp.init(); print('warp', warp.__version__, warp.get_cuda_devices())" 2>&1 | tail -2
for e in hopper walker2d; do
  stage 150 python3 tools/device/warp_parity.py $e 64 300 "$OUT/warp_parity_$e.json" > /tmp/logs/parity_$e.log 2>&1
  echo "parity $e rc=$?"; grep '^{' /tmp/logs/parity_$e.log || tail -n 3 /tmp/logs/parity_$e.log
done
stage 240 python3 experiments/bench_env.py --no-gym --impl warp --env hopper --batch 8192 1 1024 --steps 100 \
  --out "$OUT" --tag warp_hopper > /tmp/logs/warp_hopper.log 2>&1; echo "bench hopper rc=$?"
stage 120 python3 experiments/bench_env.py --no-gym --impl warp --env walker2d --batch 8192 --steps 100 \
  --out "$OUT" --tag warp_walker2d > /tmp/logs/warp_walker2d.log 2>&1; echo "bench walker2d rc=$?"
tail -n 4 /tmp/logs/warp_hopper.log | grep -v '^|'
cp /tmp/logs/*.log "$OUT"/ 2>/dev/null; (cd "$OUT" && tar -czf logs.tar.gz *.log && rm -f *.log)
cat "$OUT"/bench_env_warp_*.md 2>/dev/null
