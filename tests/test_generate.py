"""Dataset generation: D4RL layout, flags, qpos/qvel consistent with observations, determinism."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import jax
import numpy as np
import pytest

import jaxplan.envs as envs
from jaxplan.data import generate, load_d4rl, save_d4rl
from jaxplan.policies import behavior

T = 50  # episode length for the tests


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    """A manifest with an untrained 'medium' policy and two replay snapshots (hopper)."""
    d = tmp_path_factory.mktemp("policies")
    spec = behavior.network_spec(11, 3, behavior.cpu_config())
    networks = behavior._make_networks(spec)
    params = behavior._param_template(networks, 11)
    behavior.save_policy(d / "hopper_medium", params, spec)
    manifest = {"policies": [{"env": "hopper", "level": "medium", "file": "hopper_medium",
                              "replay_snapshots": [{"file": "hopper_medium", "step": 0, "steps_until_next": 60},
                                                   {"file": "hopper_medium", "step": 60, "steps_until_next": 40}]}]}
    (d / "manifest.json").write_text(json.dumps(manifest))
    return d


def _check_layout(data, env_name: str, cuts=()):
    """Flags, episode boundaries, next observations and qpos/qvel agree with the observations."""
    n = len(data)
    assert data.observations.shape == (n, envs.OBSERVATION_SIZES[env_name])
    assert not np.any(data.terminals & data.timeouts)
    assert data.terminals[-1] or data.timeouts[-1]
    qpos, qvel = data.infos["qpos"], data.infos["qvel"]
    np.testing.assert_allclose(data.observations, np.concatenate([qpos[:, 1:], np.clip(qvel, -10, 10)], axis=1), atol=1e-6)
    ends = data.terminals | data.timeouts
    inner = ~ends[:-1]
    np.testing.assert_array_equal(data.next_observations[:-1][inner], data.observations[1:][inner])
    assert np.all(data.episode_lengths <= T)
    # A timeout is the time limit (or the final cut); a full-length episode never has a terminal.
    lengths, starts = data.episode_lengths, data.episode_starts
    for s, length in zip(starts, lengths):
        last = s + length - 1
        if length == T:
            assert data.timeouts[last] or data.terminals[last]
        elif last != n - 1 and last + 1 not in cuts:
            assert data.terminals[last]


def test_random_dataset_file(tmp_path):
    cfg = generate.GenerateConfig(steps=2 * T, batch_episodes=2, episode_length=T, seed=3)
    data = generate.make_dataset("hopper", "random", cfg)
    assert len(data) == 2 * T
    _check_layout(data, "hopper")
    assert data.terminals.any()  # random hoppers fall within 50 steps
    path = tmp_path / "r.hdf5"
    save_d4rl(data, path)
    back = load_d4rl(path, obs_dim=11, action_dim=3)
    np.testing.assert_array_equal(back.observations, data.observations)
    np.testing.assert_array_equal(back.terminals, data.terminals)
    np.testing.assert_array_equal(back.timeouts, data.timeouts)
    assert back.metadata["dataset"] == "random" and back.metadata["steps"] == 2 * T
    assert set(back.infos) == {"qpos", "qvel"}


@pytest.fixture(scope="module")
def chunk_cache():
    """Compiled chunks shared by the tests of this module (one behaviour-policy compile)."""
    return {}


def test_collect_is_deterministic_and_cuts_at_budget(policy_dir, tmp_path, chunk_cache):
    env = envs.make("hopper", episode_length=T)
    pol = behavior.load_policy(policy_dir / "hopper_medium")
    chunk_fn = generate.cached_chunk_fn(chunk_cache, env, "hopper", pol, T)
    kw = dict(key=jax.random.PRNGKey(0), batch_episodes=2, episode_length=T, chunk_fn=chunk_fn)
    a = generate.collect(env, pol.act, pol.params, 77, **kw)
    b = generate.collect(env, pol.act, pol.params, 77, **kw)
    c = generate.collect(env, pol.act, pol.params, 77, **{**kw, "key": jax.random.PRNGKey(1)})
    assert len(a) == 77
    _check_layout(a, "hopper")
    for k in ("observations", "actions", "rewards", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert not np.array_equal(a.actions, c.actions)
    digests = []
    for name in ("a.hdf5", "b.hdf5"):
        save_d4rl(a if name == "a.hdf5" else b, tmp_path / name)
        digests.append(hashlib.sha256((tmp_path / name).read_bytes()).hexdigest())
    assert digests[0] == digests[1]


def test_replay_follows_snapshot_budgets(policy_dir, chunk_cache):
    cfg = generate.GenerateConfig(steps=10**6, batch_episodes=2, episode_length=T)
    data = generate.make_dataset("hopper", "medium-replay", cfg, policy_dir=policy_dir, chunk_cache=chunk_cache)
    assert len(chunk_cache) == 1  # both snapshots (and the collect test's policy) share one compiled chunk
    assert len(data) == generate.replay_steps("hopper", policy_dir) == 100
    _check_layout(data, "hopper", cuts=(60,))
    assert data.metadata["dataset"] == "medium-replay"


def test_smaller_replay_takes_every_snapshot_in_proportion(policy_dir, chunk_cache):
    # 50 of the schedule's 60 + 40 steps: 30 from the first snapshot, 20 from the second (a plain
    # cap took the first 50 of the first snapshot's slice and none of the later one's).
    cfg = generate.GenerateConfig(steps=50, batch_episodes=2, episode_length=T)
    data = generate.make_dataset("hopper", "medium-replay", cfg, policy_dir=policy_dir, chunk_cache=chunk_cache)
    assert len(data) == 50
    assert data.metadata["policy"].startswith("2 snapshots")
    assert data.timeouts[29] or data.terminals[29]  # the first slice ends after 30 steps
    _check_layout(data, "hopper", cuts=(30,))


def test_missing_policy_is_a_clear_error(policy_dir):
    with pytest.raises(FileNotFoundError, match="no committed hopper expert"):
        generate.make_dataset("hopper", "expert", generate.GenerateConfig(steps=T, episode_length=T), policy_dir=policy_dir)
    with pytest.raises(ValueError, match="unknown dataset"):
        generate.make_dataset("hopper", "bogus")
