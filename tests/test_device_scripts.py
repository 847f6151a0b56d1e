"""The device scripts under tools/device/, run on the CPU at tiny scale."""

import os
import shutil
import subprocess
import uuid

import jax

from jaxplan.data import save_d4rl
from jaxplan.training import load_diffuser
from test_training import toy_dataset

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_train_models_sh_exports_a_killed_runs_last_checkpoint(tmp_path):
    """tools/device/train_models.sh: a run its timeout kills still returns an export, of its last checkpoint."""
    name = f"rescue-{uuid.uuid4().hex[:8]}"
    data, out, workdir = tmp_path / f"{name}.hdf5", tmp_path / "out", f"/tmp/dd_{name}"
    save_d4rl(toy_dataset(), data)
    env = dict(os.environ, OUT=str(out), PREFLIGHT="0", DEADLINE="55", TRAIN_SECONDS="100000", JAX_PLATFORMS="cpu",
               DDS=f"hopper:{data}:none:8", DD_ARGS="--tiny --steps 100000000 --checkpoint-every 10")
    try:  # the run never ends by itself: the script's timeout (DEADLINE - 25 s) kills it
        res = subprocess.run(["bash", "tools/device/train_models.sh"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
        assert res.returncode == 0, res.stdout + res.stderr
        assert f"dd_{name} (dim 8, batch 32 x 2) rc=124" in res.stdout, res.stdout
        assert "export of the last checkpoint after rc=124: rc=0" in res.stdout, res.stdout
        config, params, _ = load_diffuser(str(out / f"dd_{name}.msgpack"))
        assert config.dim == 8 and config.horizon == 8 and jax.tree.leaves(params)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
