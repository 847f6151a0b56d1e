#!/bin/bash
# One device call for the two jobs session 46 had ready but no machine for: issue 5's affinity check
# (tools/device/issue5_affinity.sh, AFF_DEADLINE seconds, default 240), then Table I's grids in GRIDS
# (tools/device/table1_grids.sh, default hopper-medium:mse, the EA-MSE row hopper medium lacks) with
# what is left of DEADLINE (default 560). One call instead of two saves a warm-call round trip, and a
# machine taken back between calls (session 46, call 3).
# CPU side: `bash tools/device/slim_tree.sh on jaxplan/assets/models/hopper-medium/diffuser_dim32.msgpack
#   jaxplan/assets/models/hopper-medium/ensemble_mse.msgpack`; carry .whl and .data/random_obs_hopper.npy.
# $OUT: affinity.tgz (the affinity call's JSONs and logs), summary.md, results.tar (table1_grids.sh's).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
T0=$(date +%s); DEADLINE=${DEADLINE:-560}
rm -rf /tmp/aff; OUT=/tmp/aff DEADLINE=${AFF_DEADLINE:-240} bash tools/device/issue5_affinity.sh
tar czf "$OUT/affinity.tgz" -C /tmp aff
OUT=$OUT GRIDS=${GRIDS:-hopper-medium:mse} DEADLINE=$(( DEADLINE - ($(date +%s) - T0) )) bash tools/device/table1_grids.sh
