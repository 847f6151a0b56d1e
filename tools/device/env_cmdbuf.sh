#!/bin/bash
# One device call for issue 2: the batched hopper env at B = 1 and 8192 with unrolled line searches
# and a fixed Newton count (no data-dependent loop left in a step, experiments/step_loops.py), first
# with XLA's default flags, then with CUDA-graph command buffers that also capture while loops and
# conditionals (possible now that every loop's trip count is known), then EA's 1000-step episode
# under the faster flags, then, if time is left, the session-7 baseline (unrolled line searches, while-loop Newton) at B = 1 on the same card.
# $OUT gets the bench_env JSONs, episode_timing.json, timing_meta.json and logs.tgz (all the rest).
# Each stage is cut to what is left of DEADLINE seconds; bench_env.py writes after every row.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-400}; source tools/device/clock.sh  # left, stage, the wheel preflight
N=${FIXED_NEWTON:-8}
CMDBUF=${CMDBUF:---xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL}
common="experiments/bench_env.py --no-gym --steps 100 --ls-iterations 8 --unroll-ls --out /tmp/envb"
stage 150 python3 $common --batch ${ENV_BATCHES:-1 8192} --fixed-newton $N --tag ls8_unrolled_newton${N} > /tmp/logs/env_default.log 2>&1
echo "default flags rc=$?"
XLA_FLAGS="$CMDBUF" stage 150 python3 $common --batch ${ENV_BATCHES:-1 8192} --fixed-newton $N --tag ls8_unrolled_newton${N}_cmdbuf > /tmp/logs/env_cmdbuf.log 2>&1
echo "command buffers ($CMDBUF) rc=$?"
# EA's 1000-step episode (paper-size U-Net, random weights, timed as one call) with this env, under
# whichever flags gave the faster B = 1 step above.
FLAGS=$(python3 - "$OUT" "$CMDBUF" <<'PY'
import json, sys, glob
best = {}
for f in glob.glob("/tmp/envb/bench_env_*.json"):
    for r in json.load(open(f)):
        if r["B"] == 1:
            best[r["xla_flags"]] = r["steps_per_s"]
print(max(best, key=best.get) if best else "")
PY
)
echo "EA episode with XLA_FLAGS='$FLAGS'"
XLA_FLAGS="$FLAGS" stage ${TIMING_SECONDS:-130} python3 experiments/timing.py --unroll-ls --fixed-newton $N --delta 0.92061 --parts ea_episode \
  --episode-timing whole --out /tmp/tim > /tmp/logs/timing.log 2>&1
echo "timing rc=$?"
if [ "$(left 100)" -gt 90 ]; then stage 90 python3 $common --batch 1 --tag ls8_unrolled_baseline > /tmp/logs/env_baseline.log 2>&1; echo "baseline rc=$?"; fi
for f in /tmp/logs/env_*.log /tmp/logs/timing.log; do echo "== $f"; grep -v -i warp "$f" | tail -4; done
cp /tmp/envb/*.json /tmp/tim/episode_timing.json /tmp/tim/timing_meta.json "$OUT"/ 2>/dev/null; cp -r /tmp/envb /tmp/tim /tmp/logs/ 2>/dev/null
tar czf "$OUT/logs.tgz" -C /tmp logs
cat /tmp/envb/*.md /tmp/tim/timing.md 2>/dev/null
