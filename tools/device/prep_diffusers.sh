#!/bin/bash
# On the CPU, before a device call that trains committed diffusers on (tools/device/train_models.sh with
# --init-from): keeps only the named datasets' diffuser exports in the working tree (`slim_tree.sh on`,
# two fit the 64 MiB tree limit with the wheels), copies their packed datasets into .data/pk2 (carry it),
# and prints the DDS= value for train_models.sh. Run `bash tools/device/slim_tree.sh off` after the call.
# A DATASET@DATAFILE argument trains DATASET's committed diffuser on .data/packed/DATAFILE.hdf5 instead
# (copied as .data/pk2/DATAFILE/DATASET.hdf5, and DATAFILE's last '-' part tags the run, so its export is
# dd_DATASET_TAG.msgpack, which size_and_grids.sh reads as GRIDS="DATASET_TAG:HEAD"; DATAFILE must start with DATASET-).
# BF16=1: the init exports travel in .data/pk2 rounded to bfloat16 (7.5 MB instead of 15 MB each;
# read_export turns them back into float32) and the tree keeps no diffuser: three fit the 64 MiB limit.
# MB=128: the micro-batch each DDS entry names (x GRAD_ACCUM 2 = 256 windows a step).
# Usage: [BF16=1] [MB=128] bash tools/device/prep_diffusers.sh hopper-medium-replay walker2d-medium@walker2d-medium-100k
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
[ $# -ge 1 ] || { echo "usage: $0 DATASET[@DATAFILE] [DATASET ...]  (e.g. hopper-medium walker2d-medium-replay)" >&2; exit 2; }
[ $# -le 2 ] || [ "${BF16:-0}" = 1 ] || echo "warning: $# diffusers (15 MB each) and the wheels may pass the 64 MiB tree limit (BF16=1 halves them)" >&2
rm -rf .data/pk2 && mkdir -p .data/pk2
keep=(); dds=()
for arg in "$@"; do
  d=${arg%%@*}; file=${arg#*@}; tag=""
  env=${d%%-*}
  case "$env" in hopper|walker2d) ;; *) echo "unknown dataset $d (hopper-* or walker2d-*)" >&2; exit 2 ;; esac
  m=jaxplan/assets/models/$d/diffuser_dim32.msgpack
  git cat-file -e HEAD:"$m" 2>/dev/null || { echo "no committed $m" >&2; exit 2; }
  [ -f .data/packed/$file.hdf5 ] || { echo "no .data/packed/$file.hdf5: python3 tools/device/pack_datasets.py .data/$file.hdf5 --out-dir .data/packed" >&2; exit 2; }
  data=.data/pk2/$d.hdf5
  if [ "$file" != "$d" ]; then
    case "$file" in "$d"-*) tag=${file##*-} ;; *) echo "$file: a DATAFILE starts with its DATASET ($d-)" >&2; exit 2 ;; esac
    mkdir -p .data/pk2/$file; data=.data/pk2/$file/$d.hdf5
  fi
  cp .data/packed/$file.hdf5 "$data"
  init=$m
  if [ "${BF16:-0}" = 1 ]; then
    mkdir -p .data/pk2/init; init=.data/pk2/init/$d.msgpack
    python3 - "$m" "$init" <<'PY'
import sys
from jaxplan.training.checkpoint import export_model, read_export
meta, params, normalizer = read_export(sys.argv[1])
export_model(sys.argv[2], meta, params, normalizer, param_dtype="bfloat16")
PY
  else
    keep+=("$m")
  fi
  entry="$env:$data:$init"
  [ -n "$tag${MB:-}" ] && entry+=":32:$tag:${MB:-}"
  dds+=("$entry")
done
bash tools/device/slim_tree.sh on ${keep[@]+"${keep[@]}"}
du -sh .whl .data/pk2 | tr '\n' ' '; echo
echo "DDS=\"${dds[*]}\""
