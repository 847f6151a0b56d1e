#!/bin/bash
# One device call for issue 4's speed rows: experiments/bench_training.py with the paper-size U-Net
# (diffusion training at batch 32 and 256, float32 and bfloat16 with the loss of each, the ensemble,
# plan-sampling latency at B = 1 and 100 against the FLOP floor), then the sampling rows again under
# CUDA-graph command buffers that also capture loops (the K-step sampler is one lax.scan, so the
# whole plan can become one graph launch: what issue 5's B = 1 plan latency needs).
# $OUT gets bench_training.json / .md, bench_training_cmdbuf.json / .md and logs.tgz.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-400}; source tools/device/clock.sh  # left, stage, the wheel preflight
CMDBUF=${CMDBUF:---xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL}
stage ${MAIN_SECONDS:-300} python3 experiments/bench_training.py --out /tmp/bt --batches 32 256 --dtypes float32 bfloat16 \
  --sample-batches 1 100 --steps-per-call 20 --calls 3 > /tmp/logs/bench_training.log 2>&1
echo "bench_training rc=$?"
XLA_FLAGS="$CMDBUF" stage 200 python3 experiments/bench_training.py --out /tmp/bt_cmdbuf --parts sampling \
  --dtypes float32 bfloat16 --sample-batches 1 100 > /tmp/logs/bench_training_cmdbuf.log 2>&1
echo "bench_training (XLA_FLAGS=$CMDBUF) rc=$?"
cp /tmp/bt/bench_training.json /tmp/bt/bench_training.md "$OUT"/ 2>/dev/null
cp /tmp/bt_cmdbuf/bench_training.json "$OUT"/bench_training_cmdbuf.json 2>/dev/null
cp /tmp/bt_cmdbuf/bench_training.md "$OUT"/bench_training_cmdbuf.md 2>/dev/null
tar czf "$OUT/logs.tgz" -C /tmp logs
cat /tmp/bt/bench_training.md; echo "== with $CMDBUF"; cat /tmp/bt_cmdbuf/bench_training.md 2>/dev/null
