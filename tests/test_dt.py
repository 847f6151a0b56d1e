"""Decision Transformer on the CPU with a tiny config: training, causality, segments, policy, checkpoints."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.data import Dataset
from jaxplan.envs import make_rollout
from jaxplan.nets.transformer import GPTConfig, make_dt_network
from jaxplan.planners.dt import DTParams, RewardInObs, make_dt_policy
from jaxplan.training import CheckpointMismatchError, read_log
from jaxplan.training.dt import DTTrainConfig, export_dt, load_dt, make_dt_data, sample_segments, train_dt
from toy_env import PointMass

OBS, ACT = 11, 3  # hopper
TINY = DTTrainConfig(
    env="hopper", layers=1, dim=16, context=4, batch_size=32, learning_rate=3e-3, warmup_steps=1,
    steps=60, steps_per_call=10, checkpoint_every=30,
)


def synthetic_dataset(num_episodes: int = 5, length: int = 12, seed: int = 0) -> Dataset:
    """Episodes with a = tanh(W s) (a learnable policy), reward = -|s|^2, alternately terminated / timed out."""
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(OBS, ACT))
    obs = rng.normal(size=(num_episodes * length, OBS)).astype(np.float32)
    n = len(obs)
    ends = np.arange(1, num_episodes + 1) * length - 1
    terminals, timeouts = np.zeros(n, bool), np.zeros(n, bool)
    terminals[ends[1::2]] = True
    timeouts[ends[0::2]] = True
    return Dataset(
        observations=obs, actions=np.tanh(obs @ w), rewards=-(obs**2).sum(-1),
        terminals=terminals, timeouts=timeouts,
    )


class Toy(PointMass):
    """PointMass with hopper's sizes: x' = x + 0.1 A a, reward -|x|^2."""

    observation_size = OBS
    action_size = ACT

    def __init__(self, episode_length: int):
        super().__init__(episode_length)
        self.A = jnp.asarray(np.random.default_rng(1).normal(size=(OBS, ACT)), jnp.float32)

    def reset(self, rng):
        state = super().reset(rng)
        x = jax.random.uniform(rng, (OBS,), minval=-1.0, maxval=1.0)
        return state.replace(pipeline_state=x, obs=x)


@pytest.fixture(scope="module")
def dataset():
    return synthetic_dataset()


@pytest.fixture(scope="module")
def trained(tmp_path_factory, dataset):
    """A 60-step tiny run: (workdir, final state)."""
    workdir = str(tmp_path_factory.mktemp("dt"))
    return workdir, train_dt(TINY, dataset, workdir, progress=False)


def test_defaults_are_the_papers():
    c = DTTrainConfig()
    assert (c.context, c.layers, c.heads, c.dim, c.dropout, c.batch_size) == (20, 3, 1, 128, 0.1, 64)
    assert (c.learning_rate, c.weight_decay, c.warmup_steps, c.grad_clip, c.rtg_scale) == (1e-4, 1e-4, 10_000, 0.25, 1000.0)
    assert c.normalizer == "gaussian"
    with pytest.raises(ValueError, match="context"):
        DTTrainConfig(context=0)
    with pytest.raises(ValueError, match="heads"):
        DTTrainConfig(dim=10, heads=3)


def test_loss_decreases(trained):
    log = read_log(trained[0])
    assert [r["step"] for r in log] == list(range(10, 70, 10))
    assert log[-1]["loss"] < 0.6 * log[0]["loss"], [r["loss"] for r in log]


def test_causal_and_padding_masks():
    cfg = GPTConfig(obs_dim=OBS, action_dim=ACT, context=4, layers=1, dim=16)
    net = make_dt_network(cfg)
    params = jax.jit(net.init)(jax.random.key(0))
    apply = jax.jit(net.apply)
    rng = np.random.default_rng(1)
    rtg = rng.normal(size=(2, 4)).astype(np.float32)
    states = rng.normal(size=(2, 4, OBS)).astype(np.float32)
    actions = rng.normal(size=(2, 4, ACT)).astype(np.float32)
    ts = np.tile(np.arange(4, dtype=np.int32), (2, 1))
    mask = np.ones((2, 4), bool)

    def edit(x, index, value, add=True):
        y = x.copy()
        y[index] = y[index] + value if add else value
        return y

    base = np.asarray(apply(params, rtg, states, actions, ts, mask))
    assert base.shape == (2, 4, ACT) and np.all(np.abs(base) <= 1)
    # a_1 comes after s_1: changing it leaves predictions 0 and 1 alone, and changes 2.
    moved = apply(params, rtg, states, edit(actions, (slice(None), 1), 1.0), ts, mask)
    np.testing.assert_array_equal(moved[:, :2], base[:, :2])
    assert not np.allclose(moved[:, 2], base[:, 2])
    moved = apply(params, edit(rtg, (slice(None), 3), 1.0), edit(states, (slice(None), 2), 1.0), actions, ts, mask)
    np.testing.assert_array_equal(moved[:, :2], base[:, :2])
    # Left padding: whatever the padded slots hold, real steps' predictions are the same.
    pad = edit(mask, (slice(None), slice(0, 2)), False, add=False)
    first = (slice(None), slice(0, 2))
    a = apply(params, rtg, states, actions, ts, pad)
    b = apply(
        params, edit(rtg, first, 9.0, False), edit(states, first, -5.0, False), edit(actions, first, 3.0, False),
        edit(ts, first, 7, False), pad,
    )
    np.testing.assert_allclose(a[:, 2:], b[:, 2:], atol=1e-6)
    assert np.isfinite(np.asarray(b)).all()


def test_segments_pad_at_episode_starts(dataset):
    from jaxplan.data import fit_normalizer

    data = make_dt_data(TINY, dataset, fit_normalizer("gaussian", dataset.observations))
    seg = jax.jit(sample_segments, static_argnums=(2, 3))(data, jax.random.key(0), 256, 4)
    t_last = np.asarray(seg.timesteps[:, -1])
    # The real steps of a segment are its last min(t + 1, K) ones, with consecutive timesteps.
    np.testing.assert_array_equal(np.asarray(seg.mask).sum(1), np.minimum(t_last + 1, 4))
    ts = np.where(seg.mask, seg.timesteps, -1)
    for row, m in zip(ts, np.asarray(seg.mask)):
        np.testing.assert_array_equal(np.diff(row[m]), 1)
    # Return-to-go of step 0 is the episode's return (scaled).
    np.testing.assert_allclose(data.rtg[0], dataset.episode_returns[0] / TINY.rtg_scale, rtol=1e-5)
    np.testing.assert_allclose(data.rtg[11], dataset.rewards[11] / TINY.rtg_scale, rtol=1e-5)


@pytest.fixture(scope="module")
def rollout_result(trained):
    config, params, normalizer = load_dt(trained[0])
    env = RewardInObs(Toy(episode_length=6))
    policy = make_dt_policy(config, target_return=0.0)
    run = make_rollout(env, policy, num_steps=8, keep_trajectory=True)
    dt_params = DTParams(params, normalizer, target_return=jnp.array([10.0, 0.0, -5.0]))
    return run(jax.random.key(0), 3, dt_params), (config, params, normalizer)


def test_policy_in_rollout(rollout_result):
    res, _ = rollout_result
    traj = res.trajectory
    assert traj["actions"].shape == (8, 3, ACT) and traj["observations"].shape == (8, 3, OBS + 1)
    assert np.isfinite(np.asarray(traj["actions"])).all() and np.all(np.abs(np.asarray(traj["actions"])) <= 1)
    np.testing.assert_array_equal(res.lengths, [6, 6, 6])
    st = res.policy_state
    # R_t = target - rewards so far: after the last step the policy has seen rewards 0..4 (the
    # 6th reward arrives with the observation of a step the finished episode never takes).
    rewards = np.asarray(traj["rewards"])
    seen = rewards[:5].sum(0)
    np.testing.assert_allclose(st.returns_to_go, np.array([10.0, 0.0, -5.0]) - seen, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(st.t, [6, 6, 6])
    np.testing.assert_array_equal(st.timesteps[0], [2, 3, 4, 5])
    assert bool(st.mask.all())


def test_policy_first_action_is_a_padded_context(rollout_result):
    res, (config, params, normalizer) = rollout_result
    obs0 = np.asarray(normalizer.normalize(res.trajectory["observations"][0, :, :OBS]))
    k = config.context
    states = np.zeros((3, k, OBS), np.float32)
    states[:, -1] = obs0
    rtg = np.zeros((3, k), np.float32)
    rtg[:, -1] = np.array([10.0, 0.0, -5.0]) / config.rtg_scale
    mask = np.zeros((3, k), bool)
    mask[:, -1] = True
    apply = jax.jit(make_dt_network(config.gpt_config).apply)
    want = apply(params, rtg, states, np.zeros((3, k, ACT), np.float32), np.zeros((3, k), np.int32), mask)[:, -1]
    np.testing.assert_allclose(res.trajectory["actions"][0], want, atol=1e-5)


def test_policy_needs_reward_in_obs(trained):
    config, params, normalizer = load_dt(trained[0])
    policy = make_dt_policy(config, 0.0)
    with pytest.raises(ValueError, match="RewardInObs"):
        policy.init(DTParams(params, normalizer), jnp.zeros((2, OBS)), jax.random.split(jax.random.key(0), 2))


def test_export_round_trip(trained, tmp_path):
    workdir, state = trained
    config, params, normalizer = load_dt(workdir)
    assert config == TINY
    jax.tree.map(np.testing.assert_array_equal, params, state.params)
    path = str(tmp_path / "dt.msgpack")
    assert export_dt(workdir, path) > 0
    config2, params2, normalizer2 = load_dt(path)
    assert config2 == TINY
    jax.tree.map(np.testing.assert_array_equal, params2, params)
    np.testing.assert_array_equal(normalizer2.mean, normalizer.mean)
    np.testing.assert_array_equal(normalizer2.std, normalizer.std)


def test_resume_is_exact(trained, dataset, tmp_path):
    workdir = str(tmp_path / "resume")
    train_dt(TINY.replace(steps=30), dataset, workdir, progress=False)
    resumed = train_dt(TINY, dataset, workdir, progress=False)
    assert int(resumed.step) == 60
    jax.tree.map(np.testing.assert_array_equal, resumed.params, trained[1].params)
    with pytest.raises(CheckpointMismatchError):
        train_dt(TINY.replace(dim=32, steps=90), dataset, workdir, progress=False)
