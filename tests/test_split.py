"""jaxplan.planners.split: the host-side decision with the sampler elsewhere is Algorithm 1 unchanged."""

import jax
import numpy as np
import pytest

from jaxplan.data import fit_normalizer
from jaxplan.diffusion import SamplerConfig, make_sampler, make_schedule
from jaxplan.envs.host import make_gym_env, run_host_episode
from jaxplan.nets import EnsembleConfig, UnetConfig, make_ensemble, make_unet, predict
from jaxplan.planners import PlannerConfig, PlannerParams, make_planner
from jaxplan.planners.split import make_split_planner, run_split_episode

H, K, STEPS, D, A = 6, 3, 30, 11, 3


class _Recorder:
    """A Gymnasium env that keeps the actions of its current episode."""

    def __init__(self, env):
        self.env, self.actions = env, []

    def reset(self, **kw):
        self.actions = []
        return self.env.reset(**kw)

    def step(self, a):
        self.actions.append(np.array(a))
        return self.env.step(a)


@pytest.fixture(scope="module")
def hopper_parts():
    sample = make_sampler(
        make_unet(UnetConfig(horizon=H, obs_dim=D, dim=8, dim_mults=(1, 2))).apply,
        make_schedule(K),
        SamplerConfig(horizon=H, obs_dim=D, steps=K),
    )
    ecfg = EnsembleConfig(obs_dim=D, action_dim=A, members=3, hidden=(16,), head="nll")
    obs = np.random.default_rng(0).normal(0, 1, (400, D)).astype(np.float32)
    norm = fit_normalizer("gaussian", obs)
    unet = make_unet(UnetConfig(horizon=H, obs_dim=D, dim=8, dim_mults=(1, 2))).init(jax.random.PRNGKey(0))
    params = PlannerParams(unet, make_ensemble(ecfg).init(jax.random.PRNGKey(1)), norm, norm)
    # A threshold that keeps some plans and drops others: the median uncertainty on random pairs.
    _, u = predict(ecfg, params.ensemble, norm.normalize(obs[:-1]), norm.normalize(obs[1:]))
    return sample, ecfg, params, float(np.median(np.asarray(u)))


def test_split_episode_is_the_one_device_episode(hopper_parts):
    """Same keys, same decisions: the split episode takes the actions and replans of make_planner's host episode."""
    sample, ecfg, params, delta = hopper_parts
    cfg = PlannerConfig(horizon=H, nfe_per_plan=2 * K)
    ref_env, split_env = _Recorder(make_gym_env("hopper", False)), _Recorder(make_gym_env("hopper", False))
    ref = run_host_episode(ref_env, make_planner(sample, ecfg, cfg, delta=delta), params, STEPS, seed=5)
    split = run_split_episode(split_env, make_split_planner(sample, ecfg, cfg), params, delta, STEPS, seed=5)
    assert ref.length == split.length == STEPS
    replans = int(ref.policy_state.replans[0])
    assert STEPS // (H - 1) < replans < STEPS  # the threshold both kept and dropped plans
    assert int(split.policy_state.replans[0]) == replans
    assert int(split.policy_state.steps[0]) == STEPS and int(split.policy_state.sampler_calls) == replans
    # Separate programs may round the ensemble's matmuls differently; a wrong key or plan differs by O(0.1).
    np.testing.assert_allclose(np.stack(split_env.actions), np.stack(ref_env.actions), atol=1e-4)
    np.testing.assert_allclose(split.returns, ref.returns, rtol=1e-4)
    np.testing.assert_allclose(split.policy_state.plan, ref.policy_state.plan, atol=1e-4)
    np.testing.assert_allclose(split.policy_state.last_u, ref.policy_state.last_u, rtol=1e-4)
    assert split.step_seconds.shape == split.act_seconds.shape == (STEPS,) and split.compile_seconds > 0
    assert np.all(split.act_seconds <= split.step_seconds)


def test_split_planner_checks_its_inputs(hopper_parts):
    sample, ecfg, params, _ = hopper_parts
    with pytest.raises(ValueError, match="Ensemble Action only"):
        make_split_planner(sample, ecfg, PlannerConfig(method="dd", horizon=H))
    one = EnsembleConfig(obs_dim=D, action_dim=A, members=1, hidden=(16,), head="nll")
    with pytest.raises(ValueError, match="one ensemble member"):
        make_split_planner(sample, one, PlannerConfig(horizon=H))
    planner = make_split_planner(sample, ecfg, PlannerConfig(horizon=H))
    with pytest.raises(ValueError, match="steps must be >= 1"):
        run_split_episode(make_gym_env("hopper"), planner, params, 0.1, 0)
    with pytest.raises(ValueError, match="one scalar threshold"):
        run_split_episode(make_gym_env("hopper"), planner, params, np.ones(2), 5)
