"""Decision Diffuser temporal U-Net (channels-last flax.linen port of the reference TemporalUnet).

Layout is [B, H, C] throughout: flax convolutions are NWC, so no transposes are needed.
The module is deterministic: classifier-free-guidance dropout is sampled by the caller
(the diffusion loss) and passed in as `keep_mask`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, NamedTuple, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.nets.conv import conv1d_as_matmul, resolve_conv_impl

Params = Any

# How the U-Net's convolutions are computed (the parameters are the same either way):
# "xla" is lax.conv_general_dilated (cuDNN on the GPU), "matmul" one GEMM per convolution (nets/conv.py).
CONV_IMPLS = {"xla": None, "matmul": conv1d_as_matmul}
# What `conv_impl` accepts: a key of CONV_IMPLS, or "auto" (per call: GEMMs for small calls on a GPU,
# nets/conv.py's resolve_conv_impl, from the call's static row count and the default backend).
CONV_IMPL_NAMES = ("auto", *sorted(CONV_IMPLS))


@dataclasses.dataclass(frozen=True)
class UnetConfig:
    """Temporal U-Net hyper-parameters; defaults are Decision Diffuser's (EA paper) values."""

    horizon: int = 100
    # Required, keyword-only (a dataclass field without default cannot follow `horizon=100`).
    obs_dim: int = dataclasses.field(kw_only=True)
    dim: int = 128
    dim_mults: tuple[int, ...] = (1, 4, 8)
    kernel_size: int = 5
    groups: int = 8
    returns_condition: bool = True
    condition_dropout: float = 0.25

    def __post_init__(self):
        # Lists would make the config unhashable (it is used as a static jit argument).
        object.__setattr__(self, "dim_mults", tuple(int(m) for m in self.dim_mults))
        validate_unet_config(self)

    def replace(self, **changes) -> "UnetConfig":
        """Returns a copy with `changes` applied (the config itself is never mutated)."""
        return dataclasses.replace(self, **changes)

    @property
    def channels(self) -> tuple[int, ...]:
        """Channel count per resolution level (dim * mult)."""
        return tuple(self.dim * m for m in self.dim_mults)

    @property
    def embed_dim(self) -> int:
        """Width of the conditioning embedding fed to every residual block."""
        return 2 * self.dim if self.returns_condition else self.dim


def validate_unet_config(config: UnetConfig) -> None:
    """Raises ValueError with a clear message when `config` cannot build a valid U-Net."""
    if config.obs_dim < 1:
        raise ValueError(f"UnetConfig.obs_dim must be >= 1 (got {config.obs_dim}); it is required.")
    if len(config.dim_mults) < 1 or any(m < 1 for m in config.dim_mults):
        raise ValueError(f"UnetConfig.dim_mults must be a non-empty tuple of ints >= 1 (got {config.dim_mults}).")
    if config.dim < 4 or config.dim % 2:
        # The sinusoidal embedding needs dim // 2 - 1 >= 1.
        raise ValueError(f"UnetConfig.dim must be even and >= 4 (got {config.dim}).")
    if config.groups < 1 or any(c % config.groups for c in config.channels):
        raise ValueError(
            f"UnetConfig.groups={config.groups} must divide every level's channels {config.channels}."
        )
    if config.kernel_size < 1 or config.kernel_size % 2 == 0:
        raise ValueError(f"UnetConfig.kernel_size must be odd and >= 1 (got {config.kernel_size}).")
    factor = 2 ** (len(config.dim_mults) - 1)
    if config.horizon < 1 or config.horizon % factor:
        raise ValueError(
            f"UnetConfig.horizon={config.horizon} must be a positive multiple of 2**(len(dim_mults)-1)={factor} "
            f"so that every downsampled length doubles back exactly."
        )
    if not 0.0 <= config.condition_dropout < 1.0:
        raise ValueError(f"UnetConfig.condition_dropout must be in [0, 1) (got {config.condition_dropout}).")


def mish(x: jax.Array) -> jax.Array:
    """Mish activation x * tanh(softplus(x))."""
    return x * jnp.tanh(jax.nn.softplus(x))


def sinusoidal_embedding(t: jax.Array, dim: int) -> jax.Array:
    """Sinusoidal embedding of (integer or float) diffusion steps t [B] -> [B, dim], as in Diffuser."""
    half = dim // 2
    freqs = jnp.exp(jnp.arange(half, dtype=jnp.float32) * -(math.log(10000.0) / (half - 1)))
    args = jnp.asarray(t, jnp.float32)[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.sin(args), jnp.cos(args)], axis=-1)


