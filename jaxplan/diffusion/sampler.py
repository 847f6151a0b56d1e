"""DDPM reverse-process sampler with inpainting and classifier-free guidance, as one lax.scan."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp

from jaxplan.diffusion.loss import ApplyFn, inpaint
from jaxplan.diffusion.schedule import Schedule, predict_start_from_noise, q_posterior

Params = Any
SampleFn = Callable[[Params, jax.Array, jax.Array, jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """Sampling settings; defaults are the EA paper's (K = 100, w = 1.2, noise scale 0.5)."""

    horizon: int
    obs_dim: int
    steps: int = 100  # K; must equal the schedule's length
    guidance_w: Optional[float] = 1.2  # None: one conditional pass per step, no guidance
    temperature: float = 0.5  # scale of the initial noise and of every step's noise
    clip_denoised: bool = True  # clip the x0 estimate to the normaliser's range [-1, 1]

    def __post_init__(self):
        if self.horizon < 1 or self.obs_dim < 1 or self.steps < 1:
            raise ValueError(
                f"SamplerConfig.horizon, obs_dim and steps must be >= 1 "
                f"(got {self.horizon}, {self.obs_dim}, {self.steps})."
            )
        if self.temperature < 0:
            raise ValueError(f"SamplerConfig.temperature must be >= 0 (got {self.temperature}).")

    def replace(self, **changes) -> "SamplerConfig":
        """Returns a copy with `changes` applied (the config itself is never mutated)."""
        return dataclasses.replace(self, **changes)


def nfe_per_plan(config: SamplerConfig) -> int:
    """Network function evaluations per example per plan: K, times 2 with guidance.

    With guidance both passes are fused into one batched call of size 2B, so the number of
    *calls* is K either way; this counts evaluations, the unit of the paper's "saved NFE".
    """
    return config.steps * (1 if config.guidance_w is None else 2)


def make_sampler(apply_fn: ApplyFn, schedule: Schedule, config: SamplerConfig) -> SampleFn:
    """Builds a pure, jittable plan sampler.

    Args:
      apply_fn: the U-Net's pure apply, `apply_fn(params, x, t, returns, keep_mask) -> eps`.
      schedule: DDPM schedule; its length must equal `config.steps`.
      config: sampler settings.
    Returns:
      `sample(params, rng, obs, target_return) -> plan` where obs is [B, obs_dim] (already
      normalised), target_return is a scalar or [B], and plan is [B, horizon, obs_dim] with
      plan[:, 0] == obs exactly. Works for any B (shapes are taken from obs at trace time).
      `rng` is one key, or one key per example ([B] typed keys or [B, 2] raw keys).
    """
    if schedule.num_steps != config.steps:
        raise ValueError(
            f"schedule has {schedule.num_steps} steps but SamplerConfig.steps={config.steps}; build "
            f"the schedule with make_schedule({config.steps})."
        )
    w = config.guidance_w
    temp = config.temperature

    def eps_fn(params: Params, x: jax.Array, k: jax.Array, returns: jax.Array) -> jax.Array:
        """Guided noise estimate for x [B, H, D] at steps k [B]."""
        b = x.shape[0]
        if w is None:
            return apply_fn(params, x, k, returns, jnp.ones((b,), x.dtype))
        # Both CFG passes in ONE batched call: first half conditional, second unconditional.
        keep = jnp.concatenate([jnp.ones((b,), x.dtype), jnp.zeros((b,), x.dtype)])
        eps = apply_fn(
            params,
            jnp.concatenate([x, x]),
            jnp.concatenate([k, k]),
            jnp.concatenate([returns, returns]),
            keep,
        )
        eps_c, eps_u = eps[:b], eps[b:]
        return eps_u + w * (eps_c - eps_u)

    def sample(params: Params, rng: jax.Array, obs: jax.Array, target_return: jax.Array) -> jax.Array:
        obs = jnp.asarray(obs, jnp.float32)
        b = obs.shape[0]
        returns = jnp.broadcast_to(jnp.reshape(jnp.asarray(target_return, jnp.float32), (-1,)), (b,))[:, None]
        shape = (config.horizon, config.obs_dim)
        if _is_key_batch(rng, b):
            # One key per example: each plan depends on its own key only, whatever else is in
            # the batch (so a planner may sample any sub-batch of episodes and get the same plans).
            pair = jax.vmap(jax.random.split)(rng)
            x = temp * jax.vmap(lambda k: jax.random.normal(k, shape, jnp.float32))(pair[:, 0])
            keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, config.steps))(pair[:, 1]), 0, 1)
            draw = lambda key, like: jax.vmap(lambda k: jax.random.normal(k, shape, like.dtype))(key)
        else:
            init_rng, steps_rng = jax.random.split(rng)
            x = temp * jax.random.normal(init_rng, (b,) + shape, jnp.float32)
            keys = jax.random.split(steps_rng, config.steps)
            draw = lambda key, like: jax.random.normal(key, like.shape, like.dtype)
        x = inpaint(x, obs)

        def step(x: jax.Array, inputs: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, None]:
            k, key = inputs
            kb = jnp.full((b,), k, jnp.int32)
            eps = eps_fn(params, x, kb, returns)
            x0 = predict_start_from_noise(schedule, x, kb, eps)
            if config.clip_denoised:
                x0 = jnp.clip(x0, -1.0, 1.0)
            mean, _, log_var = q_posterior(schedule, x0, x, kb)
            noise = temp * draw(key, x)
            # No noise on the final step (k == 0): the plan is the posterior mean.
            nonzero = (k > 0).astype(x.dtype)
            x = mean + nonzero * jnp.exp(0.5 * log_var) * noise
            return inpaint(x, obs), None

        ks = jnp.arange(config.steps - 1, -1, -1, dtype=jnp.int32)
        x, _ = jax.lax.scan(step, x, (ks, keys))
        return x

    return sample


def _is_key_batch(rng: jax.Array, batch: int) -> bool:
    """True when `rng` holds one PRNG key per example (typed [B] keys or raw [B, 2] keys)."""
    if jax.dtypes.issubdtype(rng.dtype, jax.dtypes.prng_key):
        return rng.ndim == 1 and rng.shape[0] == batch
    return rng.ndim == 2 and rng.shape[0] == batch
