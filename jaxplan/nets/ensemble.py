"""Deep Ensemble of inverse-dynamics MLPs f(s_t, s_{t+1}) -> a_t with predictive uncertainty.

Members differ only by their random initialisation. Their parameters are one pytree with a
leading member axis M, and every member is evaluated in one `jax.vmap`-fused call.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxplan.nets.mlp import MLP

Params = Any

HEADS = ("mse", "nll")
UNCERTAINTIES = ("variance", "std")


@dataclasses.dataclass(frozen=True)
class EnsembleConfig:
    """Inverse-dynamics ensemble settings; defaults are the EA paper's (5 members, 2x512 ReLU)."""

    obs_dim: int
    action_dim: int
    members: int = 5
    hidden: tuple[int, ...] = (512, 512)
    head: str = "mse"  # "mse": members output mu; "nll": members output (mu, var)
    min_var: float = 1e-6  # floor on NLL variances: var = softplus(raw) + min_var
    uncertainty: str = "variance"  # "variance" (paper's equation) or "std" (reference code)

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        validate_ensemble_config(self)

    def replace(self, **changes) -> "EnsembleConfig":
        """Returns a copy with `changes` applied (the config itself is never mutated)."""
        return dataclasses.replace(self, **changes)


def validate_ensemble_config(config: EnsembleConfig) -> None:
    """Raises ValueError when `config` is not a valid ensemble configuration."""
    if config.obs_dim < 1 or config.action_dim < 1:
        raise ValueError(
            f"EnsembleConfig.obs_dim and action_dim must be >= 1 (got {config.obs_dim}, {config.action_dim})."
        )
    if config.members < 1:
        raise ValueError(f"EnsembleConfig.members must be >= 1 (got {config.members}).")
    if len(config.hidden) == 0 or any(h < 1 for h in config.hidden):
        raise ValueError(f"EnsembleConfig.hidden must be a non-empty tuple of positive widths (got {config.hidden}).")
    if config.head not in HEADS:
        raise ValueError(f"EnsembleConfig.head must be one of {HEADS} (got {config.head!r}).")
    if config.uncertainty not in UNCERTAINTIES:
        raise ValueError(f"EnsembleConfig.uncertainty must be one of {UNCERTAINTIES} (got {config.uncertainty!r}).")
    if not config.min_var > 0:
        raise ValueError(f"EnsembleConfig.min_var must be > 0 (got {config.min_var}).")


