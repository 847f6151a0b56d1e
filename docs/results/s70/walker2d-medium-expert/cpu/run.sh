#!/bin/bash
# Session 70, CPU (AMD EPYC, 2 cores): walker2d medium-expert's 453,800-step diffuser (session 70, H200; sha256
# 5d81f716...) through the committed ensembles, 16 episodes per run, seed 2 (not the grid's seed 0):
# EA-MSE through the plan-stopped 500-step ensemble (its 50-episode grid was cut on the GPU), and EA-NLL at
# the return condition 0.7 (session 56's departure) at a threshold that saves about 90% at 0.9 (PART=new);
# then EA-MSE at 0.01 through the 237,800-step diffuser on the same 16 episodes (PART=old; make its file with
# `git show f264a12:jaxplan/assets/models/walker2d-medium-expert/diffuser_dim32.msgpack > $OLD`).
# Usage: [PART=new|old|all] OUT=/tmp/s70/cpu bash run.sh   (from anywhere in the checkout; session 70 ran new, then old)
cd "$(git rev-parse --show-toplevel)"
OUT=${OUT:-/tmp/s70/cpu}; mkdir -p "$OUT"; PART=${PART:-all}
NEW=${NEW:-.data/s70/dd_walker2d-medium-expert_454k.msgpack}; OLD=${OLD:-.data/s70/dd_walker2d-medium-expert_237800.msgpack}
A=jaxplan/assets/models/walker2d-medium-expert
specs=(); [ "$PART" != old ] && specs+=(454k:mse:0.01:0.9 454k:nll:0.1:0.7 454k:mse:0.02:0.9); [ "$PART" != new ] && specs+=(237k:mse:0.01:0.9)
for spec in "${specs[@]}"; do
  IFS=: read -r which h d tr <<< "$spec"; t0=$(date +%s); n=e16_${which}_${h}${d}_target${tr}_seed2
  dd=$NEW; [ $which = 237k ] && dd=$OLD
  ens=$A/ensemble_nll.msgpack; [ $h = mse ] && ens=$A/ensemble_mse_plan_es500.msgpack
  JAX_PLATFORMS=cpu python experiments/evaluate.py --env walker2d --dataset-name medium-expert --diffuser "$dd" \
    --ensemble-$h $ens --delta-$h "$d" --methods ea_$h --episodes 16 --seed 2 --target-return $tr --no-progress \
    --out "$OUT/$n" > "$OUT/$n.log" 2>&1
  echo "$spec rc=$? $(( $(date +%s) - t0 )) s" >> "$OUT/done.txt"
done
