"""MJX's RK4 stages as a rolled loop: the same arithmetic, a smaller program to compile.

MJX's `rungekutta4` runs its three later stages (each a full `forward` pass with a constraint
solve) as `lax.scan(..., unroll=3)`, so every physics step holds four copies of `forward` and
XLA compiles them all. With `unroll=1` the program keeps two (the first `forward` and one loop
body) and computes the same stages in the same order. On the CPU that cut the compile of a
batched hopper rollout from 43.7 s to 31.4 s (walker2d: 41.7 -> 32.4 s) and ran no slower
(docs/benchmarks.md); the trajectories agree to float32 rounding (6e-8 after one step, XLA
fuses the rolled loop differently), far inside the Gymnasium parity tolerances.

`rk4_unroll(n)` is a scoped patch like `unrolled_solver.py`'s: active only while the env's
physics is being traced, restored afterwards. `resolve_rk4_unroll` picks the default: rolled
(1) when tracing for the CPU, where compile time dominates, MJX's own (3) on accelerators,
where the GPU timings in docs/ were measured.
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterator

import jax
from mujoco.mjx._src import forward as _mjx_forward

MJX_RK4_UNROLL = 3  # what mujoco-mjx's rungekutta4 passes to lax.scan


class _LaxScanUnroll:
    """`jax.lax` whose `scan` runs with a given `unroll`."""

    def __init__(self, unroll: int):
        self._unroll = unroll

    def __getattr__(self, name: str) -> Any:
        return getattr(jax.lax, name)

    def scan(self, f, init, xs=None, length=None, reverse=False, unroll=1, **kw):
        return jax.lax.scan(f, init, xs, length=length, reverse=reverse, unroll=self._unroll, **kw)


class _JaxScanUnroll:
    """The `jax` module as MJX's forward module sees it, with `lax` swapped for `_LaxScanUnroll`."""

    def __init__(self, unroll: int):
        self.lax = _LaxScanUnroll(unroll)

    def __getattr__(self, name: str) -> Any:
        return getattr(jax, name)


def resolve_rk4_unroll(unroll: int | None, backend: str | None = None) -> int:
    """The RK4 loop's unroll: `unroll` itself, or 1 on the CPU and MJX's 3 elsewhere when None."""
    if unroll is not None:
        if int(unroll) < 1:
            raise ValueError(f"rk4_unroll must be >= 1 or None, got {unroll}")
        return int(unroll)
    return 1 if (backend or jax.default_backend()) == "cpu" else MJX_RK4_UNROLL


@contextlib.contextmanager
def rk4_unroll(unroll: int) -> Iterator[None]:
    """While active (at trace time), MJX's RK4 stage loop is a scan with this `unroll`."""
    if int(unroll) < 1:
        raise ValueError(f"rk4_unroll must be >= 1, got {unroll}")
    if int(unroll) == MJX_RK4_UNROLL:
        yield
        return
    if not hasattr(_mjx_forward, "jax"):
        raise RuntimeError("mujoco.mjx._src.forward has no 'jax' in this mujoco-mjx version; rk4_unroll "
                           "patches it (tested with mujoco-mjx 4.1): set rk4_unroll=3 or pin mujoco-mjx")
    original = _mjx_forward.jax
    _mjx_forward.jax = _JaxScanUnroll(int(unroll))
    try:
        yield
    finally:
        _mjx_forward.jax = original
