#!/bin/bash
# One device call for issue 5's 1-s goal: EA's 1000-step hopper episode on the host's MuJoCo C with the
# decision on the host CPU and only plans on the GPU (timing.py --parts ea_split; random weights, the
# paper-size U-Net, EA delta 0.92061, --conv-impl auto). Session 44 (H100): 2.24 s, 12 plans of 45.6 ms
# and planless steps of 1.64 ms median, of which the pieces (bench_host_step.py) explain 0.52 ms.
# Each run records the policy call's share of every step (median_act_seconds), which tells the decision
# from the env step. Variants, most telling first:
#   1. default XLA flags (session 44's setting, now with the NumPy-returning actor);
#   2. CUDA-graph command buffers capturing loops and conditionals (one graph per 100-step plan);
#   3. as 2 with the U-Net on bfloat16 operands (--sample-dtype bfloat16);
#   4. bench_host_step.py, now with split_decide_cold: the decision after a cache flush (on the 2-core CPU
#      2.7x the warm one: is that the 1.1 ms?);
#   5. EA and DD batched at B = 50 (MJX, unrolled line searches), the ratio session 44's call could not reach.
# Carry .whl and .data/random_obs_hopper.npy; `bash tools/device/slim_tree.sh on` first.
# $OUT: episode_timing_{default,cmdbuf,cmdbuf_bf16}.json, bench_host_step.json, batched_timing_b50.json, logs.tgz.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-560}; source tools/device/clock.sh  # left, stage, the wheel preflight
CMDBUF=${CMDBUF:---xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL}
RO=.data/random_obs_hopper.npy
common="experiments/timing.py --delta ${DELTA:-0.92061} --chunk 20 --random-obs $RO --conv-impl auto ${EXTRA:-}"  # EXTRA: e.g. a tiny CPU dry run
run() {  # name cap flags... : one timing.py run into /tmp/ep_<name>, its rows to $OUT
  local name=$1 cap=$2; shift 2
  stage "$cap" python3 $common "$@" --out /tmp/ep_$name > /tmp/logs/ep_$name.log 2>&1
  echo "$name rc=$? at $(( $(date +%s) - START )) s"
  cp /tmp/ep_$name/episode_timing.json "$OUT/episode_timing_$name.json" 2>/dev/null
  cp /tmp/ep_$name/batched_timing.json "$OUT/batched_timing_$name.json" 2>/dev/null
  grep "^|" /tmp/ep_$name/timing.md 2>/dev/null
}
run default 90 --parts ea_split
XLA_FLAGS="$CMDBUF" run cmdbuf 90 --parts ea_split
XLA_FLAGS="$CMDBUF" run cmdbuf_bf16 90 --parts ea_split --sample-dtype bfloat16
stage 100 python3 experiments/bench_host_step.py --random-obs $RO --conv-impl auto ${EXTRA_BENCH:-} --out /tmp/ep_bhs > /tmp/logs/ep_bhs.log 2>&1
echo "bench_host_step rc=$? at $(( $(date +%s) - START )) s"; cp /tmp/ep_bhs/bench_host_step.json "$OUT/" 2>/dev/null; grep "^|" /tmp/ep_bhs/bench_host_step.md 2>/dev/null
run b50 280 --unroll-ls --parts batched --batch 50 --batched-steps 10 --timed-runs 2
rm -f "$OUT"/batched_timing_{default,cmdbuf,cmdbuf_bf16}.json "$OUT"/episode_timing_b50.json
for n in default cmdbuf cmdbuf_bf16 bhs b50; do cp -r /tmp/ep_$n /tmp/logs/ 2>/dev/null; done
tar czf "$OUT/logs.tgz" -C /tmp logs
ls -la "$OUT"
