#!/bin/bash
# Session 68, CPU (AMD EPYC, 2 cores): hopper medium-expert EA below the grid's smallest thresholds, 16 episodes of seed 2.
cd /work/main
A=jaxplan/assets/models/hopper-medium-expert
for spec in 586k:nll:0.0025 586k:nll:0.0075 666k:nll:0.0025 586k:mse:0.0025; do
  IFS=: read -r n h d <<< "$spec"
  if [ $h = nll ]; then ens=(--ensemble-nll $A/ensemble_nll.msgpack --delta-nll $d); else ens=(--ensemble-mse $A/ensemble_mse_plan_es.msgpack --delta-mse $d); fi
  t0=$(date +%s)
  python experiments/evaluate.py --env hopper --dataset-name medium-expert --diffuser .data/s68/dd_hopper-medium-expert_1m_$n.msgpack \
    "${ens[@]}" --methods ea_$h --episodes 16 --seed 2 --no-progress --out /tmp/s68/cpu/e16_${n}_$h$d > /tmp/s68/cpu/e16_${n}_$h$d.log 2>&1
  echo "$spec rc=$? $(( $(date +%s) - t0 )) s" >> /tmp/s68/cpu/done2.txt
done
