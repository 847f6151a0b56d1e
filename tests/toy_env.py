"""A tiny brax-style environment (linear point mass) so planner tests compile in seconds."""

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State


class PointMass(Env):
    """x' = x + 0.1 * A a; reward -|x|^2; never terminates; time limit `episode_length`."""

    def __init__(self, episode_length: int = 1000):
        self.episode_length = episode_length
        self.A = jnp.array([[1.0, 0.0], [0.0, 1.0], [1.0, -1.0]])

    observation_size = 3
    action_size = 2
    backend = "toy"

    def reset(self, rng):
        x = jax.random.uniform(rng, (self.observation_size,), minval=-1.0, maxval=1.0)
        zero = jnp.zeros(())
        info = {"step_count": jnp.zeros((), jnp.int32), "terminated": zero, "truncated": zero}
        return State(x, x, zero, zero, {}, info)

    def step(self, state, action):
        x = state.pipeline_state + 0.1 * self.A @ action
        n = state.info["step_count"] + 1
        trunc = jnp.where(n >= self.episode_length, 1.0, 0.0)
        info = dict(state.info, step_count=n, truncated=trunc)
        return state.replace(pipeline_state=x, obs=x, reward=-jnp.sum(x**2), done=trunc, info=info)
