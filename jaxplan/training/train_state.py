"""Training state pytree, the EMA schedule, mixed precision and the scanned multi-step driver."""

from __future__ import annotations

import contextlib
import functools
from typing import Any, Callable, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

Params = Any

__all__ = [
    "TrainState",
    "create_train_state",
    "ema_update",
    "mixed_precision",
    "cast_floating",
    "precision_context",
    "scan_steps",
    "shard_batch",
]


@struct.dataclass
class TrainState:
    """Everything a run needs to continue: a pytree (jit argument, checkpoint item).

    Attributes:
      step: int32 scalar, optimiser updates done so far.
      params: network parameters (float32 master copy).
      ema_params: exponential moving average of params (what the planners use).
      opt_state: optax state.
      rng: uint32 raw key data (``jax.random.key_data``), split once per step.
    """

    step: jax.Array
    params: Params
    ema_params: Params
    opt_state: optax.OptState
    rng: jax.Array


def create_train_state(params: Params, optimizer: optax.GradientTransformation, rng: jax.Array) -> TrainState:
    """Step 0 state: EMA starts as a copy of params; ``rng`` is a typed key."""
    return TrainState(
        step=jnp.zeros((), jnp.int32),
        params=params,
        ema_params=jax.tree.map(jnp.copy, params),
        opt_state=optimizer.init(params),
        rng=jax.random.key_data(rng),
    )


def ema_update(ema: Params, params: Params, step: jax.Array, decay: float, every: int, start: int) -> Params:
    """EMA as the Diffuser trainer: at steps divisible by ``every``, copy params before ``start``, then decay.

    ``step`` is the number of updates done before the one that produced ``params`` (the
    reference's ``self.step`` at its ``step % update_ema_every`` check). Other steps leave
    ``ema`` unchanged.
    """

    def refresh(ema: Params) -> Params:
        return jax.lax.cond(
            step < start,
            lambda: params,
            lambda: jax.tree.map(lambda e, p: decay * e + (1.0 - decay) * p, ema, params),
        )

    return jax.lax.cond(step % every == 0, refresh, lambda e: e, ema)


def cast_floating(tree: Any, dtype: Any) -> Any:
    """Casts the floating-point leaves of ``tree`` to ``dtype``."""
    return jax.tree.map(lambda x: x.astype(dtype) if jnp.issubdtype(jnp.result_type(x), jnp.floating) else x, tree)


def mixed_precision(fn: Callable[..., Any], compute_dtype: str) -> Callable[..., Any]:
    """Wraps ``fn(params, *args)`` (a flax apply, or a loss calling one) so every Dense / Conv /
    ConvTranspose computes in ``compute_dtype``.

    Inside, params are cast to ``compute_dtype`` and each such layer gets its input cast to it
    and returns float32, so matmuls and convolutions run on bf16 operands while normalisation,
    activations, the loss, the gradients (the cast is differentiable) and the Adam state stay
    float32. Passing params already in ``compute_dtype`` skips their cast (for sampling loops).
    "float32" returns ``fn`` unchanged.
    """
    if compute_dtype == "float32":
        return fn
    dtype = jnp.dtype(compute_dtype)
    layers = (nn.Dense, nn.Conv, nn.ConvTranspose)

    def cast_layer(next_fun, args, kwargs, context):
        if context.method_name == "__call__" and isinstance(context.module, layers):
            return cast_floating(next_fun(*cast_floating(args, dtype), **kwargs), jnp.float32)
        return next_fun(*args, **kwargs)

    def wrapped(params: Params, *args: Any, **kwargs: Any) -> Any:
        with nn.intercept_methods(cast_layer):
            return fn(cast_floating(params, dtype), *args, **kwargs)

    return wrapped


def precision_context(matmul_precision: Optional[str]) -> contextlib.AbstractContextManager:
    """``jax.default_matmul_precision(p)``, or a no-op for None (it is part of jit's cache key)."""
    if matmul_precision is None:
        return contextlib.nullcontext()
    return jax.default_matmul_precision(matmul_precision)


def scan_steps(
    step_fn: Callable[[TrainState, Any], tuple[TrainState, jax.Array]], mesh: Optional[Mesh] = None
) -> Callable[..., Any]:
    """Jitted ``chunk(state, data, num_steps) -> (state, losses [num_steps])`` running step_fn in a lax.scan.

    ``state`` is donated (its buffers are reused for the result); ``data`` is a device pytree
    passed as an argument, not baked into the program as a constant. With a ``mesh`` (data
    parallel: ``step_fn`` splits its batch over it) state, data and losses are replicated on
    every device of the mesh.
    """
    shardings = {}
    if mesh is not None:
        full = NamedSharding(mesh, PartitionSpec())
        shardings = dict(in_shardings=(full, full), out_shardings=(full, full))

    @functools.partial(jax.jit, static_argnames="num_steps", donate_argnums=0, **shardings)
    def chunk(state: TrainState, data: Any, num_steps: int) -> tuple[TrainState, jax.Array]:
        return jax.lax.scan(lambda s, _: step_fn(s, data), state, None, length=num_steps)

    return chunk


def shard_batch(batch: Any, mesh: Optional[Mesh]) -> Any:
    """Constrains a sampled batch (a pytree of batch-leading arrays) to be split over ``mesh``'s axis.

    Inside a jitted step this makes GSPMD run the forward and backward pass data parallel
    (each device its slice of the batch, gradients all-reduced); ``None`` leaves it as it is.
    """
    if mesh is None:
        return batch
    return jax.lax.with_sharding_constraint(batch, NamedSharding(mesh, PartitionSpec(mesh.axis_names[0])))
