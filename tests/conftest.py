"""Shared, session-scoped compiled functions: XLA compiles of MJX are slow on the CPU."""

import os
import warnings

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
warnings.filterwarnings("ignore", category=DeprecationWarning)

import jax
import pytest

import jaxplan.envs as envs


class _EnvFns:
    """An env with its jitted reset_to / step, compiled once per test session."""

    def __init__(self, name: str):
        self.env = envs.make(name)
        self.reset_to = jax.jit(self.env.reset_to)
        self.step = jax.jit(self.env.step)
        self.reset = jax.jit(self.env.reset)


@pytest.fixture(scope="session")
def env_fns():
    """Lazily built `_EnvFns` per environment name."""
    cache: dict[str, _EnvFns] = {}

    def get(name: str) -> _EnvFns:
        if name not in cache:
            cache[name] = _EnvFns(name)
        return cache[name]

    return get
