"""Decision Transformer (Chen et al. 2021): a small causal GPT over (return-to-go, state, action) tokens.

A port of the reference ``decision_transformer/models/decision_transformer.py`` (gym
experiments): each of R_t, s_t, a_t is embedded by its own linear layer plus a learned
embedding of the episode timestep t (the only position information: the reference removes
GPT-2's positional embeddings), the 3K tokens are interleaved (R_1, s_1, a_1, R_2, ...),
layer-normed and passed through pre-LN GPT-2 blocks under a causal mask; a_t is predicted from
the s_t token by a linear layer and tanh.

Padding: ``mask [B, K]`` marks real steps (False = padding, at the start of a context). Padded
tokens are masked out as attention keys, so what they hold never reaches a real token's output;
a padded query keeps finite outputs (flax masks with the dtype's minimum, not -inf), so no NaN
ever appears and the padding's outputs are simply ignored by the loss and the policy.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp

Params = Any

__all__ = ["GPTConfig", "DecisionTransformer", "DTNetwork", "make_dt_network", "dummy_dt_inputs"]

ACTIVATIONS = {"relu": nn.relu, "gelu": nn.gelu}


@dataclasses.dataclass(frozen=True)
class GPTConfig:
    """Decision Transformer network; defaults are the DT paper's gym settings (3 x 128, 1 head, K=20)."""

    obs_dim: int
    action_dim: int
    context: int = 20  # K steps, 3K tokens
    layers: int = 3
    heads: int = 1
    dim: int = 128
    dropout: float = 0.1  # embedding, attention-weight and residual dropout, as GPT-2's pdrops
    max_ep_len: int = 1000  # size of the timestep embedding table (timesteps are clipped below it)
    mlp_ratio: int = 4  # GPT-2's n_inner = 4 * dim
    activation: str = "relu"  # the reference's gym runs use relu

    def __post_init__(self):
        for name in ("obs_dim", "action_dim", "context", "layers", "heads", "dim", "max_ep_len", "mlp_ratio"):
            if getattr(self, name) < 1:
                raise ValueError(f"GPTConfig.{name} must be >= 1 (got {getattr(self, name)}).")
        if self.dim % self.heads:
            raise ValueError(f"GPTConfig.heads={self.heads} must divide dim={self.dim}.")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"GPTConfig.dropout must be in [0, 1) (got {self.dropout}).")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"GPTConfig.activation must be one of {sorted(ACTIVATIONS)} (got {self.activation!r}).")

    def replace(self, **changes) -> "GPTConfig":
        """Returns a copy with ``changes`` applied (the config itself is never mutated)."""
        return dataclasses.replace(self, **changes)


def _dense(features: int, name: Optional[str] = None) -> nn.Dense:
    """Dense with GPT-2's N(0, 0.02) initialisation."""
    return nn.Dense(features, kernel_init=nn.initializers.normal(0.02), name=name)


class Block(nn.Module):
    """A pre-LN GPT-2 block: x + attn(ln(x)), then x + mlp(ln(x))."""

    config: GPTConfig

    @nn.compact
    def __call__(self, x: jax.Array, mask: jax.Array, deterministic: bool) -> jax.Array:
        c = self.config
        h = nn.MultiHeadDotProductAttention(
            num_heads=c.heads,
            qkv_features=c.dim,
            out_features=c.dim,
            dropout_rate=c.dropout,
            kernel_init=nn.initializers.normal(0.02),
        )(nn.LayerNorm(epsilon=1e-5)(x), mask=mask, deterministic=deterministic)
        x = x + nn.Dropout(c.dropout)(h, deterministic=deterministic)
        h = _dense(c.mlp_ratio * c.dim)(nn.LayerNorm(epsilon=1e-5)(x))
        h = _dense(c.dim)(ACTIVATIONS[c.activation](h))
        return x + nn.Dropout(c.dropout)(h, deterministic=deterministic)


