"""Straight-line MJX line searches: the same arithmetic without a device round trip per step.

MJX runs each constraint-solver line search as `solver._while_loop_scan`: a `lax.scan` of
`ls_iterations` steps whose body is a `lax.cond` ("stop once converged"). On a GPU every scan
iteration and every un-vmapped `lax.cond` waits for a predicate to reach the host, and a hopper
env step runs 16 solves (4 frames x RK4's 4 stages) of a few Newton iterations each, so one
episode (B = 1) spends most of its time on those waits (docs/benchmarks.md). `unrolled_line_search`
swaps in a scan that is unrolled at trace time and keeps converged values with `jnp.where`
instead of branching: the values it returns are the ones the original returns, step for step
(a converged search carries its value through unchanged in both). It is a scoped patch:
active only while the env's physics is being traced, restored afterwards.

`fixed_newton_iterations(n)` does the same for the solver's outer loop, a `lax.while_loop` over
Newton iterations whose stopping test is read back by the host after every iteration on a GPU.
It becomes a scan of exactly `n` iterations (a known trip count: no read-back) that freezes
each solve once MJX's own test says it has converged, so its values are those of MJX with
`opt.iterations = n`; with `n` at least the iterations a solve needs they are MJX's own.
"""

from __future__ import annotations

import contextlib
import functools
from typing import Any, Callable, Iterator

import jax
import jax.numpy as jnp
from mujoco.mjx._src import solver as _mjx_solver

from jaxplan.envs.mjx_patch import JaxWith, LaxWith, patched


def _while_loop_scan_unrolled(cond_fun: Callable[[Any], jax.Array], body_fun: Callable[[Any], Any],
                              init_val: Any, max_iter: int) -> Any:
    """MJX's `_while_loop_scan`, unrolled, with `where` in place of `cond` (same results)."""

    def step(carry, _):
        val, active = carry
        nxt = body_fun(val)
        val = jax.tree.map(lambda new, old: jnp.where(active, new, old), nxt, val)
        return (val, jnp.logical_and(active, cond_fun(nxt))), None

    (val, _), _ = jax.lax.scan(step, (init_val, cond_fun(init_val)), None, length=max_iter, unroll=True)
    return val


def _while_loop_fixed(cond_fun: Callable[[Any], jax.Array], body_fun: Callable[[Any], Any],
                      init_val: Any, n: int) -> Any:
    """`lax.while_loop` run as `n` scan steps that keep the value once `cond_fun` turns false."""

    def step(val, _):
        active = cond_fun(val)  # the test the while loop would run before this iteration
        nxt = body_fun(val)
        return jax.tree.map(lambda new, old: jnp.where(active, new, old), nxt, val), None

    return jax.lax.scan(step, init_val, None, length=n)[0]


@contextlib.contextmanager
def fixed_newton_iterations(n: int | None) -> Iterator[None]:
    """While active (at trace time), MJX's Newton loop is a scan of exactly `n` iterations."""
    if n is None:
        yield
        return
    if int(n) < 1:
        raise ValueError(f"fixed_newton_iterations must be >= 1, got {n}")
    fixed = functools.partial(_while_loop_fixed, n=int(n))
    with patched(_mjx_solver, "jax", JaxWith(LaxWith(while_loop=fixed)), "fixed_newton_iterations"):
        yield


@contextlib.contextmanager
def unrolled_line_search(enabled: bool = True) -> Iterator[None]:
    """While active (at trace time), MJX line searches are traced unrolled and branch-free."""
    if not enabled:
        yield
        return
    with patched(_mjx_solver, "_while_loop_scan", _while_loop_scan_unrolled, "unroll_line_search"):
        yield
