#!/bin/bash
# On the CPU machine, once per new checkout, before the first device call: install the project
# (so pip resolves the dependency versions), fetch wheels of exactly those versions into .whl/
# (../shared/device/fetch-wheels.sh), check they match the install and that it imports, and make the hopper
# and walker2d medium-expert and medium datasets that dd_train_sweep.sh / train_models.sh carry (.data/, git-ignored; with the
# wheels already fetched the hopper-ME file took 90 s on the 2-core CPU in session 10, walker2d-ME 155 s in session 11,
# hopper-medium 66 s and walker2d-medium 98 s in session 12; 35 MB in all).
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
for spec in hopper:medium-expert walker2d:medium-expert hopper:medium walker2d:medium; do
  IFS=: read -r env ds <<< "$spec"
  if [ "${1:-}" != "--no-data" ] && [ ! -f .data/$env-$ds.hdf5 ]; then
    mkdir -p .data
    python3 experiments/make_datasets.py --env $env --dataset $ds --steps 30000 --out .data/$env-$ds.hdf5 2>&1 | grep -v warp | tail -2
  fi
done
# timing_host.sh's random-weight normalisers (timing.py --random-obs): spares the device an MJX compile (55 s here)
if [ "${1:-}" != "--no-data" ] && [ ! -f .data/random_obs_hopper.npy ]; then
  python3 experiments/timing.py --save-random-obs .data/random_obs_hopper.npy 2>&1 | grep -v warp | tail -1
fi
ls -la .whl .data 2>/dev/null | head -30; du -sh .whl .data 2>/dev/null
# The committed checkpoints and the wheels pass the device's 64 MiB tree limit together:
echo "before a device call: bash tools/device/slim_tree.sh on (and off after it, before the tests)"
bash tools/device/slim_tree.sh size
