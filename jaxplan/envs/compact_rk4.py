"""MJX's RK4 stages as a rolled loop: the same arithmetic, a smaller program to compile.

MJX's `rungekutta4` runs its three later stages (each a full `forward` pass with a constraint
solve) as `lax.scan(..., unroll=3)`, so every physics step holds four copies of `forward` and
XLA compiles them all. With `unroll=1` the program keeps two (the first `forward` and one loop
body) and computes the same stages in the same order. On the 2-core CPU that cut the compile of
hopper and walker2d rollouts by 26-35% (hopper at B = 1: 58.1 -> 39.0 s) and ran them 7-53% faster
(docs/benchmarks.md, session 20); the trajectories agree to float32 rounding (6e-8 after one
step: XLA fuses the rolled loop differently), far inside the Gymnasium parity tolerances.

On an H100 (session 43, hopper, B = 8192 and B = 1) the rolled loop stepped as fast as MJX's
unroll of 3 (378,845 against 376,620 env-steps/s; 123 against 125) and compiled 32-38% faster
(43.0 against 63.5 s; 45.1 against 73.1 s), so it is the default on every backend.

`rk4_unroll(n)` is a scoped patch (`mjx_patch.py`): active only while the env's physics is being
traced, restored afterwards. `resolve_rk4_unroll` checks a configured unroll and gives the default.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

import jax
from mujoco.mjx._src import forward as _mjx_forward

from jaxplan.envs.mjx_patch import JaxWith, LaxWith, patched

MJX_RK4_UNROLL = 3  # what mujoco-mjx's rungekutta4 passes to lax.scan


DEFAULT_RK4_UNROLL = 1  # the rolled loop: same steps/s as MJX's 3 on an H100, compiles faster everywhere


def resolve_rk4_unroll(unroll: int | None) -> int:
    """The RK4 loop's unroll: `unroll` itself (>= 1), or DEFAULT_RK4_UNROLL (rolled) when None."""
    if unroll is not None:
        if int(unroll) < 1:
            raise ValueError(f"rk4_unroll must be >= 1 or None, got {unroll}")
        return int(unroll)
    return DEFAULT_RK4_UNROLL


@contextlib.contextmanager
def rk4_unroll(unroll: int) -> Iterator[None]:
    """While active (at trace time), MJX's RK4 stage loop is a scan with this `unroll` (>= 1)."""
    if int(unroll) == MJX_RK4_UNROLL:
        yield
        return

    n = int(unroll)

    def scan(*args, **kw):  # MJX's call, with its unroll replaced
        return jax.lax.scan(*args, **{**kw, "unroll": n})

    with patched(_mjx_forward, "jax", JaxWith(LaxWith(scan=scan)), "rk4_unroll"):
        yield
