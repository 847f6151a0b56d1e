"""Behaviour policies: save/load round trip, acting, and a tiny brax PPO run through the plumbing."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.policies import behavior

OBS, ACT = 11, 3


def _random_params(spec, seed=0):
    """Fresh network params with a non-trivial normalizer (as if trained)."""
    networks = behavior._make_networks(spec)
    norm, policy = behavior._param_template(networks, spec["observation_size"])
    norm = norm.replace(mean=jnp.linspace(-1, 1, OBS), std=jnp.linspace(0.5, 2, OBS))
    policy = jax.tree.map(lambda x: x + 0.1 * jax.random.normal(jax.random.PRNGKey(seed), x.shape), policy)
    return norm, policy


def test_save_load_acts_identically(tmp_path):
    spec = behavior.network_spec(OBS, ACT, behavior.cpu_config())
    params = _random_params(spec)
    behavior.save_policy(tmp_path / "pol", params, spec, {"env": "hopper", "env_steps": 5})
    loaded = behavior.load_policy(tmp_path / "pol.msgpack")
    assert loaded.metadata["env_steps"] == 5 and loaded.spec == spec
    act = behavior.make_act(spec)
    obs = jax.random.normal(jax.random.PRNGKey(1), (5, OBS))
    rng = jax.random.PRNGKey(2)
    for det in (True, False):
        a = act(params, obs, rng, det)
        b = loaded.act(loaded.params, obs, rng, det)
        assert a.shape == (5, ACT)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert np.all(np.abs(np.asarray(a)) <= 1.0)
    # Stochastic actions differ from the mode, and per key.
    assert not np.allclose(act(params, obs, rng, False), act(params, obs, rng, True))
    assert not np.allclose(act(params, obs, rng, False), act(params, obs, jax.random.PRNGKey(3), False))


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        behavior.load_policy(tmp_path / "missing")
    spec = behavior.network_spec(OBS, ACT, behavior.cpu_config())
    behavior.save_policy(tmp_path / "pol", _random_params(spec), spec)
    meta = json.loads((tmp_path / "pol.json").read_text())
    meta["network"]["factory_kwargs"]["policy_hidden_layer_sizes"] = [7]
    (tmp_path / "pol.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="do not match"):
        behavior.load_policy(tmp_path / "pol")


def test_configs_are_consistent():
    for cfg in (behavior.cpu_config(), behavior.gpu_config()):
        assert (cfg.batch_size * cfg.num_minibatches) % cfg.num_envs == 0
        assert cfg.episode_length == 1000
    with pytest.raises(dataclasses.FrozenInstanceError):
        behavior.cpu_config().seed = 1


@pytest.mark.slow
def test_tiny_ppo_run_snapshots_and_evals():
    # brax PPO's plumbing (snapshots, evals, act) on a toy env with hopper's sizes: the MJX hopper
    # itself would spend minutes compiling PPO on a 2-core CI machine.
    from toy_env import PointMass

    class Toy(PointMass):
        observation_size, action_size = OBS, ACT

        def __init__(self):
            super().__init__(episode_length=10**9)
            self.A = jnp.asarray(np.random.default_rng(1).normal(size=(OBS, ACT)), jnp.float32)

    env = Toy()
    cfg = behavior.cpu_config(num_timesteps=400, num_envs=4, batch_size=4, num_minibatches=2, unroll_length=10,
                              num_updates_per_batch=1, num_evals=3, num_eval_envs=2, episode_length=20,
                              value_hidden_layer_sizes=(16,), policy_hidden_layer_sizes=(8,))
    seen, evals = [], []
    snaps, spec = behavior.train_ppo(env, cfg, on_snapshot=seen.append, on_eval=lambda s, m: evals.append((s, m)))
    assert [s.step for s in snaps] == [s.step for s in seen]
    assert snaps[0].step == 0 and snaps[-1].step >= 400
    assert all(a.step < b.step for a, b in zip(snaps, snaps[1:]))
    assert evals and all("eval/episode_reward" in m for _, m in evals)
    act = behavior.make_act(spec)
    a = act(jax.tree.map(jnp.asarray, snaps[-1].params), jnp.zeros((OBS,)), jax.random.PRNGKey(0), False)
    assert a.shape == (ACT,) and np.all(np.isfinite(np.asarray(a)))


def test_train_behavior_flags_override_the_preset():
    """experiments/train_behavior.py: each PPO flag given replaces the preset's field, the rest stay."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "train_behavior.py"
    spec = importlib.util.spec_from_file_location("train_behavior", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    args = mod.parse_args(["--env", "walker2d", "--out", "x", "--preset", "gpu", "--num-envs", "512",
                           "--discounting", "0.997", "--learning-rate", "6e-4", "--entropy-cost", "0.01",
                           "--reward-scaling", "5", "--num-updates-per-batch", "4", "--num-eval-envs", "32"])
    cfg = mod.make_config(args)
    base = behavior.gpu_config()
    assert (cfg.num_envs, cfg.discounting, cfg.learning_rate, cfg.entropy_cost, cfg.reward_scaling,
            cfg.num_updates_per_batch, cfg.num_eval_envs) == (512, 0.997, 6e-4, 0.01, 5.0, 4, 32)
    assert (cfg.batch_size, cfg.unroll_length, cfg.num_timesteps) == (base.batch_size, base.unroll_length, base.num_timesteps)
