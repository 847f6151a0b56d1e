#!/bin/bash
# On the CPU machine, once per new checkout, before the first device call: install the project
# (so pip resolves the dependency versions), fetch wheels of exactly those versions into .whl/
# (../shared/device/fetch-wheels.sh), check they import together, and make the hopper
# medium-expert dataset that dd_train_sweep.sh carries (.data/, git-ignored; the whole script took 90 s on the 2-core CPU in session 10, wheels already fetched).
# Usage: bash tools/device/prepare.sh [--no-data]
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
pip install -q -e ".[test]" 2>&1 | grep -v '^WARNING' || true
[ -d .whl ] || ../shared/device/fetch-wheels.sh > /dev/null
python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/whl_check .whl/*.whl 2>&1 | grep -v '^WARNING' || true
PYTHONPATH=/tmp/whl_check python3 -c "import mujoco, mujoco.mjx, brax, gymnasium; print('wheels import:', mujoco.__version__)" 2>&1 | grep -v warp
rm -rf /tmp/whl_check
grep -qx '/.data/' .git/info/exclude 2>/dev/null || echo '/.data/' >> .git/info/exclude
if [ "${1:-}" != "--no-data" ] && [ ! -f .data/hopper-medium-expert.hdf5 ]; then
  mkdir -p .data
  python3 experiments/make_datasets.py --env hopper --dataset medium-expert --steps 30000 --out .data/hopper-medium-expert.hdf5 2>&1 | grep -v warp | tail -2
fi
ls -la .whl .data 2>/dev/null | head -30; du -sh .whl .data 2>/dev/null