class Conv1dBlock(nn.Module):
    """Conv1d('SAME') -> GroupNorm -> Mish."""

    features: int
    kernel_size: int
    groups: int
    conv: Optional[Callable[..., jax.Array]] = None  # None: lax.conv_general_dilated

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = nn.Conv(self.features, (self.kernel_size,), padding="SAME", conv_general_dilated=self.conv)(x)
        # epsilon 1e-5 matches torch.nn.GroupNorm used by the reference code.
        x = nn.GroupNorm(num_groups=self.groups, epsilon=1e-5)(x)
        return mish(x)


class ResidualTemporalBlock(nn.Module):
    """Two Conv1dBlocks with the conditioning embedding added after the first, plus a residual."""

    features: int
    kernel_size: int
    groups: int
    conv: Optional[Callable[..., jax.Array]] = None  # None: lax.conv_general_dilated

    @nn.compact
    def __call__(self, x: jax.Array, emb: jax.Array) -> jax.Array:
        out = Conv1dBlock(self.features, self.kernel_size, self.groups, self.conv)(x)
        # [B, E] -> [B, 1, C]: the embedding is broadcast over the time axis.
        out = out + nn.Dense(self.features)(mish(emb))[:, None, :]
        out = Conv1dBlock(self.features, self.kernel_size, self.groups, self.conv)(out)
        res = x if x.shape[-1] == self.features else nn.Conv(self.features, (1,), conv_general_dilated=self.conv)(x)
        return out + res


class TemporalUnet(nn.Module):
    """Decision Diffuser U-Net: eps_theta(x_k, k, returns) over state windows x [B, H, obs_dim]."""

    config: UnetConfig
    conv_impl: str = "xla"  # one of CONV_IMPL_NAMES

    @nn.compact
    def __call__(
        self,
        x: jax.Array,
        t: jax.Array,
        returns: Optional[jax.Array] = None,
        keep_mask: Optional[jax.Array] = None,
    ) -> jax.Array:
        """Predicts the noise.

        Args:
          x: noisy windows [B, H, obs_dim].
          t: diffusion step per example [B] (int or float).
          returns: return labels [B, 1] (ignored when returns_condition is False).
          keep_mask: [B] float, 1 keeps the return embedding (conditional), 0 drops it
            (unconditional). None means all ones.
        Returns:
          Predicted noise [B, H, obs_dim].
        """
        cfg = self.config
        dim = cfg.dim
        conv = CONV_IMPLS[resolve_conv_impl(self.conv_impl, x.shape[0], jax.default_backend())]
        t = jnp.broadcast_to(jnp.asarray(t), x.shape[:1])
        emb = sinusoidal_embedding(t, dim)
        emb = nn.Dense(4 * dim, name="time_mlp_0")(emb)
        emb = nn.Dense(dim, name="time_mlp_1")(mish(emb))
        if cfg.returns_condition:
            if returns is None:
                raise ValueError("TemporalUnet with returns_condition=True needs `returns` [B, 1].")
            r = jnp.asarray(returns, x.dtype).reshape(x.shape[0], 1)
            r = mish(nn.Dense(dim, name="returns_mlp_0")(r))
            r = mish(nn.Dense(4 * dim, name="returns_mlp_1")(r))
            r = nn.Dense(dim, name="returns_mlp_2")(r)
            if keep_mask is not None:
                r = r * jnp.asarray(keep_mask, r.dtype).reshape(-1, 1)
            emb = jnp.concatenate([emb, r], axis=-1)

        def block(c: int, name: str) -> ResidualTemporalBlock:
            return ResidualTemporalBlock(c, cfg.kernel_size, cfg.groups, conv, name=name)

        channels = cfg.channels
        levels = len(channels)
        skips = []
        for i, c in enumerate(channels):
            x = block(c, f"down{i}_res0")(x, emb)
            x = block(c, f"down{i}_res1")(x, emb)
            skips.append(x)
            if i < levels - 1:
                # torch Conv1d(k=3, stride=2, padding=1): L -> ceil(L / 2).
                x = nn.Conv(c, (3,), strides=(2,), padding=((1, 1),), conv_general_dilated=conv, name=f"down{i}_downsample")(x)

        x = block(channels[-1], "mid_res0")(x, emb)
        x = block(channels[-1], "mid_res1")(x, emb)

        # As in the reference code, the up path has levels-1 stages and the first level's
        # skip is never consumed (it pairs the deepest skip with the mid-block output).
        for j, c_in in enumerate(reversed(channels[:-1])):
            x = jnp.concatenate([x, skips.pop()], axis=-1)
            x = block(c_in, f"up{j}_res0")(x, emb)
            x = block(c_in, f"up{j}_res1")(x, emb)
            # torch ConvTranspose1d(k=4, stride=2, padding=1) == lax padding (k-1-p)=2 per side on
            # the input dilated by 2: output length exactly 2L. Written as the convolution that
            # nn.ConvTranspose (lax.conv_transpose) computes, same kernel [4, C, C] and bias, so that
            # `conv` reaches it too.
            x = nn.Conv(
                c_in, (4,), input_dilation=(2,), padding=((2, 2),), conv_general_dilated=conv, name=f"up{j}_upsample"
            )(x)

        x = Conv1dBlock(dim, cfg.kernel_size, cfg.groups, conv, name="final_block")(x)
        return nn.Conv(cfg.obs_dim, (1,), conv_general_dilated=conv, name="final_conv")(x)


