"""jaxplan.envs.host: a jitted batch policy driving Gymnasium's MuJoCo C env for one episode."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxplan.envs as envs
from jaxplan.envs.host import make_gym_env, run_host_episode


def _pd(params, obs, rng):
    """Hopper PD controller on the joint angles with a gain from params: a deterministic, jittable policy."""
    q, qd = obs[2:5], obs[-3:]
    return jnp.clip(-params * q - 0.1 * qd - obs[1], -1.0, 1.0)


def _gym(name="hopper"):
    return make_gym_env(name)


def test_host_episode_matches_the_mjx_episode_from_its_initial_state(env_fns):
    """Same policy, same initial MuJoCo state: the host episode's return and length are the MJX env's."""
    pol = envs.per_episode_policy(_pd)
    gain = jnp.float32(1.0)
    r = run_host_episode(_gym(), pol, gain, steps=80, seed=3)
    assert 0 < r.length <= 80 and r.step_seconds.shape == r.act_seconds.shape == (r.length,)
    assert np.all(r.act_seconds <= r.step_seconds)  # the policy call's share of each step
    assert r.seconds > 0 and r.compile_seconds > 0
    assert r.terminated != r.truncated

    ref = _gym()
    ref.reset(seed=3)  # the host episode's initial state
    fns = env_fns("hopper")
    state = fns.reset_to(ref.data.qpos.copy(), ref.data.qvel.copy())
    ret, n = 0.0, 0
    for _ in range(80):
        state = fns.step(state, _pd(gain, state.obs, None))
        ret += float(state.reward)
        n += 1
        if bool(state.done):
            break
    assert n == r.length
    assert abs(ret - r.returns) < 1e-2 * n


def test_host_episode_checks_its_inputs():
    pol = envs.per_episode_policy(lambda p, o, k: jnp.full((3,), jnp.nan))
    with pytest.raises(FloatingPointError, match="non-finite action at step 0"):
        run_host_episode(_gym(), pol, None, steps=5)
    with pytest.raises(ValueError, match="steps must be >= 1"):
        run_host_episode(_gym(), pol, None, steps=0)
    with pytest.raises(ValueError, match="valid names"):
        make_gym_env("ant")


def test_host_episode_can_show_the_actor_the_last_reward():
    """reward_in_obs: the actor sees [obs, last reward] (0 after reset), as DT reads it through RewardInObs on MJX."""
    from jaxplan.envs.host import drive_episode

    seen, action = [], np.full(3, 0.2)

    def start(first):  # built twice: the compiling call on seed + 1000, then the timed episode
        seen.clear()

        def act(obs, t):
            seen.append(obs.copy())
            return action[None]
        return act

    r = drive_episode(_gym(), start, steps=6, seed=4, reward_in_obs=True)
    ref = _gym()
    obs, _ = ref.reset(seed=4)
    want_obs, rewards = [obs], []
    for _ in range(r.length):
        obs, rew, *_ = ref.step(action)
        want_obs.append(obs)
        rewards.append(rew)
    assert [o.shape for o in seen] == [(1, 12)] * r.length  # hopper's 11 observations and the reward
    np.testing.assert_allclose([o[0, :-1] for o in seen], np.asarray(want_obs[:r.length], np.float32), atol=1e-6)
    np.testing.assert_allclose([o[0, -1] for o in seen], np.asarray([0.0] + rewards[:r.length - 1], np.float32), atol=1e-6)
    assert r.returns == pytest.approx(sum(rewards))
    plain = []
    drive_episode(_gym(), lambda first: (lambda obs, t: (plain.append(obs), action[None])[1]), steps=2, seed=4)
    assert [o.shape for o in plain] == [(1, 11)] * 3  # off by default (the compiling call's and two steps')
