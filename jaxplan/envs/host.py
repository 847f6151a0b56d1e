"""One episode on the host's MuJoCo C (Gymnasium's v4 env, the one D4RL used) with a jitted batch policy.

The paper's setting for its timings: the physics on the CPU, the networks on the accelerator.
At B = 1 an MJX step on a GPU is a few milliseconds of kernel-launch latency (docs/benchmarks.md)
where MuJoCo C takes about 0.1 ms, so one latency-bound episode runs faster this way; batches
of episodes belong on MJX (`jaxplan.envs.make_rollout`). The policy is any batch `Policy` of
this package (DD, Static, Ensemble Action, DT) run with a batch of one: its step is jitted
once, and at B = 1 the planner's batch-level "any episode needs a plan" condition is the
episode's own decision, so a step without a plan runs no denoiser here either.
"""

from __future__ import annotations

import time
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.envs.rollout import Policy

GYMNASIUM_IDS = {"hopper": "Hopper-v4", "walker2d": "Walker2d-v4"}


class HostEpisode(NamedTuple):
    """Outcome and timing of one host-stepped episode."""

    returns: float  # sum of rewards until the episode ended
    length: int  # env steps taken
    terminated: bool  # ended by the task's termination
    truncated: bool  # ended by the step limit
    seconds: float  # wall-clock of the steps (compile excluded)
    compile_seconds: float  # the first, compiling calls of init and step (another observation)
    step_seconds: np.ndarray  # [length] wall-clock of each step: policy call + env step
    policy_state: Any  # the policy's final state (a batch of one); None from drive_episode
    act_seconds: Optional[np.ndarray] = None  # [length] the policy call's share of each step (action back on the host)


def make_gym_env(name: str, terminate_when_unhealthy: bool = True):
    """Gymnasium's MuJoCo C environment for `name` (Hopper-v4 / Walker2d-v4), without its time limit."""
    if name not in GYMNASIUM_IDS:
        raise ValueError(f"unknown environment {name!r}; valid names: {sorted(GYMNASIUM_IDS)}")
    import warnings

    import gymnasium as gym

    with warnings.catch_warnings():  # "Hopper-v4 is out of date": v4 is D4RL's (v5 changed the reward)
        warnings.simplefilter("ignore")
        return gym.make(GYMNASIUM_IDS[name], terminate_when_unhealthy=terminate_when_unhealthy).unwrapped


Actor = Callable[[np.ndarray, int], Any]  # (observation [1, D], step index) -> action [1, A]


def drive_episode(gym_env, start: Callable[[np.ndarray], Actor], steps: int, seed: int = 0,
                  reward_in_obs: bool = False) -> HostEpisode:
    """Step `gym_env` for at most `steps` steps with the actor `start(first observation)` returns.

    The actor is first built and called once on the first observation of seed + 1000 (compiling
    what it calls: `compile_seconds`), then built afresh for the timed episode of `seed`. The
    result's `policy_state` is None: the caller reads its actor's own state. `reward_in_obs`: the
    actor sees ``[obs, last reward]`` (0 after reset), as `jaxplan.planners.dt.RewardInObs` gives DT on MJX.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")

    def obs_of(o, last_reward: float = 0.0) -> np.ndarray:
        o = np.asarray(o, np.float32)
        return (np.append(o, np.float32(last_reward)) if reward_in_obs else o)[None]

    t0 = time.perf_counter()
    obs, _ = gym_env.reset(seed=seed + 1000)
    np.asarray(start(obs_of(obs))(obs_of(obs), 0))
    compile_s = time.perf_counter() - t0

    obs, _ = gym_env.reset(seed=seed)
    act = start(obs_of(obs))
    times, act_times, ret, terminated, n, reward = [], [], 0.0, False, 0, 0.0
    t_start = time.perf_counter()
    for t in range(steps):
        t_step = time.perf_counter()
        action = np.asarray(act(obs_of(obs, reward), t)[0], np.float64)  # waits for the device
        act_times.append(time.perf_counter() - t_step)
        if not np.all(np.isfinite(action)):
            raise FloatingPointError(f"the policy returned a non-finite action at step {t}: {action}")
        obs, reward, terminated, _, _ = gym_env.step(action)
        times.append(time.perf_counter() - t_step)
        ret += float(reward)
        n = t + 1
        if terminated:
            break
    seconds = time.perf_counter() - t_start
    return HostEpisode(ret, n, bool(terminated), not terminated and n == steps, seconds, compile_s, np.asarray(times), None,
                       np.asarray(act_times))


def run_host_episode(gym_env, policy: Policy, params: Any, steps: int, seed: int = 0,
                     reward_in_obs: bool = False) -> HostEpisode:
    """Run one episode of at most `steps` steps: the jitted policy acts, `gym_env` steps on the host.

    `reward_in_obs`: the policy sees ``[obs, last reward]``, as DT's policy needs (`RewardInObs` on MJX)."""
    init = jax.jit(policy.init)

    @jax.jit
    def step(params, st, obs, key, t):  # one key per step, derived on the device from the step index
        return policy.step(params, st, obs, jnp.ones((1,), bool), jax.random.fold_in(key, t)[None])

    key_init, key_steps = jax.random.split(jax.random.PRNGKey(seed))
    init_keys = jax.random.split(key_init, 1)
    state = {}

    def start(obs: np.ndarray) -> Actor:
        state["st"] = jax.block_until_ready(init(params, obs, init_keys))

        def act(obs: np.ndarray, t: int) -> np.ndarray:
            a, state["st"] = step(params, state["st"], obs, key_steps, np.int32(t))
            return np.asarray(a)  # one copy to the host; indexing the jax array would run an op per step

        return act

    ep = drive_episode(gym_env, start, steps, seed, reward_in_obs)
    return ep._replace(policy_state=jax.block_until_ready(state["st"]))
