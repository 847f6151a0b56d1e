"""1-D convolution as one matrix product (im2col), a drop-in for ``lax.conv_general_dilated``.

At one episode (B = 1, a 2-row guided U-Net call) session 13 measured 88.6 ms per 100-step plan on
an H100, 45x its FLOP floor, with or without bfloat16 and CUDA graphs, and float32 convolutions at
200 rows ran at 27 TFLOP/s against 315 for float32 matmuls. Written as a single
[B * L_out, k * C_in] x [k * C_in, C_out] product, a convolution becomes a GEMM for XLA's GEMM
autotuner (cuBLAS or Triton, split-K included). On an H100 (session 43, the paper-size U-Net, one
float32 forward) it was 4.1x faster than XLA's convolutions at 100 rows (3.26 against 13.34 ms),
5.1x at 200 and 1.14x at 1000, but 1.46x slower at 2000 (35.5 against 24.4 ms); on a 2-core CPU
it is no faster (docs/benchmarks.md, "Session 23" and "Session 43"). ``make_unet(config,
conv_impl="matmul")`` uses it for every convolution of the U-Net, ``conv_impl="auto"`` where
`resolve_conv_impl` says it pays; the parameters are the same arrays as with ``"xla"``, so any
checkpoint runs under each. ``"auto"`` is the planners' default since session 44: on the H100 it
made EA at B = 1000 episodes 2.9x faster (0.753 against 2.181 s per env step) and a B = 1 plan 45.5
ms against 88.6. Training keeps ``make_unet``'s default ``"xla"`` (GEMMs are untimed there).
"""

from __future__ import annotations

from typing import Any, Optional, Sequence, Union

import jax
import jax.numpy as jnp
from jax import lax

Padding = Union[str, Sequence[tuple[int, int]]]

# conv_impl="auto" computes the U-Net's convolutions as GEMMs on a GPU for calls of at most this many
# rows: at 100-1000 rows they beat XLA's float32 convolutions on an H100, at 2000 they lost (session 43).
AUTO_MATMUL_MAX_ROWS = 1000


def resolve_conv_impl(conv_impl: str, rows: int, backend: str) -> str:
    """The convolution form of a U-Net call of `rows` rows on `backend`: `conv_impl`, "auto" resolved."""
    if conv_impl != "auto":
        return conv_impl
    return "matmul" if backend == "gpu" and rows <= AUTO_MATMUL_MAX_ROWS else "xla"


def _one(v: Optional[Sequence[int]]) -> int:
    """The single entry of a 1-D stride/dilation argument (None means 1)."""
    if v is None:
        return 1
    (v,) = tuple(v)
    return int(v)


def conv1d_as_matmul(
    lhs: jax.Array,
    rhs: jax.Array,
    window_strides: Sequence[int],
    padding: Padding,
    lhs_dilation: Optional[Sequence[int]] = None,
    rhs_dilation: Optional[Sequence[int]] = None,
    dimension_numbers: Any = None,
    feature_group_count: int = 1,
    batch_group_count: int = 1,
    precision: Any = None,
    preferred_element_type: Any = None,
) -> jax.Array:
    """``lax.conv_general_dilated`` for 1-D NWC inputs and WIO kernels, computed as one dot_general.

    Args follow ``lax.conv_general_dilated`` (flax's ``nn.Conv`` passes them so); input dilation is
    applied by padding zeros between neighbours. Raises ValueError for what it does not cover (other ranks or
    layouts, grouped convolutions) rather than computing something else.
    """
    if lhs.ndim != 3 or rhs.ndim != 3:
        raise ValueError(f"conv1d_as_matmul: 1-D convolutions only (lhs {lhs.shape}, rhs {rhs.shape}).")
    if feature_group_count != 1 or batch_group_count != 1:
        raise ValueError("conv1d_as_matmul: grouped convolutions are not supported.")
    if dimension_numbers is not None:
        nwc = lax.conv_dimension_numbers(lhs.shape, rhs.shape, ("NWC", "WIO", "NWC"))
        if lax.conv_dimension_numbers(lhs.shape, rhs.shape, dimension_numbers) != nwc:
            raise ValueError(f"conv1d_as_matmul: NWC / WIO layout only (got {dimension_numbers}).")
    k, c_in, c_out = rhs.shape
    if lhs.shape[-1] != c_in:
        raise ValueError(f"conv1d_as_matmul: input has {lhs.shape[-1]} channels, kernel expects {c_in}.")
    stride, rate, dilation = _one(window_strides), _one(rhs_dilation), _one(lhs_dilation)
    length = (lhs.shape[1] - 1) * dilation + 1  # the input's length once dilated
    span = (k - 1) * rate + 1  # the dilated kernel's width
    if isinstance(padding, str):
        ((lo, hi),) = lax.padtype_to_pads((length,), (span,), (stride,), padding)
    else:
        ((lo, hi),) = tuple(tuple(p) for p in padding)
    # One pad: dilation - 1 zeros between neighbours (interior) and the edge padding.
    x = lax.pad(lhs, jnp.zeros((), lhs.dtype), ((0, 0, 0), (lo, hi, dilation - 1), (0, 0, 0)))
    n_out = (x.shape[1] - span) // stride + 1
    if n_out < 1:
        raise ValueError(f"conv1d_as_matmul: kernel span {span} exceeds the padded length {x.shape[1]}.")
    last = (n_out - 1) * stride + 1
    # [B, n_out, k * c_in]: tap j's shifted view of the input, taps side by side (j major, as the kernel).
    cols = jnp.concatenate([x[:, j * rate : j * rate + last : stride] for j in range(k)], axis=-1)
    return lax.dot_general(
        cols,
        rhs.reshape(k * c_in, c_out),
        (((2,), (0,)), ((), ())),
        precision=precision,
        preferred_element_type=preferred_element_type,
    )
