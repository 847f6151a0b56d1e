"""Behaviour policies: save/load round trip, acting, and tiny brax PPO and SAC runs through the plumbing."""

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
    for cfg in (behavior.sac_cpu_config(), behavior.sac_gpu_config()):
        assert cfg.updates_per_env_step() == 1.0  # standard SAC
        assert cfg.episode_length == 1000 and cfg.hidden_layer_sizes == (256, 256)
        assert cfg.min_replay_size < cfg.num_timesteps
    with pytest.raises(dataclasses.FrozenInstanceError):
        behavior.cpu_config().seed = 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        behavior.sac_cpu_config().seed = 1


def test_sac_policy_save_load_and_act(tmp_path):
    """A SAC policy (brax's SAC policy network, tanh-Gaussian) round-trips and acts as brax's inference fn."""
    from brax.training.agents.sac import networks as sac_networks

    spec = behavior.network_spec(OBS, ACT, behavior.sac_cpu_config(hidden_layer_sizes=(32, 32)))
    assert spec["algorithm"] == "sac" and spec["factory_kwargs"] == {"hidden_layer_sizes": [32, 32]}
    params = _random_params(spec)
    behavior.save_policy(tmp_path / "sac", params, spec, {"env": "walker2d"})
    loaded = behavior.load_policy(tmp_path / "sac")
    assert loaded.spec == spec
    obs = jax.random.normal(jax.random.PRNGKey(1), (5, OBS))
    act = behavior.make_act(spec)
    brax_policy = sac_networks.make_inference_fn(behavior._make_networks(spec))
    for det in (True, False):
        a = act(params, obs, jax.random.PRNGKey(2), det)
        b = loaded.act(loaded.params, obs, jax.random.PRNGKey(2), det)
        assert a.shape == (5, ACT) and np.all(np.abs(np.asarray(a)) <= 1.0)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        ref, _ = brax_policy(params, deterministic=det)(obs, jax.random.PRNGKey(2))
        np.testing.assert_allclose(np.asarray(a), np.asarray(ref), atol=1e-6)
    # Deterministic actions do not depend on the key; sampled ones do.
    det_a = act(params, obs, jax.random.PRNGKey(4), True)
    np.testing.assert_array_equal(np.asarray(det_a), np.asarray(act(params, obs, jax.random.PRNGKey(5), True)))
    assert not np.allclose(act(params, obs, jax.random.PRNGKey(4), False), act(params, obs, jax.random.PRNGKey(5), False))
    # The spec's sizes must match the parameters; an unknown algorithm is refused.
    meta = json.loads((tmp_path / "sac.json").read_text())
    meta["network"]["factory_kwargs"]["hidden_layer_sizes"] = [32]
    (tmp_path / "sac.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="do not match"):
        behavior.load_policy(tmp_path / "sac")
    meta["network"]["algorithm"] = "td3"
    (tmp_path / "sac.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="unsupported policy spec"):
        behavior.load_policy(tmp_path / "sac")


def test_committed_policies_still_load():
    """The policies committed under jaxplan/assets/policies/ load as the algorithm their manifest names, and act."""
    import json

    from jaxplan.data.generate import POLICY_DIR

    files = sorted(POLICY_DIR.glob("*.msgpack"))
    if not files:
        pytest.skip("no committed policies")
    manifest = json.loads((POLICY_DIR / "manifest.json").read_text())
    algorithm = {e["file"]: e["algorithm"].split()[0] for e in manifest["policies"] if e.get("status") == "ready"}
    assert set(algorithm) == {f.stem for f in files}  # every ready entry has its file, and no file is unlisted
    for f in files:
        pol = behavior.load_policy(f)
        assert pol.spec["algorithm"] == algorithm[f.stem]
        a = pol.act(pol.params, jnp.zeros((pol.spec["observation_size"],)), jax.random.PRNGKey(0), True)
        assert a.shape == (pol.spec["action_size"],) and np.all(np.isfinite(np.asarray(a)))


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


class _Toy:
    """A toy env with hopper's sizes (brax's training on the MJX env would spend minutes compiling)."""

    @staticmethod
    def make():
        from toy_env import PointMass

        class Toy(PointMass):
            observation_size, action_size = OBS, ACT

            def __init__(self):
                super().__init__(episode_length=10**9)
                self.A = jnp.asarray(np.random.default_rng(1).normal(size=(OBS, ACT)), jnp.float32)

        return Toy()


@pytest.mark.slow
def test_tiny_sac_run_snapshots_and_evals(tmp_path):
    # brax SAC's plumbing: the initial snapshot, one per eval read back from brax's checkpoints,
    # evals, and the last snapshot saved, loaded and acting as in memory.
    cfg = behavior.sac_cpu_config(num_timesteps=300, num_envs=4, grad_updates_per_step=4, batch_size=16,
                                  min_replay_size=32, num_evals=3, num_eval_envs=2, episode_length=20,
                                  hidden_layer_sizes=(16,))
    seen, evals = [], []
    snaps, spec = behavior.train_sac(_Toy.make(), cfg, on_snapshot=seen.append, on_eval=lambda s, m: evals.append((s, m)))
    assert spec["algorithm"] == "sac"
    assert [s.step for s in snaps] == [s.step for s in seen] == [s for s, _ in evals]
    assert len(snaps) >= 2 and snaps[0].step == 0 and snaps[-1].step >= 300
    assert all(a.step < b.step for a, b in zip(snaps, snaps[1:]))
    assert all("eval/episode_reward" in m for _, m in evals)
    # Training moved the parameters and the observation normalizer.
    first, last = snaps[0].params, snaps[-1].params
    assert not np.allclose(first[1]["params"]["hidden_0"]["kernel"], last[1]["params"]["hidden_0"]["kernel"])
    assert not np.allclose(first[0].mean, last[0].mean)
    assert jax.tree.structure(first) == jax.tree.structure(last)
    behavior.save_policy(tmp_path / "last", last, spec)
    loaded = behavior.load_policy(tmp_path / "last")
    act = behavior.make_act(spec)
    obs = jax.random.normal(jax.random.PRNGKey(0), (3, OBS))
    for det in (True, False):
        a = act(jax.tree.map(jnp.asarray, last), obs, jax.random.PRNGKey(1), det)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(loaded.act(loaded.params, obs, jax.random.PRNGKey(1), det)))
        assert a.shape == (3, ACT) and np.all(np.isfinite(np.asarray(a)))


def _train_behavior_module():
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "train_behavior.py"
    spec = importlib.util.spec_from_file_location("train_behavior", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_train_behavior_flags_override_the_preset():
    """experiments/train_behavior.py: each PPO flag given replaces the preset's field, the rest stay."""
    mod = _train_behavior_module()
    args = mod.parse_args(["--env", "walker2d", "--out", "x", "--preset", "gpu", "--num-envs", "512",
                           "--discounting", "0.997", "--learning-rate", "6e-4", "--entropy-cost", "0.01",
                           "--reward-scaling", "5", "--num-updates-per-batch", "4", "--num-eval-envs", "32"])
    cfg = mod.make_config(args)
    base = behavior.gpu_config()
    assert (cfg.num_envs, cfg.discounting, cfg.learning_rate, cfg.entropy_cost, cfg.reward_scaling,
            cfg.num_updates_per_batch, cfg.num_eval_envs) == (512, 0.997, 6e-4, 0.01, 5.0, 4, 32)
    assert (cfg.batch_size, cfg.unroll_length, cfg.num_timesteps) == (base.batch_size, base.unroll_length, base.num_timesteps)


def test_train_behavior_sac_flags():
    """--algo sac picks the SAC preset, SAC flags override it, and PPO-only flags are refused."""
    mod = _train_behavior_module()
    args = mod.parse_args(["--env", "walker2d", "--out", "x", "--algo", "sac", "--preset", "cpu", "--steps", "5000",
                           "--grad-updates-per-step", "2", "--tau", "0.01", "--hidden-layer-sizes", "64", "64",
                           "--batch-size", "128", "--num-evals", "7"])
    cfg = mod.make_config(args)
    base = behavior.sac_cpu_config()
    assert isinstance(cfg, behavior.SACConfig)
    assert (cfg.num_timesteps, cfg.grad_updates_per_step, cfg.tau, cfg.hidden_layer_sizes, cfg.batch_size, cfg.num_evals) == (
        5000, 2, 0.01, (64, 64), 128, 7)
    assert (cfg.num_envs, cfg.learning_rate, cfg.min_replay_size) == (base.num_envs, base.learning_rate, base.min_replay_size)
    assert isinstance(mod.make_config(mod.parse_args(["--env", "hopper", "--out", "x", "--preset", "cpu"])), behavior.PPOConfig)
    with pytest.raises(SystemExit):
        mod.parse_args(["--env", "walker2d", "--out", "x", "--algo", "sac", "--entropy-cost", "0.1"])
    with pytest.raises(SystemExit):
        mod.parse_args(["--env", "walker2d", "--out", "x", "--tau", "0.01"])
