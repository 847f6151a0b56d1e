#!/bin/bash
# One device call: a longer Decision Diffuser run (U-Net dim 32, the <16 MiB export) on a
# dataset carried in (no generation on the device), then evaluate.py on it (EA-NLL with the
# committed NLL ensemble at DELTA (default 'select': chosen by return on validation seeds), DD, Static,
# EA at the calibrated threshold, EA-MSE if ENSEMBLES trained ens_hopper_mse; evaluate.json is rewritten after every method, so
# a cut run keeps what it measured), then, with what is left, the Figure 4 sweep; inside DEADLINE s.
# DATA: the hdf5 (default ../.data/hopper-medium-expert.hdf5, i.e. carried beside .snap); a new checkout
# has none: `bash tools/device/prepare.sh` makes it on the CPU (or run `python experiments/make_datasets.py
# --env hopper --dataset medium-expert --steps 30000 --out .data/hopper-medium-expert.hdf5`), carry it
# and pass DATA=.data/hopper-medium-expert.hdf5;
# ENSEMBLE: the ensemble export (default: the committed NLL ensemble); BATCH, DD_SECONDS (default: what is left minus EVAL_SECONDS and 40 s),
# GRAD_ACCUM (default 2, the reference's); EVAL_SECONDS=0 trains only (no evaluation or sweep here).
# INIT_FROM: the diffuser export the run starts from (default: the committed dim-32 one, so every call's
# training adds to the last; INIT_FROM=none starts from scratch).
# ENSEMBLES: "env:head:hdf5 ..." trained one after another (ENS_SECONDS each) in a background job
# beside the diffuser, on the same GPU (memory split by XLA_PYTHON_CLIENT_MEM_FRACTION); each is
# exported as $OUT/ens_<env>_<head>.msgpack. The sweep's files and all logs come back in logs.tgz.
set -u
export JAXPLAN_GIT_COMMIT=${JAXPLAN_GIT_COMMIT:-$(cat COMMIT 2>/dev/null)}  # tools/device/make_snapshot.sh wrote it
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-555}; source tools/device/clock.sh  # left, stage, the wheel preflight
DATA=${DATA:-../.data/hopper-medium-expert.hdf5}
[ -f "$DATA" ] || { echo "no dataset at $DATA (see the header)"; exit 1; }
ENSEMBLE=${ENSEMBLE:-jaxplan/assets/models/hopper-medium-expert/ensemble_nll.msgpack}
[ -f "$ENSEMBLE" ] || { echo "no ensemble at $ENSEMBLE"; exit 1; }
EVAL_SECONDS=${EVAL_SECONDS:-300}
DD_SECONDS=${DD_SECONDS:-$(( $(left) - EVAL_SECONDS - 40 ))}
INIT_FROM=${INIT_FROM:-jaxplan/assets/models/hopper-medium-expert/diffuser_dim32.msgpack}
INIT=(); [ "$INIT_FROM" != none ] && INIT=(--init-from "$INIT_FROM")
echo "dd gets ${DD_SECONDS} s of training (batch ${BATCH:-32}, from ${INIT_FROM})"
(
  for spec in ${ENSEMBLES:-}; do
    IFS=: read -r e h d <<< "$spec"; n=ens_${e}_${h}
    XLA_PYTHON_CLIENT_MEM_FRACTION=0.2 timeout $(( ${ENS_SECONDS:-20} + 90 )) python3 experiments/train_ensemble.py --dataset "$d" --env "$e" \
      --head "$h" --max-seconds ${ENS_SECONDS:-20} --workdir /tmp/$n --no-progress --export "$OUT/$n.msgpack" > /tmp/logs/$n.log 2>&1
    echo "$n rc=$? at $(( $(date +%s) - START )) s"; grep -v warp /tmp/logs/$n.log | tail -2; cp /tmp/$n/log.jsonl /tmp/logs/$n.jsonl 2>/dev/null
  done
) &
ENS_PID=$!
XLA_PYTHON_CLIENT_MEM_FRACTION=${DD_MEM_FRACTION:-0.5} timeout $((DD_SECONDS + 60)) python3 experiments/train_diffuser.py --dataset "$DATA" --env hopper --workdir /tmp/dd \
  --dim 32 --batch-size ${BATCH:-32} --grad-accum ${GRAD_ACCUM:-2} --max-seconds $DD_SECONDS "${INIT[@]}" --no-progress --export "$OUT/dd_hopper_me_dim32.msgpack" > /tmp/logs/train_dd.log 2>&1
echo "dd rc=$? at $(( $(date +%s) - START )) s"; grep -v warp /tmp/logs/train_dd.log | tail -3; tail -2 /tmp/dd/log.jsonl
cp /tmp/dd/log.jsonl /tmp/logs/dd_log.jsonl 2>/dev/null
wait $ENS_PID
if [ "$EVAL_SECONDS" -eq 0 ]; then  # training only: the models come back and are evaluated elsewhere
  tar czf "$OUT/logs.tgz" -C /tmp logs; ls -la "$OUT"; exit 0
fi
t=$(( $(left) - 5 )); echo "evaluate gets $t s"
MSE=(); [ -f "$OUT/ens_hopper_mse.msgpack" ] && MSE=(--ensemble-mse "$OUT/ens_hopper_mse.msgpack")
timeout $t python3 experiments/evaluate.py --env hopper --diffuser "$OUT/dd_hopper_me_dim32.msgpack" --ensemble-nll "$ENSEMBLE" "${MSE[@]}" \
  --delta-nll ${DELTA:-select} --delta-mse ${DELTA_MSE:-select} --select-episodes ${SELECT_EPISODES:-3} --episodes ${EPISODES:-10} \
  --methods ${METHODS:-ea_nll dd static ea_calibrated ea_mse} --dataset-name medium-expert \
  --out /tmp/eval > /tmp/logs/evaluate.log 2>&1
echo "evaluate rc=$?"; grep -v warp /tmp/logs/evaluate.log | tail -5; cp /tmp/eval/evaluate.json "$OUT/evaluate_hopper_me.json"
t=$(( $(left) - 5 ))
if [ $t -gt 120 ]; then
  timeout $t python3 experiments/sweep_delta.py --env hopper --diffuser "$OUT/dd_hopper_me_dim32.msgpack" --ensemble "$ENSEMBLE" \
    --deltas ${DELTAS:-0 0.02 0.05 0.1 0.2 0.53566 99} --seeds ${SEEDS:-3} --episodes 1 --steps 1000 --out /tmp/logs/sweep > /tmp/logs/sweep.log 2>&1
  echo "sweep rc=$?"; grep -v warp /tmp/logs/sweep.log | tail -8
fi
tar czf "$OUT/logs.tgz" -C /tmp logs; ls -la "$OUT"
