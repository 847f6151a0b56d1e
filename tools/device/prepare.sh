#!/bin/bash
# On the CPU machine, once per new checkout, before the first device call: install the project
# (so pip resolves the dependency versions), fetch wheels of exactly those versions into .whl/
# (../shared/device/fetch-wheels.sh), check they match the install and that it imports, and make the six
# datasets the committed models were trained on, each with the make_datasets.py command its
# jaxplan/assets/models/<env>-<dataset>/manifest.json names (.data/, git-ignored), packed into .data/packed for
# the device (pack_datasets.py). Session 31, AMD EPYC 2 cores: by hand in two chains side by side, hopper-ME
# 171 s, hopper-medium 136 s, walker2d-ME 327 s, walker2d-medium 206 s, hopper-MR 829 s; then this script made
# walker2d-MR alone in 1,065 s and packed the six (1,101 s in all; 74 MB of datasets, 24 MiB packed).
# Usage: bash tools/device/prepare.sh [--no-data]
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
pip install -q -e ".[test]"
# glfw: gymnasium.envs.mujoco imports it (the host-env path, jaxplan/envs/host.py); the GPU image lacks it
# (session 13 lost its first call to that ImportError).
ls .whl/glfw-*.whl > /dev/null 2>&1 || ../shared/device/fetch-wheels.sh glfw > /dev/null
# The wheels are for the GPU image's platform and need not install here, so check instead that
# each is the version installed here, and that the installed set imports.
python3 - <<'PY'
import glob, importlib.metadata as md, os
wheels = glob.glob(".whl/*.whl")
bad = []
for w in wheels:
    name, version = os.path.basename(w).split("-")[:2]
    try:
        have = md.version(name)
    except md.PackageNotFoundError:
        have = None
    if have != version:
        bad.append(f"{name} {version} (installed here: {have})")
if bad:
    raise SystemExit("wheels in .whl/ differ from this machine's install: " + ", ".join(bad) + "; rm -rf .whl and rerun")
print(f"{len(wheels)} wheels match the versions installed here")
PY
python3 -c "import mujoco, mujoco.mjx, brax, gymnasium.envs.mujoco; print('mujoco', mujoco.__version__, 'imports')" 2>&1 | grep -v warp
# mujoco-mjx's wheel without its test scenes (19 -> 13 MB of wheels; session 17)
python3 tools/device/slim_wheels.py .whl
grep -qx '/.data/' .git/info/exclude 2>/dev/null || echo '/.data/' >> .git/info/exclude
if [ "${1:-}" != "--no-data" ]; then
  mkdir -p .data
  # Each manifest's own command with its --out set to .data/<env>-<dataset>.hdf5, so the flags have one
  # source (walker2d-MR is the default 108,000 steps, hopper-MR --steps 100000).
  for m in jaxplan/assets/models/*/manifest.json; do
    name=$(basename "$(dirname "$m")")
    [ -f ".data/$name.hdf5" ] && continue
    args=$(python3 -c "
import json, shlex, sys
cmd = shlex.split(json.load(open(sys.argv[1]))['dataset']['command'])
a = cmd[cmd.index('experiments/make_datasets.py') + 1:]
a[a.index('--out') + 1] = '.data/' + sys.argv[2] + '.hdf5'
print(shlex.join(a))" "$m" "$name")
    echo "make_datasets.py $args"
    eval python3 experiments/make_datasets.py "$args" 2>&1 | grep -v warp | tail -1
  done
  python3 tools/device/pack_datasets.py .data/*-*.hdf5 --out-dir .data/packed | tail -6
fi
# timing_host.sh's random-weight normalisers (timing.py --random-obs): spares the device an MJX compile (55 s here)
if [ "${1:-}" != "--no-data" ] && [ ! -f .data/random_obs_hopper.npy ]; then
  python3 experiments/timing.py --save-random-obs .data/random_obs_hopper.npy 2>&1 | grep -v warp | tail -1
fi
ls -la .whl .data 2>/dev/null | head -30; du -sh .whl .data 2>/dev/null
# The committed checkpoints and the wheels pass the device's 64 MiB tree limit together:
echo "before a device call: bash tools/device/slim_tree.sh on (and off after it, before the tests)"
bash tools/device/slim_tree.sh size
