"""Ensemble Action for one host-stepped episode, split across two devices.

`jaxplan.envs.host.run_host_episode` calls one jitted planner step per env step on one device.
On a GPU, a B = 1 step without a plan is mostly the cost of calling the accelerator at all
(session 13, H100: 3.0 ms median per planless step, where a Gymnasium step takes ~0.1 ms and the
ensemble's arithmetic is ~1.4M multiply-adds). Here the replanning decision and the action (the
inverse-dynamics ensemble, 5 MB of weights) run on the host CPU next to MuJoCo C, and the
accelerator is called only to sample a plan: Algorithm 1 unchanged, the same keys, the same
counters as `make_planner`'s B = 1 step, so on one device both give the same episode
(`tests/test_split.py`). A plan crosses the devices twice per replan (the observation out, the
[H, D] plan back), a few kilobytes.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.envs.host import HostEpisode, drive_episode
from jaxplan.nets.ensemble import EnsembleConfig
from jaxplan.planners.ensemble_action import PlannerConfig, PlannerParams, PlannerState, plan_action


class SplitPlanner(NamedTuple):
    """The two jitted halves of a B = 1 Ensemble Action step and the devices they run on."""

    decide: Callable  # (ensemble, normalizer, obs [1, D], plan [1, H, D], index [1]) -> (action [1, A], u [1])
    replan: Callable  # (unet, diffuser normalizer, key, t, obs [1, D]) -> plan [1, H, D] (raw units)
    decide_device: Any  # where decide and its weights live (the host CPU)
    plan_device: Any  # where replan and the U-Net live (the accelerator)
    config: PlannerConfig


def make_split_planner(
    sample_fn: Callable[[Any, jax.Array, jax.Array, jax.Array], jax.Array],
    ensemble_config: EnsembleConfig,
    config: PlannerConfig,
    decide_device: Any = None,
    plan_device: Any = None,
) -> SplitPlanner:
    """Ensemble Action's decision on `decide_device` (default the first CPU) and its sampler on `plan_device` (default jax's default device)."""
    if config.method != "ensemble_action":
        raise ValueError(f"a split planner runs Ensemble Action only, got method {config.method!r}")
    if ensemble_config.members == 1:
        raise ValueError("with one ensemble member Ensemble Action replans every step (DD): nothing to split")
    decide_device = decide_device or jax.devices("cpu")[0]
    plan_device = plan_device or jax.devices()[0]

    def decide(ensemble, normalizer, obs, plan, index):
        return plan_action(ensemble_config, ensemble, normalizer, obs, plan, index)

    def replan(unet, normalizer, key, t, obs):  # the key make_planner's host episode uses at step t
        keys = jax.random.fold_in(key, t)[None]
        return normalizer.unnormalize(sample_fn(unet, keys, normalizer.normalize(obs), config.target_return))

    return SplitPlanner(jax.jit(decide), jax.jit(replan), decide_device, plan_device, config)


def run_split_episode(
    gym_env, planner: SplitPlanner, params: PlannerParams, delta: float, steps: int, seed: int = 0
) -> HostEpisode:
    """One Ensemble Action episode of at most `steps` steps on `gym_env`: decisions on the host, plans on the accelerator.

    Keys, thresholds and counters are those of `run_host_episode` with `make_planner`'s policy.
    """
    if np.ndim(delta) != 0:
        raise ValueError(f"a split episode takes one scalar threshold, got shape {np.shape(delta)}")
    if params.members is not None:
        raise ValueError("a split episode decides with the whole ensemble: pick members with params.ensemble, not params.members")
    if params.target_return is not None:
        raise ValueError("a split episode plans at its PlannerConfig's target_return: build the split planner with that config, not params.target_return")
    h = planner.config.horizon
    on_cpu = lambda x: jax.device_put(x, planner.decide_device)  # noqa: E731
    on_acc = lambda x: jax.device_put(x, planner.plan_device)  # noqa: E731
    ens, enorm = on_cpu(params.ensemble), on_cpu(params.ensemble_normalizer)
    unet, dnorm = on_acc(params.unet), on_acc(params.diffuser_normalizer)
    _, key_steps = jax.random.split(jax.random.PRNGKey(seed))  # as run_host_episode
    key_steps = on_acc(key_steps)
    delta = np.float32(delta)
    st = {}  # the episode's plan, index in it, replans and last uncertainty

    def start(obs: np.ndarray):
        st.update(plan=on_cpu(np.zeros((1, h, obs.shape[1]), np.float32)), index=h, replans=0, last_u=0.0)

        def decide(obs: np.ndarray, index: int) -> tuple[np.ndarray, float]:
            # Host arrays (obs, index) follow the committed weights onto their device. Both outputs come
            # back through np.asarray, a view of the CPU buffer: jax.device_get of the pair cost 66 us
            # per step against 14 on a 2-core AMD EPYC (session 45), and no jax op runs per step.
            action, u = planner.decide(ens, enorm, obs, st["plan"], np.full((1,), index, np.int32))
            return np.asarray(action), float(np.asarray(u)[0])

        def act(obs: np.ndarray, t: int) -> np.ndarray:
            need = st["index"] >= h
            if not need:
                action, u = decide(obs, st["index"])
                need = not (u < delta)  # NaN u also replans
            if need:
                st["plan"] = on_cpu(planner.replan(unet, dnorm, key_steps, np.int32(t), obs))
                st["index"], st["replans"] = 1, st["replans"] + 1
                action, u = decide(obs, 1)
            st["index"], st["last_u"] = st["index"] + 1, u
            return action

        return act

    ep = drive_episode(gym_env, start, steps, seed)
    i32 = lambda v: jnp.full((1,), v, jnp.int32)  # noqa: E731
    state = PlannerState(
        plan=st["plan"],
        index=i32(st["index"]),
        delta=jnp.full((1,), delta, jnp.float32),
        steps=i32(ep.length),
        replans=i32(st["replans"]),
        last_u=jnp.full((1,), st["last_u"], jnp.float32),
        sampler_calls=jnp.asarray(st["replans"], jnp.int32),
        sampler_rows=jnp.asarray(st["replans"], jnp.int32),
    )
    return ep._replace(policy_state=state)
