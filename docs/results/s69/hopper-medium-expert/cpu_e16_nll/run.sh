#!/bin/bash
# Session 69, CPU (AMD EPYC, 2 cores): hopper medium-expert EA-NLL near the knee of Table I's grid, 16 episodes
# per run, seeds 2 and 3 (neither is the grid's seed 0), through the committed 666,400-step diffuser and NLL ensemble.
# Usage: OUT=/tmp/s69/cpu bash run.sh   (from anywhere in the checkout)
cd "$(git rev-parse --show-toplevel)"
OUT=${OUT:-/tmp/s69/cpu}; mkdir -p "$OUT"
A=jaxplan/assets/models/hopper-medium-expert
for spec in 0.0075:2 0.01:3 0.005:3; do
  IFS=: read -r d sd <<< "$spec"; t0=$(date +%s)
  JAX_PLATFORMS=cpu python experiments/evaluate.py --env hopper --dataset-name medium-expert --diffuser $A/diffuser_dim32.msgpack \
    --ensemble-nll $A/ensemble_nll.msgpack --delta-nll "$d" --methods ea_nll --episodes 16 --seed "$sd" --no-progress \
    --out "$OUT/e16_666k_nll${d}_seed$sd" > "$OUT/e16_666k_nll${d}_seed$sd.log" 2>&1
  echo "$spec rc=$? $(( $(date +%s) - t0 )) s" >> "$OUT/done.txt"
done
