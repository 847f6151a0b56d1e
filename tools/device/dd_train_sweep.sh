#!/bin/bash
# One device call: a longer Decision Diffuser run (U-Net dim 32, the <16 MiB export) on a
# dataset carried in (no generation on the device), then the Figure 4 sweep (EA with the
# committed NLL ensemble; delta 0 is DD, 99 is Static) on it, all inside DEADLINE s.
# DATA: the hdf5 (default ../.data/hopper-medium-expert.hdf5, i.e. carried beside .snap);
# ENSEMBLE: the ensemble export; BATCH, DD_SECONDS (default: what is left minus SWEEP_SECONDS).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
START=$(date +%s); DEADLINE=${DEADLINE:-555}
left() { echo $(( DEADLINE - ($(date +%s) - START) )); }
DATA=${DATA:-../.data/hopper-medium-expert.hdf5}
ENSEMBLE=${ENSEMBLE:-../.data/ensemble_nll.msgpack}
SWEEP_SECONDS=${SWEEP_SECONDS:-200}
DD_SECONDS=${DD_SECONDS:-$(( $(left) - SWEEP_SECONDS - 60 ))}
echo "dd gets ${DD_SECONDS} s of training (batch ${BATCH:-32})"
timeout $((DD_SECONDS + 60)) python3 experiments/train_diffuser.py --dataset "$DATA" --env hopper --workdir /tmp/dd \
  --dim 32 --batch-size ${BATCH:-32} --max-seconds $DD_SECONDS --no-progress --export "$OUT/dd_hopper_me_dim32.msgpack" > /tmp/logs/train_dd.log 2>&1
echo "dd rc=$? at $(( $(date +%s) - START )) s"; grep -v warp /tmp/logs/train_dd.log | tail -3; tail -2 /tmp/dd/log.jsonl
cp /tmp/dd/log.jsonl "$OUT/dd_log.jsonl" 2>/dev/null
t=$(( $(left) - 5 )); echo "sweep gets $t s"
timeout $t python3 experiments/sweep_delta.py --env hopper --diffuser "$OUT/dd_hopper_me_dim32.msgpack" --ensemble "$ENSEMBLE" \
  --deltas ${DELTAS:-0 0.2 0.53566 1.2 99} --seeds ${SEEDS:-4} --episodes 1 --steps 1000 --out "$OUT" > /tmp/logs/sweep.log 2>&1
echo "sweep rc=$?"; grep -v warp /tmp/logs/sweep.log | tail -12
tar czf "$OUT/logs.tgz" -C /tmp logs; ls -la "$OUT"
