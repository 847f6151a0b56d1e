"""Several devices: sharded planner rollouts and data-parallel training equal one device; multi-host flags."""

import argparse
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from jaxplan.distributed import add_distributed_flags, check_divisible, initialize, initialize_from_args
from jaxplan.training.cli import devices_from_args, training_parser

HERE = os.path.dirname(os.path.abspath(__file__))


def test_eight_devices_equal_one():
    """8 fake CPU devices (a subprocess: XLA_FLAGS must precede jax) against one, computed here meanwhile."""
    import sharding_checks

    out_path = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"sharding_checks_{os.getpid()}.npz")
    env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=8", JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = os.pathsep.join([os.path.dirname(HERE), HERE, env.get("PYTHONPATH", "")])
    proc = subprocess.Popen(
        [sys.executable, os.path.join(HERE, "sharding_checks.py"), out_path],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        one = sharding_checks.all_runs(jax.devices()[:1])  # the other core compiles the 8-device programs
    finally:
        _, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr[-3000:]
    with np.load(out_path) as f:
        eight = dict(f)
    os.remove(out_path)

    # Planner: same episodes, same replanning decisions; values up to float rounding.
    assert int(eight["planner_devices"]) == 8 and int(one["planner_devices"]) == 1
    for k in ("lengths", "replans", "steps"):
        np.testing.assert_array_equal(eight[f"planner_{k}"], one[f"planner_{k}"], err_msg=k)
    assert eight["planner_returns"].shape == (sharding_checks.B,)  # padding dropped
    for k in ("returns", "actions", "plan"):  # per-device batches round differently (1.6e-4 on an AMD EPYC)
        np.testing.assert_allclose(eight[f"planner_{k}"], one[f"planner_{k}"], rtol=1e-3, atol=1e-3, err_msg=k)

    # Training: replicated state, same losses and parameters up to reduction order; resume exact.
    for name in ("dd", "ens"):
        assert int(eight[f"{name}_replicated_on"]) == 8
        assert bool(eight[f"{name}_resume_bit_exact"]), name
        np.testing.assert_allclose(eight[f"{name}_losses"], one[f"{name}_losses"], rtol=1e-5)
        keys = sorted(k for k in one if k.startswith(f"{name}_state_"))
        assert keys and keys == sorted(k for k in eight if k.startswith(f"{name}_state_"))
        for k in keys:
            a, b = one[k], eight[k]
            assert a.dtype == b.dtype and a.shape == b.shape, k
            if np.issubdtype(a.dtype, np.floating):
                np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6, err_msg=k)
            else:
                np.testing.assert_array_equal(b, a, err_msg=k)  # step, rng, Adam's count
    assert "batch_size is 12, which does not split evenly over 8 devices" in str(eight["indivisible_error"])


def test_batch_must_split_evenly():
    check_divisible(64, 8, "x")
    with pytest.raises(ValueError, match="batch is 12, which does not split evenly over 8 devices"):
        check_divisible(12, 8, "batch")


def test_no_flags_no_distributed_start():
    args = add_distributed_flags(argparse.ArgumentParser()).parse_args([])
    assert initialize_from_args(args) is False  # one host: nothing to start
    args = add_distributed_flags(argparse.ArgumentParser()).parse_args(
        ["--coordinator-address", "10.0.0.1:1234", "--num-processes", "2", "--process-id", "1"]
    )
    assert (args.coordinator_address, args.num_processes, args.process_id) == ("10.0.0.1:1234", 2, 1)
    with pytest.raises(ValueError, match="process_id"):
        initialize("10.0.0.1:1234", 2, 2)
    with pytest.raises(ValueError, match="num_processes"):
        initialize("10.0.0.1:1234", 0, 0)


def test_training_flags():
    p = training_parser("doc", {}, [], data_parallel=True)
    base = ["--dataset", "d.hdf5", "--workdir", "w"]
    assert devices_from_args(p.parse_args(base)) is None  # all devices
    assert devices_from_args(p.parse_args(base + ["--num-devices", "1"])) == jax.devices()[:1]
    with pytest.raises(ValueError, match="num-devices"):
        devices_from_args(p.parse_args(base + ["--num-devices", str(len(jax.devices()) + 1)]))
    assert p.parse_args(base + ["--process-id", "0"]).process_id == 0
    with pytest.raises(SystemExit):  # trainers without a `devices` argument do not take the flags
        training_parser("doc", {}, []).parse_args(base + ["--num-devices", "1"])
