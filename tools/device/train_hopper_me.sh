#!/bin/bash
# Device call P1: hopper medium-expert from the committed behaviour policies, then a time-boxed
# Decision Diffuser (U-Net dim 32, the <16 MiB export) and MSE/NLL ensembles, exported to $OUT.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"; D=/tmp/data; mkdir -p $D
STEPS=${STEPS:-100000}; DD_SECONDS=${DD_SECONDS:-200}; ENS_SECONDS=${ENS_SECONDS:-20}
t0=$(date +%s)
timeout 150 python3 experiments/make_datasets.py --env hopper --dataset medium-expert --steps $STEPS --out $D/hopper-medium-expert.hdf5 2>&1 | grep -v warp | tail -3
echo "datasets done at $(( $(date +%s) - t0 )) s"
timeout $((DD_SECONDS + 90)) python3 experiments/train_diffuser.py --dataset $D/hopper-medium-expert.hdf5 --env hopper --workdir /tmp/dd --dim 32 --max-seconds $DD_SECONDS --no-progress --export "$OUT/dd_hopper_me_dim32.msgpack" > "$OUT/train_dd.log" 2>&1
echo "dd rc=$? at $(( $(date +%s) - t0 )) s"; grep -v warp "$OUT/train_dd.log" | tail -4; tail -3 /tmp/dd/log.jsonl 2>/dev/null
for head in ${HEADS:-mse nll}; do
  timeout $((ENS_SECONDS + 60)) python3 experiments/train_ensemble.py --dataset $D/hopper-medium-expert.hdf5 --env hopper --workdir /tmp/ens_$head --head $head --max-seconds $ENS_SECONDS --no-progress --export "$OUT/ens_hopper_me_$head.msgpack" > "$OUT/train_ens_$head.log" 2>&1
  echo "ens $head rc=$? at $(( $(date +%s) - t0 )) s"; tail -2 /tmp/ens_$head/log.jsonl 2>/dev/null
done
cp /tmp/dd/log.jsonl "$OUT/dd_log.jsonl" 2>/dev/null; ls -la "$OUT"
echo "P1 done at $(( $(date +%s) - t0 )) s"
