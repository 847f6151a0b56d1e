#!/bin/bash
# One device call for issues 5 and 2 that needs no dataset (sessions 21-23), most telling first:
#   0. issue 5: one plan at B = 1 and one U-Net forward at 2, 200 and 2000 rows, paper-size U-Net,
#      float32 and bfloat16, the convolutions as XLA's (cuDNN) against one GEMM each (jaxplan/nets/conv.py,
#      session 23): session 13's B = 1 plan was 88.6 ms, 45x its FLOP floor, whatever the dtype;
#   1. issue 5: EA's 1000-step host-env episode, float32 sampling, split (jaxplan.planners.split: the
#      decision and ensemble on the host CPU, only plans on the GPU) against one jitted step per env
#      step (session 13: 4.18 s, 12 plans, 3.0 ms per planless step); then the split episode with
#      stage 0's fastest 2-row forward (dtype and convolutions);
#   2. issue 5: bench_host_step.py, what one planless step costs piece by piece (never run on a GPU);
#   3. issue 5: batched EA and DD at B = 1000 with stage 0's fastest 2000-row forward (MJX, unrolled line
#      searches): does it bring EA/DD under 1.5 (1 - saved) + 0.02 (float32 with cuDNN: 0.905)?
#      Each rollout is timed twice after run.compile: what the first execution costs (session 33's open question).
#   4. issue 2: bench_env hopper B = 8192 with MJX's RK4 unroll of 3 against the rolled loop (1).
# Carry .whl and .data/random_obs_hopper.npy; `bash tools/device/slim_tree.sh on` first.
# $OUT: bench_training_conv.json, episode_timing_split{,_fastest}.json, bench_host_step.json, batched_timing_fastest.json,
# bench_env_rk4_b8192.json, results.tgz (markdown of all in results.tgz).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-560}; source tools/device/clock.sh  # left, stage, the wheel preflight
RO="--random-obs .data/random_obs_hopper.npy"
common="experiments/timing.py --delta ${DELTA:-0.92061} --chunk 20 $RO"
stage 150 python3 experiments/bench_training.py --parts sampling,forward --sample-batches 1 --forward-rows 2 200 2000 \
  --conv-impls xla matmul --out /tmp/bt_conv > /tmp/logs/bench_conv.log 2>&1; echo "bench_conv rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/bt_conv/bench_training.json "$OUT/bench_training_conv.json" 2>/dev/null
# fastest ROWS: the timing.py flags (--sample-dtype D --conv-impl I) of the fastest U-Net forward at ROWS rows
# in stage 0's results (float32 with XLA's convolutions if that row is missing).
fastest() { python3 -c "
import json, sys
try: rows = [v for k, v in json.load(open('/tmp/bt_conv/bench_training.json'))['forward'].items() if k.split('_')[0] == 'r$1']
except Exception: rows = []
v = min(rows, key=lambda v: v['latency_s']) if rows else {}
print('--sample-dtype', v.get('dtype', 'float32'), '--conv-impl', v.get('conv_impl', 'xla'))"; }
echo "fastest at 2 rows: $(fastest 2); at 2000 rows: $(fastest 2000)"
stage 100 python3 $common --parts ea_split,ea_host --out /tmp/th_split > /tmp/logs/host_split.log 2>&1
echo "host_split rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/th_split/episode_timing.json "$OUT/episode_timing_split.json" 2>/dev/null
stage 60 python3 $common --parts ea_split $(fastest 2) --out /tmp/th_split_mm > /tmp/logs/host_split_mm.log 2>&1
echo "host_split_fastest rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/th_split_mm/episode_timing.json "$OUT/episode_timing_split_fastest.json" 2>/dev/null
stage 100 python3 experiments/bench_host_step.py $RO --out /tmp/bhs > /tmp/logs/bench_host_step.log 2>&1
echo "bench_host_step rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/bhs/bench_host_step.json "$OUT/" 2>/dev/null
stage 210 python3 $common --unroll-ls $(fastest 2000) --parts batched --batch 1000 --batched-steps 5 --timed-runs 2 \
  --out /tmp/b_bf16 > /tmp/logs/batched_bf16.log 2>&1; echo "batched_fastest rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/b_bf16/batched_timing.json "$OUT/batched_timing_fastest.json" 2>/dev/null
stage 150 python3 experiments/bench_env.py --no-gym --env hopper --batch 8192 --steps 100 --ls-iterations 8 --unroll-ls \
  --rk4-unroll 3 1 --out /tmp/rk4 --tag rk4_b8192 > /tmp/logs/rk4_b8192.log 2>&1; echo "rk4 rc=$? at $(( $(date +%s) - START )) s"
cp /tmp/rk4/bench_env_rk4_b8192.json "$OUT/" 2>/dev/null
cp -r /tmp/bt_conv /tmp/th_split /tmp/th_split_mm /tmp/bhs /tmp/b_bf16 /tmp/rk4 /tmp/logs/ 2>/dev/null
tar czf "$OUT/results.tgz" -C /tmp logs
cat /tmp/bt_conv/bench_training.md /tmp/th_split/timing.md /tmp/th_split_mm/timing.md /tmp/bhs/bench_host_step.md /tmp/b_bf16/timing.md /tmp/rk4/*.md 2>/dev/null
ls -la "$OUT"
