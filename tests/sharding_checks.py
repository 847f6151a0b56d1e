"""Runs shared by tests/test_distributed.py: a sharded planner rollout and data-parallel training steps.

`python sharding_checks.py OUT.npz` (with XLA_FLAGS=--xla_force_host_platform_device_count=8)
runs them on every device and saves the results; the test runs the same functions on one
device in its own process meanwhile and compares.
"""

from __future__ import annotations

import sys
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

H, K, B, T = 6, 3, 6, 10  # B = 6 episodes on 8 devices: padded to 8, padding dropped


def planner_run(devices: list) -> dict[str, np.ndarray]:
    """A tiny random-weight Ensemble Action planner on PointMass, a per-episode delta per episode."""
    import jaxplan.envs as envs
    from jaxplan.data import fit_normalizer
    from jaxplan.diffusion import SamplerConfig, make_sampler, make_schedule
    from jaxplan.nets import EnsembleConfig, UnetConfig, make_ensemble, make_unet
    from jaxplan.planners import PlannerConfig, PlannerParams, make_planner
    from toy_env import PointMass

    unet = make_unet(UnetConfig(horizon=H, obs_dim=3, dim=8, dim_mults=(1, 2)))
    sample = make_sampler(unet.apply, make_schedule(K), SamplerConfig(horizon=H, obs_dim=3, steps=K))
    ecfg = EnsembleConfig(obs_dim=3, action_dim=2, members=3, hidden=(16,), head="nll")
    norm = fit_normalizer("gaussian", np.random.default_rng(0).uniform(-2, 2, (500, 3)).astype(np.float32))
    # As sweep_delta.py passes it: one threshold per requested episode, in the params.
    delta = jnp.array([0.0, jnp.inf, 0.02, 0.02, 0.2, 0.2])
    params = PlannerParams(unet.init(jax.random.PRNGKey(0)), make_ensemble(ecfg).init(jax.random.PRNGKey(1)), norm, norm, delta)
    cfg = PlannerConfig(method="ensemble_action", horizon=H, nfe_per_plan=2 * K, chunk_fractions=(0.5, 1.0))
    run = envs.make_rollout(PointMass(), make_planner(sample, ecfg, cfg), T, keep_trajectory=True, devices=devices)
    res = run(jax.random.PRNGKey(42), B, params)
    ps = res.policy_state
    return {
        "returns": np.asarray(res.returns), "lengths": np.asarray(res.lengths),
        "actions": np.asarray(res.trajectory["actions"]), "replans": np.asarray(ps.replans),
        "steps": np.asarray(ps.steps), "plan": np.asarray(ps.plan),
        "devices": np.asarray(len(res.returns.sharding.device_set)),
    }


def training_runs(devices: list) -> dict[str, np.ndarray]:
    """Two tiny diffuser and ensemble steps on `devices`; with several, also a 1 + 1 step resume."""
    from jaxplan.training import read_log, train_diffuser, train_ensemble
    from test_training import TINY_DD, TINY_ENS, leaves_equal, toy_dataset

    data = toy_dataset()
    loop = dict(steps=2, steps_per_call=1, checkpoint_every=1)
    # dim 16: at dim 8 each GroupNorm group is one channel, the conv biases before it get a zero
    # gradient up to rounding, and Adam turns that rounding noise into +-lr steps.
    configs = {"dd": (train_diffuser, TINY_DD.replace(dim=16, **loop)), "ens": (train_ensemble, TINY_ENS.replace(head="nll", **loop))}
    out: dict[str, np.ndarray] = {}
    for name, (train, cfg) in configs.items():
        workdir = tempfile.mkdtemp()
        state = train(cfg, data, workdir, progress=False, devices=devices)
        for i, leaf in enumerate(jax.tree.leaves(state)):
            out[f"{name}_state_{i}"] = np.asarray(leaf)
        out[f"{name}_losses"] = np.array([r["loss"] for r in read_log(workdir)])
        out[f"{name}_replicated_on"] = np.asarray(len(jax.tree.leaves(state.params)[0].sharding.device_set))
        if len(devices) > 1:
            resume_dir = tempfile.mkdtemp()
            train(cfg.replace(steps=1), data, resume_dir, progress=False, devices=devices)
            out[f"{name}_resume_bit_exact"] = np.asarray(leaves_equal(train(cfg, data, resume_dir, progress=False, devices=devices), state))
    if len(devices) > 1:
        try:
            train_ensemble(TINY_ENS.replace(batch_size=12, steps=1), data, tempfile.mkdtemp(), progress=False, devices=devices)
            out["indivisible_error"] = np.asarray("")
        except ValueError as e:
            out["indivisible_error"] = np.asarray(str(e))
    return out


def all_runs(devices: list) -> dict[str, np.ndarray]:
    """Planner and training results on `devices`, in one flat dict."""
    out = {f"planner_{k}": v for k, v in planner_run(devices).items()}
    out.update(training_runs(devices))
    return out


if __name__ == "__main__":
    assert len(jax.devices()) == 8, jax.devices()
    np.savez(sys.argv[1], **all_runs(jax.devices()))
