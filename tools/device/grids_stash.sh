#!/bin/bash
# Table I's grids (tools/device/table1_grids.sh) over several warm calls whose carried models together pass the
# 64 MiB tree limit: one diffuser (15 MB) and one ensemble (5.7 MB) per dataset, beside the wheels (13 MB) and
# the rest of the tree (5.7 MB), fit two datasets a call. Before the grids this restores every model an earlier
# call on the same warm machine stashed in runs/stash/ (git-ignored, so the device keeps it between calls) and
# stashes the ones this call carried, so a later call carries only what is new (e.g. the MSE ensembles of
# datasets whose diffusers came before). Each file is checked against the sha256 its manifest.json records
# (the manifests always travel), so a restored file is the committed one. A fresh machine has no stash: grids
# whose files are missing are skipped (grid_lib.sh says so).
# Env: as table1_grids.sh (GRIDS, HEADS, PAR, DEADLINE, OUT).
set -u
A=jaxplan/assets/models
mkdir -p runs/stash
restored=0
for f in $(cd runs/stash && find . -name '*.msgpack' | sed 's|^\./||'); do
  [ -f "$A/$f" ] && continue
  mkdir -p "$A/$(dirname "$f")" && cp "runs/stash/$f" "$A/$f" && restored=$((restored + 1))
done
stashed=0
for f in $(cd $A && find . -name '*.msgpack' | sed 's|^\./||'); do
  [ -f "runs/stash/$f" ] && continue
  mkdir -p "runs/stash/$(dirname "$f")" && cp "$A/$f" "runs/stash/$f" && stashed=$((stashed + 1))
done
# Every model file here must be the committed one: its sha256 against its manifest's.
bad=$(python3 - "$A" <<'PY'
import hashlib, json, pathlib, sys
bad = 0
for f in sorted(pathlib.Path(sys.argv[1]).glob("*/*.msgpack")):
    want = json.load(open(f.parent / "manifest.json"))["files"].get(f.name, {}).get("sha256")
    if want and hashlib.sha256(f.read_bytes()).hexdigest() != want:
        print(f"stash: {f} differs from its manifest's sha256, removed", file=sys.stderr)
        f.unlink(); (pathlib.Path("runs/stash") / f.parent.name / f.name).unlink(missing_ok=True); bad += 1
print(bad)
PY
)
echo "stash: $restored restored, $stashed stashed, ${bad:-?} removed (sha256); models here:"; (cd $A && ls -1 */*.msgpack)
bash tools/device/table1_grids.sh
