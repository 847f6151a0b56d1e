"""The device scripts under tools/device/, run on the CPU at tiny scale."""

import os
import shutil
import subprocess
import uuid

import jax

from jaxplan.data import save_d4rl
from jaxplan.training import load_diffuser, load_ensemble
from test_training import toy_dataset

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_train_models_sh_exports_a_killed_runs_last_checkpoint(tmp_path):
    """tools/device/train_models.sh: a diffuser or ensemble run its timeout kills still returns an export, of its last checkpoint."""
    name = f"rescue-{uuid.uuid4().hex[:8]}"
    data, out = tmp_path / f"{name}.hdf5", tmp_path / "out"
    workdirs = [f"/tmp/dd_{name}", f"/tmp/ens_{name}_mse"]
    save_d4rl(toy_dataset(), data)
    env = dict(os.environ, OUT=str(out), PREFLIGHT="0", DEADLINE="65", TRAIN_SECONDS="100000", JAX_PLATFORMS="cpu",
               DDS=f"hopper:{data}:none:8", DD_ARGS="--tiny --steps 100000000 --checkpoint-every 10",
               ENSEMBLES=f"hopper:mse:{data}", ENS_SECONDS="100000", ENS_SETUP_S="0",
               ENS_ARGS="--tiny --steps 100000000 --checkpoint-every 10")
    try:  # neither run ends by itself: the diffuser's timeout (DEADLINE - 25 s) and the ensemble's (its --max-seconds, capped
        # at DEADLINE - 40 s, + ENS_SETUP_S) kill them
        res = subprocess.run(["bash", "tools/device/train_models.sh"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
        assert res.returncode == 0, res.stdout + res.stderr
        assert f"dd_{name} (dim 8, batch 32 x 2) rc=124" in res.stdout, res.stdout
        assert f"dd_{name}: export of the last checkpoint after rc=124: rc=0" in res.stdout, res.stdout
        assert f"ens_{name}_mse rc=124" in res.stdout, res.stdout
        assert f"ens_{name}_mse: export of the last checkpoint after rc=124: rc=0" in res.stdout, res.stdout
        config, params, _ = load_diffuser(str(out / f"dd_{name}.msgpack"))
        assert config.dim == 8 and config.horizon == 8 and jax.tree.leaves(params)
        exported = list(out.glob(f"ens_{name}_mse.msgpack")) or [os.path.join(ROOT, "runs/device_models", f"ens_{name}_mse.msgpack")]
        config, params, _ = load_ensemble(str(exported[0]))
        assert config.head == "mse" and config.members == 2 and jax.tree.leaves(params)
    finally:
        for w in workdirs:
            shutil.rmtree(w, ignore_errors=True)
        for f in [os.path.join(ROOT, "runs/device_models", f"{n}.msgpack") for n in (f"dd_{name}", f"ens_{name}_mse")] + [f"/tmp/ens_out/ens_{name}_mse.msgpack"]:
            if os.path.exists(f):
                os.remove(f)
