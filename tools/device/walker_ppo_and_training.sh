#!/bin/bash
# Device call: a time-boxed brax PPO run on walker2d (512 envs, ~80k env steps per update, so a
# few-minute budget still makes ~100 updates), snapshots back as one tarball; then the paper-size
# U-Net's training and sampling speed (bench_training, float32).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
PPO_SECONDS=${PPO_SECONDS:-400}; BENCH_SECONDS=${BENCH_SECONDS:-170}
timeout "$PPO_SECONDS" python3 experiments/train_behavior.py --env walker2d --preset gpu --steps 12000000 \
  --num-envs 512 --batch-size 256 --num-minibatches 16 --unroll-length 20 --num-updates-per-batch 4 \
  --num-evals 11 --num-eval-envs 32 --out /tmp/bh_walker2d > "$OUT/ppo_walker2d.log" 2>&1
echo "ppo rc=$?"; tail -c 600 "$OUT/ppo_walker2d.log"
tar czf "$OUT/bh_walker2d.tgz" -C /tmp bh_walker2d && ls -la "$OUT"
python3 -c 'import json; [print(e["step"], round(e["walltime_s"]), round(e["eval_return"]), round(e["eval_score"], 1)) for e in json.load(open("/tmp/bh_walker2d/log.json"))["evals"]]'
timeout "$BENCH_SECONDS" python3 experiments/bench_training.py --out "$OUT" --batches 32 256 --dtypes float32 \
  --sample-batches 1 100 --steps-per-call 20 --calls 3 2>&1 | grep -v warp > "$OUT/bench_training.log"; tail -5 "$OUT/bench_training.log"
cat "$OUT"/bench_training.md 2>/dev/null
