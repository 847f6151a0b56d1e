#!/bin/bash
cd /work/main
E=jaxplan/assets/models/hopper-medium-expert/ensemble_nll.msgpack
for spec in 666k:0.01 586k:0.01 666k:0.005 586k:0.005; do
  n=${spec%%:*}; d=${spec#*:}
  t0=$(date +%s)
  python experiments/evaluate.py --env hopper --dataset-name medium-expert --diffuser .data/s68/dd_hopper-medium-expert_1m_$n.msgpack \
    --ensemble-nll $E --delta-nll $d --methods ea_nll --episodes 16 --seed 2 --no-progress --out /tmp/s68/cpu/e16_${n}_nll$d > /tmp/s68/cpu/e16_${n}_nll$d.log 2>&1
  echo "$spec rc=$? $(( $(date +%s) - t0 )) s" >> /tmp/s68/cpu/done.txt
done
