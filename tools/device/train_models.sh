#!/bin/bash
# One device call that trains several models side by side on the one GPU, each cut to DEADLINE:
#   DDS="env:hdf5:init[:dim[:tag[:batch]]] ..."   Decision Diffusers (U-Net dim `dim`, else DIM, default 32: the
#                             <16 MiB export), all at once; init is an export to continue (--init-from) or
#                             'none' (from scratch); a tag names the run dd_<dataset>_<tag> (two runs on one
#                             dataset); batch is that run's micro-batch (else BATCH, default 32; x GRAD_ACCUM,
#                             so 128 gives 256 windows a step). An export over 16 MiB (dim 128: ~240 MB) stays in runs/device_models/
#                             only, for a next call on the warm machine; $OUT gets its log.
#   ENSEMBLES="env:head:hdf5 ..."  inverse-dynamics ensembles, one after another in one more job, ENS_SECONDS each.
# Datasets are carried in (make them on the CPU: `bash tools/device/prepare.sh`, or
# `python experiments/make_datasets.py --env walker2d --dataset medium-expert --steps 30000 --out .data/walker2d-medium-expert.hdf5`).
# $OUT gets dd_<dataset>.msgpack per diffuser (<dataset>: the .hdf5 file's name without the suffix, e.g.
# hopper-medium), ens_<dataset>_<head>.msgpack per ensemble, and logs.tgz (logs and each run's log.jsonl).
# $OUT takes 8 files: when the models and logs.tgz are more, the ensembles (5.6 MB each) travel two to a
# tar, ensembles_<i>.tgz, the last of which also holds the logs. Every export is also copied to
# runs/device_models/ (git-ignored), which a next call on the still-warm machine can read.
# Datasets: `python tools/device/pack_datasets.py .data/*.hdf5 --out-dir .data/packed` packs all six
# into ~24 MiB (gzip, no infos or next_observations).
# EXPORT_DTYPE=bfloat16: exports store the params in bfloat16 (half the bytes; a dim-40 U-Net then fits $OUT).
# BATCH / GRAD_ACCUM: the diffusers' micro-batch and accumulation (default 32 x 2, the reference's).
# DD_ARGS: more train_diffuser.py flags for every diffuser (e.g. "--checkpoint-every 5000"; the tests pass "--tiny ...").
# ENS_ARGS: the same for every ensemble; ENS_SETUP_S (default 60): seconds an ensemble run may take beyond its --max-seconds
# (loading, the export) before its timeout kills it; a killed run's last checkpoint is exported, as for the diffusers.
# SETUP_S (default 110): seconds of DEADLINE kept outside --max-seconds; TRAIN_SECONDS sets --max-seconds outright.
# DTYPE: the diffusers' compute dtype (default float32; bfloat16 trained the paper-size U-Net 2.3x faster
# at batch 32 on the H100 in session 13 with the loss within 2% after 80 steps, docs/benchmarks.md).
# To train committed diffusers on: `bash tools/device/prep_diffusers.sh <dataset> <dataset>` (slims the tree to the
# two, copies their packed datasets to .data/pk2, prints DDS=), DTYPE=bfloat16 (session 44: 164 steps/s each, two at once).
# The 64 MiB tree limit: `bash tools/device/slim_tree.sh on` before the call (`off` after it) leaves 2.7 MiB
# of tracked files; with the wheels (18.5 MiB) that fits three datasets (walker2d-ME, hopper-medium,
# walker2d-medium: 24.8 MiB) but not also the hopper-ME file and its 15 MB init export (`slim_tree.sh on
# jaxplan/assets/models/hopper-medium-expert/diffuser_dim32.msgpack` keeps it; 70 MiB in all).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
DEADLINE=${DEADLINE:-450}; source tools/device/clock.sh  # left, stage, the wheel preflight
DDS=${DDS:-hopper:.data/hopper-medium-expert.hdf5:jaxplan/assets/models/hopper-medium-expert/diffuser_dim32.msgpack}
n_dd=$(echo $DDS | wc -w); n_jobs=$(( n_dd + 1 ))
FRAC=${FRAC:-$(python3 -c "print(round(0.9 / $n_jobs, 2))")}  # FRAC=: set it when another script shares the GPU
# Budget: what is left, minus SETUP_S for what --max-seconds does not count (loading and packing the dataset,
# the --init-from load, the last checkpoint, the export). --max-seconds starts with the training loop, the first
# compile included. Session 69 (H100, the 1M hopper-ME file) spent about 60 s before the loop: the old 70-s
# allowance, with a timeout of TRAIN_SECONDS + 60, killed the run in its last checkpoint and lost the export.
TRAIN_SECONDS=${TRAIN_SECONDS:-$(( $(left) - ${SETUP_S:-110} ))}
[ "$TRAIN_SECONDS" -ge 10 ] || { echo "DEADLINE leaves no training time ($TRAIN_SECONDS s)"; exit 1; }
echo "$n_dd diffuser(s), ensembles: ${ENSEMBLES:-none}; ${TRAIN_SECONDS} s of training each, memory fraction $FRAC"
# rescue RC KIND WORKDIR EXPORT NAME: after a run that ended with RC != 0 and wrote no EXPORT (its timeout killed it),
# export the workdir's last checkpoint with jaxplan.training.export_KIND (diffuser | ensemble); NAME's log gets the output.
rescue() {
  local rc=$1 kind=$2 workdir=$3 export=$4 name=$5
  [ "$rc" -ne 0 ] && [ ! -f "$export" ] || return 0
  timeout $(( $(left) > 0 ? $(left) + 20 : 20 )) python3 -c "import sys; from jaxplan.training import export_$kind as e; print('rescued', sys.argv[2], e(sys.argv[1], sys.argv[2], param_dtype=sys.argv[3]), 'bytes')" \
    "$workdir" "$export" ${EXPORT_DTYPE:-float32} >> /tmp/logs/$name.log 2>&1
  echo "$name: export of the last checkpoint after rc=$rc: rc=$? at $(( $(date +%s) - START )) s"
}
pids=()
for spec in $DDS; do
  IFS=: read -r e d init dim tag batch <<< "$spec"; n=$(basename "$d" .hdf5)${tag:+_$tag}; dim=${dim:-${DIM:-32}}
  [ -f "$d" ] || { echo "no dataset $d"; continue; }
  INIT=(); [ "$init" != none ] && INIT=(--init-from "$init")
  [ -d /tmp/dd_$n ] && [ ${#INIT[@]} -gt 0 ] && echo "dd_$n: /tmp/dd_$n is left from an earlier call on this warm machine: the run resumes it and ignores --init-from $init"
  cap=32; [ "${EXPORT_DTYPE:-float32}" = bfloat16 ] && cap=40  # widest U-Net whose export fits 16 MiB
  dest="$OUT"; [ "$dim" -gt $cap ] && { dest=runs/device_models; mkdir -p "$dest"; }  # too big for $OUT
  ( XLA_PYTHON_CLIENT_MEM_FRACTION=$FRAC timeout $(( $(left) > 35 ? $(left) - 25 : 10 )) python3 experiments/train_diffuser.py --dataset "$d" --env "$e" \
      --workdir /tmp/dd_$n --dim $dim --batch-size ${batch:-${BATCH:-32}} --grad-accum ${GRAD_ACCUM:-2} --compute-dtype ${DTYPE:-float32} --max-seconds $TRAIN_SECONDS \
      "${INIT[@]}" --no-progress --export "$dest/dd_$n.msgpack" --export-dtype ${EXPORT_DTYPE:-float32} ${DD_ARGS:-} > /tmp/logs/dd_$n.log 2>&1
    rc=$?
    echo "dd_$n (dim $dim, batch ${batch:-${BATCH:-32}} x ${GRAD_ACCUM:-2}) rc=$rc at $(( $(date +%s) - START )) s"
    rescue $rc diffuser /tmp/dd_$n "$dest/dd_$n.msgpack" dd_$n; grep -v warp /tmp/logs/dd_$n.log | tail -2; tail -1 /tmp/dd_$n/log.jsonl
    cp /tmp/dd_$n/log.jsonl /tmp/logs/dd_${n}_log.jsonl 2>/dev/null ) &
  pids+=($!)
done
(
  mkdir -p /tmp/ens_out
  for spec in ${ENSEMBLES:-}; do
    IFS=: read -r e h d <<< "$spec"; n=ens_$(basename "$d" .hdf5)_${h}
    t=$(( ${ENS_SECONDS:-60} )); [ $(( $(left) - 40 )) -lt $t ] && t=$(( $(left) - 40 ))
    [ $t -lt 10 ] && { echo "$n skipped (no time)"; continue; }
    XLA_PYTHON_CLIENT_MEM_FRACTION=$FRAC timeout $(( t + ${ENS_SETUP_S:-60} )) python3 experiments/train_ensemble.py --dataset "$d" --env "$e" \
      --head "$h" --max-seconds $t --workdir /tmp/$n --no-progress --export "/tmp/ens_out/$n.msgpack" --export-dtype ${EXPORT_DTYPE:-float32} ${ENS_ARGS:-} > /tmp/logs/$n.log 2>&1
    rc=$?; echo "$n rc=$rc at $(( $(date +%s) - START )) s"
    rescue $rc ensemble /tmp/$n "/tmp/ens_out/$n.msgpack" $n; grep -v warp /tmp/logs/$n.log | tail -2; cp /tmp/$n/log.jsonl /tmp/logs/$n.jsonl 2>/dev/null
  done
) &
pids+=($!)
wait "${pids[@]}"
ens=(/tmp/ens_out/*.msgpack); [ -e "${ens[0]}" ] || ens=()
mkdir -p runs/device_models; cp "$OUT"/*.msgpack "${ens[@]}" runs/device_models/ 2>/dev/null
if [ $(( $(ls "$OUT" | wc -l) + ${#ens[@]} + 1 )) -le 8 ]; then
  cp "${ens[@]}" "$OUT"/ 2>/dev/null; tar czf "$OUT/logs.tgz" -C /tmp logs
else
  i=0; while [ $(( i * 2 )) -lt ${#ens[@]} ]; do
    pair=("${ens[@]:$(( i * 2 )):2}"); i=$(( i + 1 ))
    extra=(); [ $(( i * 2 )) -ge ${#ens[@]} ] && extra=(-C /tmp logs)
    tar czf "$OUT/ensembles_$i.tgz" -C /tmp/ens_out "${pair[@]##*/}" "${extra[@]}"
  done
fi
ls -la "$OUT"
