"""Scoped trace-time patches of MJX internals: swap a module attribute while tracing, then restore it.

`unrolled_solver.py` (line searches, the Newton loop) and `compact_rk4.py` (the RK4 stage loop)
change how MJX traces its loops without copying MJX's code: each swaps one attribute of an MJX
module, often the `jax` it calls `jax.lax.*` through, for the duration of the env's trace.
"""

from __future__ import annotations

import contextlib
from types import ModuleType
from typing import Any, Iterator

import jax


@contextlib.contextmanager
def patched(module: ModuleType, name: str, value: Any, option: str) -> Iterator[None]:
    """While active, `module.name` is `value`; a RuntimeError naming both if this mujoco-mjx lacks it."""
    if not hasattr(module, name):
        raise RuntimeError(f"{module.__name__} has no {name!r} in this mujoco-mjx version; {option} patches it "
                           "(tested with mujoco-mjx 4.1): turn the option off or pin mujoco-mjx")
    original = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, original)


class LaxWith:
    """`jax.lax` with the functions given as keywords replaced."""

    def __init__(self, **replacements: Any):
        self.__dict__.update(replacements)

    def __getattr__(self, name: str) -> Any:
        return getattr(jax.lax, name)


class JaxWith:
    """The `jax` module as an MJX module sees it, with `lax` replaced."""

    def __init__(self, lax: LaxWith):
        self.lax = lax

    def __getattr__(self, name: str) -> Any:
        return getattr(jax, name)
