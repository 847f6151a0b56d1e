#!/bin/bash
# One device call: train_hopper_me.sh then eval_hopper_me.sh on its exports, inside DEADLINE s.
set -u
OUT=${OUT:-/tmp/out}; start=$(date +%s)
bash tools/device/train_hopper_me.sh
left=$(( ${DEADLINE:-560} - ($(date +%s) - start) ))
echo "evaluation gets ${left} s"
MODELS="$OUT" EVAL_SECONDS=$left bash tools/device/eval_hopper_me.sh
