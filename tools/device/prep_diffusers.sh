#!/bin/bash
# On the CPU, before a device call that trains committed diffusers on (tools/device/train_models.sh with
# --init-from): keeps only the named datasets' diffuser exports in the working tree (`slim_tree.sh on`,
# two fit the 64 MiB tree limit with the wheels), copies their packed datasets into .data/pk2 (carry it),
# and prints the DDS= value for train_models.sh. Run `bash tools/device/slim_tree.sh off` after the call.
# Usage: bash tools/device/prep_diffusers.sh hopper-medium-replay walker2d-medium-replay
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
[ $# -ge 1 ] || { echo "usage: $0 DATASET [DATASET]  (e.g. hopper-medium walker2d-medium-replay)" >&2; exit 2; }
[ $# -le 2 ] || echo "warning: $# diffusers (15 MB each) and the wheels may pass the 64 MiB tree limit" >&2
rm -rf .data/pk2 && mkdir -p .data/pk2
keep=(); dds=()
for d in "$@"; do
  env=${d%%-*}
  case "$env" in hopper|walker2d) ;; *) echo "unknown dataset $d (hopper-* or walker2d-*)" >&2; exit 2 ;; esac
  m=jaxplan/assets/models/$d/diffuser_dim32.msgpack
  git cat-file -e HEAD:"$m" 2>/dev/null || { echo "no committed $m" >&2; exit 2; }
  [ -f .data/packed/$d.hdf5 ] || { echo "no .data/packed/$d.hdf5: python3 tools/device/pack_datasets.py .data/$d.hdf5 --out-dir .data/packed" >&2; exit 2; }
  cp .data/packed/$d.hdf5 .data/pk2/
  keep+=("$m"); dds+=("$env:.data/pk2/$d.hdf5:$m")
done
bash tools/device/slim_tree.sh on "${keep[@]}"
du -sh .whl .data/pk2 | tr '\n' ' '; echo
echo "DDS=\"${dds[*]}\""