class Ensemble(NamedTuple):
    """Pure functions of an inverse-dynamics ensemble (optax-style NamedTuple).

    init(rng) -> params with a leading member axis M on every leaf.
    apply(params, s, s_next) -> (mu [M, ..., A], var [M, ..., A]); var is zeros for the MSE head.
    """

    init: Callable[[jax.Array], Params]
    apply: Callable[[Params, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]


def make_ensemble(config: EnsembleConfig) -> Ensemble:
    """Builds the ensemble's init/apply functions.

    Args:
      config: the ensemble configuration.
    Returns:
      Ensemble(init, apply); see `Ensemble` for the signatures.
    """
    out_dim = config.action_dim * (2 if config.head == "nll" else 1)
    member = MLP(hidden=config.hidden, out_dim=out_dim)
    a_dim = config.action_dim

    def init(rng: jax.Array) -> Params:
        x = jnp.zeros((1, 2 * config.obs_dim), jnp.float32)
        keys = jax.random.split(rng, config.members)
        # vmap over keys: one init per member, stacked on a leading M axis.
        return jax.vmap(lambda k: member.init(k, x))(keys)

    def apply(params: Params, s: jax.Array, s_next: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = jnp.concatenate([s, s_next], axis=-1)
        out = jax.vmap(lambda p: member.apply(p, x))(params)  # [M, ..., out_dim]
        if config.head == "nll":
            mu, raw = out[..., :a_dim], out[..., a_dim:]
            var = jax.nn.softplus(raw) + config.min_var
        else:
            mu, var = out, jnp.zeros_like(out)
        return mu, var

    return Ensemble(init=init, apply=apply)


def member_losses(
    config: EnsembleConfig, params: Params, s: jax.Array, s_next: jax.Array, a: jax.Array
) -> jax.Array:
    """Each member's mean training loss over examples and action dims, shape [M]."""
    mu, var = make_ensemble(config).apply(params, s, s_next)
    a = jnp.broadcast_to(a, mu.shape)
    if config.head == "nll":
        per = 0.5 * jnp.log(var) + jnp.square(a - mu) / (2.0 * var)
    else:
        per = jnp.square(a - mu)
    return per.reshape(per.shape[0], -1).mean(axis=-1)


def ensemble_loss(
    config: EnsembleConfig, params: Params, s: jax.Array, s_next: jax.Array, a: jax.Array
) -> jax.Array:
    """Training loss of the whole ensemble.

    Summing (not averaging) the per-member means gives every member exactly the gradient
    it would get if trained alone, since members share no parameters.

    Args:
      config: the ensemble configuration.
      params: stacked member parameters.
      s, s_next: states [..., obs_dim].
      a: target actions [..., action_dim].
    Returns:
      Scalar loss: sum over members of the member's mean MSE or Gaussian NLL
      (0.5 log var + (a - mu)^2 / (2 var), constant dropped).
    """
    return member_losses(config, params, s, s_next, a).sum()


def ensemble_uncertainty(mu: jax.Array, var: jax.Array, kind: str = "variance", weights: jax.Array | None = None) -> jax.Array:
    """Scalar uncertainty per example from member outputs mu, var [M, ..., A] -> [...].

    total = mean_m var_m + Var_m(mu_m) (population variance); "variance" returns its mean over
    action dims, "std" the mean over action dims of sqrt(total) (for MSE members, var = 0, this
    is the reference code's across-member std of mu). `weights` (broadcastable to mu, e.g. a 0/1
    member mask [M, ..., 1]) takes those means over the members it weights only.
    """
    if kind not in UNCERTAINTIES:
        raise ValueError(f"uncertainty kind must be one of {UNCERTAINTIES} (got {kind!r}).")
    if weights is None:
        total = jnp.mean(var, axis=0) + jnp.var(mu, axis=0)
    else:
        w = jnp.broadcast_to(jnp.asarray(weights, mu.dtype), mu.shape)
        n = jnp.maximum(jnp.sum(w, axis=0), jnp.finfo(mu.dtype).tiny)
        mean_mu = jnp.sum(w * mu, axis=0) / n
        total = jnp.sum(w * var, axis=0) / n + jnp.sum(w * jnp.square(mu - mean_mu), axis=0) / n
    if kind == "std":
        total = jnp.sqrt(total)
    return jnp.mean(total, axis=-1)


def _member_weights(members: jax.Array, batch_shape: tuple[int, ...]) -> jax.Array:
    """A member mask [M] or [..., M] (nonzero = in the ensemble) as weights [M, ..., 1] for outputs [M, *batch_shape, A]."""
    m = jnp.asarray(members, jnp.float32)
    m = jnp.broadcast_to(m, (*batch_shape, m.shape[-1]))
    return jnp.moveaxis((m != 0).astype(jnp.float32), -1, 0)[..., None]


def predict(
    config: EnsembleConfig, params: Params, s: jax.Array, s_next: jax.Array, members: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """Ensemble action and its uncertainty.

    Args:
      config: the ensemble configuration (`uncertainty` picks the variance or std form).
      params: stacked member parameters.
      s: current (observed) states [..., obs_dim].
      s_next: planned next states [..., obs_dim].
      members: optional member mask [M] or [..., M] (nonzero = in the ensemble; per example when
        it has the batch dims): the sub-ensemble of those members, without re-stacking params,
        so several member subsets share one compiled call. None: every member.
    Returns:
      (action_mean [..., A], u [...]): the mean over members of mu, and the scalar
      uncertainty per example (0 for a single MSE member).
    """
    mu, var = make_ensemble(config).apply(params, s, s_next)
    if members is None:
        return jnp.mean(mu, axis=0), ensemble_uncertainty(mu, var, config.uncertainty)
    if jnp.shape(members)[-1] != config.members:
        raise ValueError(f"member mask has {jnp.shape(members)[-1]} entries; the ensemble has {config.members} members")
    w = _member_weights(members, mu.shape[1:-1])
    n = jnp.maximum(jnp.sum(w, axis=0), 1.0)
    return jnp.sum(w * mu, axis=0) / n, ensemble_uncertainty(mu, var, config.uncertainty, w)
