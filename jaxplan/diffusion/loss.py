"""Epsilon-prediction training loss of the Decision Diffuser (inpainted first state, CFG dropout)."""

from __future__ import annotations

from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp

from jaxplan.diffusion.schedule import Schedule, q_sample

Params = Any
# apply_fn(params, x [B, H, D], t [B], returns [B, 1] | None, keep_mask [B]) -> eps [B, H, D]
ApplyFn = Callable[..., jax.Array]


def inpaint(x: jax.Array, obs: jax.Array) -> jax.Array:
    """Overwrites the first horizon position of x [B, H, D] with the conditioning state obs [B, D]."""
    return x.at[:, 0].set(obs.astype(x.dtype))


def loss_weights(horizon: int, obs_dim: int) -> jax.Array:
    """Per-element loss weights [H, D]: 0 at the inpainted position 0 (every dim), 1 elsewhere."""
    return jnp.ones((horizon, obs_dim), jnp.float32).at[0].set(0.0)


def noisy_inputs(
    rng: jax.Array, x0: jax.Array, schedule: Schedule, condition_dropout: float
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Training inputs for clean windows x0 [B, H, D]: (x_k inpainted, k [B], noise, keep_mask [B]).

    k ~ U{0..K-1}; x_k = q_sample(x0, k, noise) with x_k[:, 0] = x0[:, 0] (the current state is
    known at test time, so the network always sees it clean); keep_mask ~ Bernoulli(1 - p).
    """
    b = x0.shape[0]
    k_rng, n_rng, m_rng = jax.random.split(rng, 3)
    k = jax.random.randint(k_rng, (b,), 0, schedule.num_steps)
    noise = jax.random.normal(n_rng, x0.shape, x0.dtype)
    x_k = inpaint(q_sample(schedule, x0, k, noise), x0[:, 0])
    keep_mask = jax.random.bernoulli(m_rng, 1.0 - condition_dropout, (b,)).astype(x0.dtype)
    return x_k, k, noise, keep_mask


def diffusion_loss(
    apply_fn: ApplyFn,
    params: Params,
    rng: jax.Array,
    x0: jax.Array,
    returns: Optional[jax.Array],
    schedule: Schedule,
    condition_dropout: float = 0.25,
) -> jax.Array:
    """Denoising loss of one batch.

    Args:
      apply_fn: the U-Net's pure apply, `apply_fn(params, x, t, returns, keep_mask) -> eps`.
      params: network parameters.
      rng: PRNG key for the step, the noise and the condition dropout.
      x0: clean normalised state windows [B, H, D].
      returns: return labels [B, 1] or [B] (None for an unconditional model).
      schedule: DDPM schedule with K steps.
      condition_dropout: probability of dropping the return embedding (classifier-free guidance).
    Returns:
      Scalar: mean over all B*H*D elements of w * (eps_hat - noise)^2, where w = 0 at
      horizon position 0. As in the reference WeightedLoss, zero-weight elements still count
      in the denominator, so the scale is (H - 1) / H of the plain mean over positions 1..H-1.
    """
    b, h, d = x0.shape
    x_k, k, noise, keep_mask = noisy_inputs(rng, x0, schedule, condition_dropout)
    if returns is not None:
        returns = jnp.reshape(returns, (b, 1))
    eps = apply_fn(params, x_k, k, returns, keep_mask)
    return jnp.mean(loss_weights(h, d) * jnp.square(eps - noise))


def make_diffusion_loss(
    apply_fn: ApplyFn, schedule: Schedule, condition_dropout: float = 0.25
) -> Callable[[Params, jax.Array, jax.Array, Optional[jax.Array]], jax.Array]:
    """Binds the network and schedule: returns `loss_fn(params, rng, x0, returns) -> scalar`."""

    def loss_fn(params: Params, rng: jax.Array, x0: jax.Array, returns: Optional[jax.Array]) -> jax.Array:
        return diffusion_loss(apply_fn, params, rng, x0, returns, schedule, condition_dropout)

    return loss_fn
