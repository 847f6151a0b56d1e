#!/bin/bash
# Device call: MJX env latency with the line-search cap (and CUDA-graph command buffers),
# then a time-boxed brax PPO run on hopper whose snapshots come back as one tarball.
# Run from the repo root after the wheel-install prefix (../shared/device/README.md).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
PPO_ENV=${PPO_ENV:-hopper}; PPO_SECONDS=${PPO_SECONDS:-240}
python3 -c 'import jax; print(jax.__version__, jax.devices())' 2>&1 | tee "$OUT/versions.txt"
timeout 150 python3 experiments/bench_env.py --no-gym --batch 1 1024 8192 --steps 100 --ls-iterations 8 --out "$OUT" --tag ls8 2>&1 | grep -v warp | tail -5
XLA_FLAGS="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL" timeout 80 python3 experiments/bench_env.py --no-gym --batch 1 --steps 100 --ls-iterations 8 --out "$OUT" --tag ls8_cmdbuf 2>&1 | grep -v warp | tail -3
timeout "$PPO_SECONDS" python3 experiments/train_behavior.py --env "$PPO_ENV" --steps 40000000 --num-evals 20 --out /tmp/bh_$PPO_ENV > "$OUT/ppo_$PPO_ENV.log" 2>&1
echo "ppo rc=$?"; tail -c 1500 "$OUT/ppo_$PPO_ENV.log"
tar czf "$OUT/bh_$PPO_ENV.tgz" -C /tmp "bh_$PPO_ENV" && ls -la "$OUT"
cat "$OUT"/bench_env_*.md
