#!/bin/bash
# One device call for issue 6: train (optional), then Table I's grid on what was trained, so that even
# a single call that runs brings back both diffusers and measured rows.
#   DDS set (ENSEMBLES optional): tools/device/train_models.sh first, cut to TRAIN_DEADLINE (default 310 s).
#   Then every export in runs/device_models/ (this call's, or a previous call's on the still-warm
#   machine) is copied to the committed path jaxplan/assets/models/<dataset>/diffuser_dim32.msgpack
#   (ens_<dataset>_nll.msgpack -> <dataset>/ensemble_nll.msgpack where the tree has none), so that
#   evaluate.json names the paths the results are committed under (make_table1.py reads the manifests
#   beside them); then tools/device/eval_grid.sh on EVALS ("env:dataset", committed paths implied),
#   cut to EVAL_DEADLINE (default 250 s), CAP seconds each.
# $OUT (8 files at most): dd_<dataset>.msgpack per trained diffuser, summary.md, and results.tar
# (train logs, ensembles, each grid run's evaluate.json / grid.png / log).
# Tree: `python tools/device/slim_wheels.py` (wheels 19 -> 13 MB) and `slim_tree.sh on` keeping the init
# export and the ensembles EVALS needs; carry .whl (and .data/packed when training).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" /tmp/logs
A=jaxplan/assets/models; D=runs/device_models
if [ -n "${DDS:-}" ]; then
  DEADLINE=${TRAIN_DEADLINE:-310} OUT="$OUT" bash tools/device/train_models.sh
fi
for f in "$D"/dd_*.msgpack; do
  [ -f "$f" ] || continue
  ds=$(basename "$f" .msgpack); ds=${ds#dd_}; mkdir -p "$A/$ds"; cp "$f" "$A/$ds/diffuser_dim32.msgpack"
done
for f in "$D"/ens_*_nll.msgpack; do
  [ -f "$f" ] || continue
  ds=$(basename "$f" _nll.msgpack); ds=${ds#ens_}; [ -f "$A/$ds/ensemble_nll.msgpack" ] || cp "$f" "$A/$ds/ensemble_nll.msgpack"
done
specs=""
for e in ${EVALS:-}; do
  IFS=: read -r env ds <<< "$e"; specs="$specs $env:$ds:$A/$env-$ds/diffuser_dim32.msgpack:$A/$env-$ds/ensemble_nll.msgpack"
done
mkdir -p /tmp/eval_out
[ -n "$specs" ] && OUT=/tmp/eval_out DEADLINE=${EVAL_DEADLINE:-250} EVALS="$specs" bash tools/device/eval_grid.sh
cp /tmp/eval_out/summary.md "$OUT/" 2>/dev/null
mkdir -p /tmp/bundle
mv "$OUT"/*.tgz "$OUT"/ens_*.msgpack /tmp/bundle/ 2>/dev/null; cp /tmp/eval_out/grid.tgz /tmp/bundle/ 2>/dev/null
tar cf "$OUT/results.tar" -C /tmp bundle
ls -la "$OUT"
