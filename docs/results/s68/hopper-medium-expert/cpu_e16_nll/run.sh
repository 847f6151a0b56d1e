#!/bin/bash
# Session 68, CPU (AMD EPYC, 2 cores): hopper medium-expert EA below Table I's grid, 16 episodes of seed 2,
# through the committed ensembles. It ran as two batches (the first four specs, then the last four);
# the exports are git-ignored files in .data/s68/ (586k: the committed diffuser, 7edd71ce...; 666k: 9fff9af4...).
# Usage: OUT=/tmp/s68/cpu bash run.sh   (from anywhere in the checkout)
cd "$(git rev-parse --show-toplevel)"
OUT=${OUT:-/tmp/s68/cpu}; mkdir -p "$OUT"
A=jaxplan/assets/models/hopper-medium-expert
for spec in 666k:nll:0.01 586k:nll:0.01 666k:nll:0.005 586k:nll:0.005 \
            586k:nll:0.0025 586k:nll:0.0075 666k:nll:0.0025 586k:mse:0.0025; do
  IFS=: read -r n h d <<< "$spec"
  case $h in
    nll) ens=(--ensemble-nll $A/ensemble_nll.msgpack --delta-nll "$d") ;;
    mse) ens=(--ensemble-mse $A/ensemble_mse_plan_es.msgpack --delta-mse "$d") ;;
  esac
  t0=$(date +%s)
  python experiments/evaluate.py --env hopper --dataset-name medium-expert --diffuser .data/s68/dd_hopper-medium-expert_1m_$n.msgpack \
    "${ens[@]}" --methods ea_$h --episodes 16 --seed 2 --no-progress --out "$OUT/e16_${n}_$h$d" > "$OUT/e16_${n}_$h$d.log" 2>&1
  echo "$spec rc=$? $(( $(date +%s) - t0 )) s" >> "$OUT/done.txt"
done