class DecisionTransformer(nn.Module):
    """``(rtg [B,K], states [B,K,D], actions [B,K,A], timesteps [B,K], mask [B,K]) -> actions [B,K,A]``.

    Output k is the action predicted from the s_k token: it depends on R_{<=k}, s_{<=k} and
    a_{<k} of the real (unmasked) steps only.
    """

    config: GPTConfig

    @nn.compact
    def __call__(
        self,
        rtg: jax.Array,
        states: jax.Array,
        actions: jax.Array,
        timesteps: jax.Array,
        mask: jax.Array,
        deterministic: bool = True,
    ) -> jax.Array:
        c = self.config
        b, k = rtg.shape
        time = nn.Embed(c.max_ep_len, c.dim, embedding_init=nn.initializers.normal(0.02), name="embed_timestep")(
            jnp.clip(timesteps, 0, c.max_ep_len - 1)
        )
        r = _dense(c.dim, "embed_return")(rtg[..., None]) + time
        s = _dense(c.dim, "embed_state")(states) + time
        a = _dense(c.dim, "embed_action")(actions) + time
        x = jnp.stack([r, s, a], axis=2).reshape(b, 3 * k, c.dim)  # R_1, s_1, a_1, R_2, ...
        x = nn.LayerNorm(epsilon=1e-5, name="embed_ln")(x)
        x = nn.Dropout(c.dropout)(x, deterministic=deterministic)
        tokens = jnp.repeat(mask.astype(bool), 3, axis=1)  # [B, 3K]
        # Causal, and padded tokens are never attended to (as keys); GPT-2's attention_mask.
        attn_mask = nn.combine_masks(
            nn.make_causal_mask(tokens), nn.make_attention_mask(jnp.ones_like(tokens), tokens)
        )
        for i in range(c.layers):
            x = Block(c, name=f"block_{i}")(x, attn_mask, deterministic)
        x = nn.LayerNorm(epsilon=1e-5, name="ln_f")(x)
        state_tokens = x.reshape(b, k, 3, c.dim)[:, :, 1]
        return jnp.tanh(_dense(c.action_dim, "predict_action")(state_tokens))


class DTNetwork(NamedTuple):
    """init/apply pair of a Decision Transformer (brax's network-factory habit)."""

    init: Callable[..., Params]
    apply: Callable[..., jax.Array]
    module: DecisionTransformer


def dummy_dt_inputs(config: GPTConfig, batch: int = 1) -> tuple[jax.Array, ...]:
    """Zero inputs (rtg, states, actions, timesteps, mask) of one context, for init / eval_shape."""
    k = config.context
    return (
        jnp.zeros((batch, k), jnp.float32),
        jnp.zeros((batch, k, config.obs_dim), jnp.float32),
        jnp.zeros((batch, k, config.action_dim), jnp.float32),
        jnp.zeros((batch, k), jnp.int32),
        jnp.ones((batch, k), bool),
    )


def make_dt_network(config: GPTConfig) -> DTNetwork:
    """Builds the Decision Transformer.

    Args:
      config: the network configuration.
    Returns:
      DTNetwork with ``init(rng) -> params`` and
      ``apply(params, rtg, states, actions, timesteps, mask, dropout_rng=None) -> actions [B, K, A]``;
      dropout is active only when ``dropout_rng`` is given (training).
    """
    module = DecisionTransformer(config)

    def init(rng: jax.Array) -> Params:
        return module.init(rng, *dummy_dt_inputs(config))

    def apply(params, rtg, states, actions, timesteps, mask, dropout_rng: Optional[jax.Array] = None) -> jax.Array:
        if dropout_rng is None:
            return module.apply(params, rtg, states, actions, timesteps, mask, deterministic=True)
        return module.apply(
            params, rtg, states, actions, timesteps, mask, deterministic=False, rngs={"dropout": dropout_rng}
        )

    return DTNetwork(init=init, apply=apply, module=module)
