#!/bin/bash
# Session 70, CPU (AMD EPYC, 2 cores): does u flag a stale plan better with the 453,800-step diffuser? session 55's
# uncertainty_signal.py runs (64 plans from the seed-0 60,000 file's states, executed open loop) repeated with it,
# and with the plan-stopped MSE ensemble for both diffusers (OLD: the 237,800-step file, see ../cpu/run.sh).
cd "$(git rev-parse --show-toplevel)"
A=jaxplan/assets/models/walker2d-medium-expert; O=docs/results/s70/walker2d-medium-expert/uncertainty_signal
OLD=${OLD:-.data/s70/dd_walker2d-medium-expert_237800.msgpack}
for spec in new:ensemble_nll:"0.01 0.02 0.05 0.1 0.2" new:ensemble_mse:"0.002 0.005 0.01 0.02 0.05" \
            new:ensemble_mse_plan_es500:"0.002 0.005 0.01 0.02 0.05" old:ensemble_mse_plan_es500:"0.002 0.005 0.01 0.02 0.05"; do
  IFS=: read -r which ens deltas <<< "$spec"; dd=$A/diffuser_dim32.msgpack; [ $which = old ] && dd=$OLD
  JAX_PLATFORMS=cpu python experiments/uncertainty_signal.py --env walker2d --dataset .data/walker2d-medium-expert.hdf5 \
    --diffuser $dd --ensemble $A/$ens.msgpack --deltas $deltas --out $O/${which}_$ens > $O/${which}_$ens.log 2>&1
  echo "$which $ens rc=$?"
done
