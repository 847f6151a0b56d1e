"""jaxplan's MJX Hopper/Walker2d against Gymnasium's CPU MuJoCo v4 environments (D4RL's XML and reward)."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.envs.host import make_gym_env

TOL = {"hopper": 1e-3, "walker2d": 3e-3}


def _drive(name, env_fns, controller, steps, seed):
    """Step both simulators from one initial state with the same actions; return per-step errors."""
    ref = make_gym_env(name)
    fns = env_fns(name)
    rng = np.random.default_rng(seed)
    ref.reset(seed=seed)
    qpos = ref.init_qpos + rng.uniform(-5e-3, 5e-3, ref.model.nq)
    qvel = ref.init_qvel + rng.uniform(-5e-3, 5e-3, ref.model.nv)
    ref.set_state(qpos, qvel)
    obs_ref = ref._get_obs()
    state = fns.reset_to(qpos, qvel)
    np.testing.assert_allclose(np.asarray(state.obs), obs_ref, atol=1e-6)
    rows = []
    for t in range(steps):
        action = controller(obs_ref, t, rng)
        obs_ref, r_ref, term_ref, _, _ = ref.step(action)
        state = fns.step(state, jnp.asarray(action, jnp.float32))
        rows.append(
            (
                float(np.abs(np.asarray(state.obs) - obs_ref).max()),
                abs(float(state.reward) - r_ref),
                bool(state.info["terminated"]),
                bool(term_ref),
            )
        )
        if term_ref or bool(state.info["terminated"]):
            break
    return rows


def _pd(nu):
    """A PD controller on the joint angles plus a sinusoidal drive: long episodes with contacts."""

    def ctrl(obs, t, rng):
        q, qd = obs[2 : 2 + nu], obs[-nu:]
        drive = 0.1 * np.sin(0.2 * t + np.arange(nu))
        return np.clip(-1.0 * q - 0.1 * qd - obs[1] + drive, -1.0, 1.0)

    return ctrl


def _random(nu):
    def ctrl(obs, t, rng):
        return rng.uniform(-1.0, 1.0, nu)

    return ctrl


@pytest.mark.parametrize("name", ["hopper", "walker2d"])
def test_parity_closed_loop_250_steps(name, env_fns):
    nu = env_fns(name).env.action_size
    rows = _drive(name, env_fns, _pd(nu), steps=250, seed=0)
    assert len(rows) >= 200, f"episode ended after {len(rows)} steps; the test needs >= 200"
    obs_err, rew_err, term, term_ref = map(np.array, zip(*rows))
    assert obs_err.max() < TOL[name], obs_err.max()
    assert rew_err.max() < 1e-2, rew_err.max()
    assert np.array_equal(term, term_ref)


@pytest.mark.parametrize("name", ["hopper", "walker2d"])
@pytest.mark.parametrize("seed", [1, 2])
def test_parity_random_actions_until_termination(name, env_fns, seed):
    nu = env_fns(name).env.action_size
    rows = _drive(name, env_fns, _random(nu), steps=1000, seed=seed)
    obs_err, rew_err, term, term_ref = map(np.array, zip(*rows))
    assert term_ref[-1], "random actions should make the reference terminate"
    assert obs_err.max() < TOL[name], obs_err.max()
    assert rew_err.max() < 1e-2, rew_err.max()
    # Both terminate, and on the same step.
    assert np.array_equal(term, term_ref)
