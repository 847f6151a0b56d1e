"""DDPM noise schedule: the cosine beta schedule and every array the forward/reverse process needs."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


def cosine_beta_schedule(num_steps: int, s: float = 0.008, max_beta: float = 0.999) -> np.ndarray:
    """Cosine schedule (Nichol & Dhariwal) as in the Diffuser code: betas [K] float64, clipped at 0.999."""
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1 (got {num_steps}).")
    t = np.arange(num_steps + 1, dtype=np.float64) / num_steps  # K + 1 points in [0, 1]
    ac = np.cos((t + s) / (1.0 + s) * np.pi * 0.5) ** 2
    ac = ac / ac[0]
    betas = 1.0 - ac[1:] / ac[:-1]
    return np.clip(betas, 0.0, max_beta)


class Schedule(NamedTuple):
    """Per-step arrays of a DDPM with K steps (each [K], float32); a pytree, so it can be a jit argument."""

    betas: jax.Array
    alphas_cumprod: jax.Array
    alphas_cumprod_prev: jax.Array
    sqrt_alphas_cumprod: jax.Array
    sqrt_one_minus_alphas_cumprod: jax.Array
    sqrt_recip_alphas_cumprod: jax.Array
    sqrt_recipm1_alphas_cumprod: jax.Array
    posterior_variance: jax.Array
    posterior_log_variance_clipped: jax.Array
    posterior_mean_coef1: jax.Array
    posterior_mean_coef2: jax.Array

    @property
    def num_steps(self) -> int:
        """K, the number of diffusion steps (static: read from the array shape)."""
        return self.betas.shape[0]


def make_schedule(num_steps: int = 100, s: float = 0.008) -> Schedule:
    """Builds the DDPM schedule arrays from the cosine betas.

    Args:
      num_steps: K, the number of diffusion steps (100 in the EA paper).
      s: cosine schedule offset.
    Returns:
      Schedule with float32 arrays, computed in float64 first for accuracy.
    """
    betas = cosine_beta_schedule(num_steps, s)
    alphas = 1.0 - betas
    ac = np.cumprod(alphas)
    ac_prev = np.concatenate([[1.0], ac[:-1]])
    post_var = betas * (1.0 - ac_prev) / (1.0 - ac)
    arrays = dict(
        betas=betas,
        alphas_cumprod=ac,
        alphas_cumprod_prev=ac_prev,
        sqrt_alphas_cumprod=np.sqrt(ac),
        sqrt_one_minus_alphas_cumprod=np.sqrt(1.0 - ac),
        sqrt_recip_alphas_cumprod=np.sqrt(1.0 / ac),
        sqrt_recipm1_alphas_cumprod=np.sqrt(1.0 / ac - 1.0),
        posterior_variance=post_var,
        # The posterior variance is 0 at k = 0; clip before the log as the Diffuser code does.
        posterior_log_variance_clipped=np.log(np.maximum(post_var, 1e-20)),
        posterior_mean_coef1=betas * np.sqrt(ac_prev) / (1.0 - ac),
        posterior_mean_coef2=(1.0 - ac_prev) * np.sqrt(alphas) / (1.0 - ac),
    )
    return Schedule(**{k: jnp.asarray(v, jnp.float32) for k, v in arrays.items()})


def _extract(a: jax.Array, k: jax.Array, ndim: int) -> jax.Array:
    """a[k] reshaped to broadcast against a [B, ...] array of rank `ndim`."""
    return a[k].reshape((-1,) + (1,) * (ndim - 1))


def q_sample(schedule: Schedule, x0: jax.Array, k: jax.Array, noise: jax.Array) -> jax.Array:
    """Forward process sample x_k = sqrt(ac_k) x0 + sqrt(1 - ac_k) noise; k is [B] ints."""
    return (
        _extract(schedule.sqrt_alphas_cumprod, k, x0.ndim) * x0
        + _extract(schedule.sqrt_one_minus_alphas_cumprod, k, x0.ndim) * noise
    )


def predict_start_from_noise(schedule: Schedule, x_k: jax.Array, k: jax.Array, eps: jax.Array) -> jax.Array:
    """x0 estimate from the predicted noise: sqrt(1/ac_k) x_k - sqrt(1/ac_k - 1) eps."""
    return (
        _extract(schedule.sqrt_recip_alphas_cumprod, k, x_k.ndim) * x_k
        - _extract(schedule.sqrt_recipm1_alphas_cumprod, k, x_k.ndim) * eps
    )


def q_posterior(
    schedule: Schedule, x0: jax.Array, x_k: jax.Array, k: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Mean, variance and clipped log variance of q(x_{k-1} | x_k, x0)."""
    mean = (
        _extract(schedule.posterior_mean_coef1, k, x_k.ndim) * x0
        + _extract(schedule.posterior_mean_coef2, k, x_k.ndim) * x_k
    )
    var = _extract(schedule.posterior_variance, k, x_k.ndim)
    log_var = _extract(schedule.posterior_log_variance_clipped, k, x_k.ndim)
    return mean, var, log_var