class UnetNetwork(NamedTuple):
    """Pure init/apply pair for the U-Net (brax-style network factory output)."""

    init: Callable[..., Params]
    apply: Callable[..., jax.Array]
    module: TemporalUnet


def make_unet(config: UnetConfig, conv_impl: str = "xla") -> UnetNetwork:
    """Builds the U-Net.

    Args:
      config: the U-Net configuration.
      conv_impl: how convolutions are computed, "xla" (lax.conv_general_dilated), "matmul" (one
        GEMM each, nets/conv.py) or "auto" (per call: "matmul" on a GPU for at most
        AUTO_MATMUL_MAX_ROWS rows, else "xla"); the parameters are the same arrays every way.
        Training uses this default; the planners (`jaxplan.planners.build.denoiser`) pass "auto".
    Returns:
      UnetNetwork with `init(rng) -> params` (a flax variables dict) and
      `apply(params, x, t, returns, keep_mask) -> eps` [B, H, obs_dim].
    """
    if conv_impl not in CONV_IMPL_NAMES:
        raise ValueError(f"make_unet: conv_impl must be one of {list(CONV_IMPL_NAMES)} (got {conv_impl!r}).")
    module = TemporalUnet(config, conv_impl)

    def init(rng: jax.Array) -> Params:
        x, t, r, m = dummy_unet_inputs(config, batch=1)
        return module.init(rng, x, t, r, m)

    def apply(
        params: Params,
        x: jax.Array,
        t: jax.Array,
        returns: Optional[jax.Array] = None,
        keep_mask: Optional[jax.Array] = None,
    ) -> jax.Array:
        return module.apply(params, x, t, returns, keep_mask)

    return UnetNetwork(init=init, apply=apply, module=module)


def dummy_unet_inputs(config: UnetConfig, batch: int = 1) -> tuple[jax.Array, ...]:
    """Zero inputs (x, t, returns, keep_mask) of the right shapes for init/eval_shape/lowering."""
    x = jnp.zeros((batch, config.horizon, config.obs_dim), jnp.float32)
    t = jnp.zeros((batch,), jnp.int32)
    returns = jnp.zeros((batch, 1), jnp.float32)
    keep_mask = jnp.ones((batch,), jnp.float32)
    return x, t, returns, keep_mask


def count_params(params: Params) -> int:
    """Total number of scalars in a parameter pytree (works on arrays and ShapeDtypeStructs)."""
    return int(sum(np.prod(np.shape(leaf)) for leaf in jax.tree_util.tree_leaves(params)))


def unet_param_count(config: UnetConfig) -> int:
    """Parameter count of the U-Net for `config`, via jax.eval_shape (no compilation, no memory)."""
    shapes = jax.eval_shape(make_unet(config).init, jax.random.key(0))
    return count_params(shapes)


def unet_forward_flops(config: UnetConfig, batch: int = 1) -> Optional[float]:
    """FLOPs of one forward pass, counted on the jaxpr (same on every backend); None if uncountable.

    Counted by ``jax.experimental.roofline`` (its ``unfused_flops``: every op's own FLOPs) rather than
    XLA's cost analysis: compiled for the GPU, the convolutions are cuDNN custom calls that it counts
    as nearly free (about 10 MFLOP for this 3 GFLOP net), and before compilation the GPU backend
    reports no estimate at all (both seen on an H100 in session 13; jax-ml/jax#22249, #22713).
    """
    net = make_unet(config)
    params = jax.eval_shape(net.init, jax.random.key(0))
    args = dummy_unet_inputs(config, batch)
    try:
        from jax.experimental import roofline

        _, result = roofline.roofline(net.apply)(params, *args)
        return float(result.unfused_flops)
    except (ImportError, AttributeError, NotImplementedError, KeyError, TypeError, ValueError):
        # an older/newer jax without it, or an op its experimental rules do not know: XLA's estimate
        cost = jax.jit(net.apply).lower(params, *args).cost_analysis()
    # Older jax returned a list with one dict per computation; newer returns the dict.
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    if not cost or "flops" not in cost:
        return None
    return float(cost["flops"])
