#!/bin/bash
# Device call: evaluate hopper medium-expert models: DD, EA-NLL, EA-MSE (thresholds calibrated to
# 90% saved NFE on seeds apart from the reported ones), Static; 50 episodes.
# DD/ENS_NLL/ENS_MSE default to the committed checkpoints (jaxplan/assets/models/hopper-medium-expert);
# with MODELS=dir (hopper_me_pipeline.sh) the files that train_hopper_me.sh exported there.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
A=jaxplan/assets/models/hopper-medium-expert
if [ -n "${MODELS:-}" ]; then DD=$MODELS/dd_hopper_me_dim32.msgpack; ENS_NLL=$MODELS/ens_hopper_me_nll.msgpack; ENS_MSE=$MODELS/ens_hopper_me_mse.msgpack; fi
DD=${DD:-$A/diffuser_dim32.msgpack}; ENS_NLL=${ENS_NLL:-$A/ensemble_nll.msgpack}; ENS_MSE=${ENS_MSE:-$A/ensemble_mse.msgpack}
timeout ${EVAL_SECONDS:-450} python3 experiments/evaluate.py --env hopper --diffuser $DD \
  $( [ -f $ENS_MSE ] && echo --ensemble-mse $ENS_MSE ) --ensemble-nll $ENS_NLL \
  --delta-mse auto --delta-nll auto --target-saved 0.9 --episodes 50 --methods ${METHODS:-dd ea_nll ea_mse static} \
  --dataset-name medium-expert --out "$OUT" 2>&1 | grep -v warp > "$OUT/evaluate.log"
tail -8 "$OUT/evaluate.log"
