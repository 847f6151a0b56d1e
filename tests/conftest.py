"""Shared, session-scoped compiled functions: XLA compiles of MJX are slow on the CPU."""

import os
import shutil
import subprocess
import sys
import tempfile
import warnings

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
# One persistent XLA cache per test run, shared by the xdist workers and their subprocesses (the
# controller makes it and the environment carries it; set before jax is imported): a program that
# another file already compiled (the same MJX step, the same tiny networks) is read back instead
# of compiled again. Per run, so every run still compiles everything once, and removed after it.
# JAXPLAN_TEST_XLA_CACHE=0 turns it off.
_OWNER = "JAXPLAN_TEST_XLA_CACHE_DIR" not in os.environ
if os.environ.get("JAXPLAN_TEST_XLA_CACHE", "1") != "0":
    if _OWNER:
        os.environ["JAXPLAN_TEST_XLA_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxplan-test-xla-cache-")
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.environ["JAXPLAN_TEST_XLA_CACHE_DIR"])
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

# Compile for speed of compiling, not of running: the suite's programs are tiny and compiled once,
# so LLVM's optimisation passes cost far more than they save (a test pair: 141 s -> 106 s on a
# 2-core AMD EPYC). Appended, so a flag the caller set stays; JAXPLAN_TEST_XLA_OPT=1 keeps the default.
# XLA:CPU's fusion emitters (on by default in jax 0.10.2) compile MJX's programs more slowly and run
# them more slowly than the classic emitters: off, the whole suite took 534 s against 868 s (same
# 2-core AMD EPYC, same clone, session 32). XLA aborts on a flag it does not know, so the flag is
# added only where this jaxlib accepts it. JAXPLAN_TEST_XLA_OPT=1 keeps both defaults.
_FUSION_FLAG = "--xla_cpu_use_fusion_emitters=false"


def _xla_accepts(flag: str) -> bool:
    """Whether this jaxlib starts with `flag` in XLA_FLAGS (asked of a subprocess: an unknown flag is fatal)."""
    env = dict(os.environ, XLA_FLAGS=flag, JAX_PLATFORMS="cpu")
    probe = [sys.executable, "-c", "import jax; jax.numpy.zeros(1).block_until_ready()"]
    return subprocess.run(probe, env=env, capture_output=True).returncode == 0


if os.environ.get("JAXPLAN_TEST_XLA_OPT", "0") != "1":
    _flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in _flags:
        _flags += " --xla_backend_optimization_level=0"
    # The xdist workers and subprocesses inherit XLA_FLAGS from the controller, which asked already.
    if "xla_cpu_use_fusion_emitters" not in _flags and _OWNER and _xla_accepts(_FUSION_FLAG):
        _flags += " " + _FUSION_FLAG
    os.environ["XLA_FLAGS"] = _flags.strip()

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


def pytest_sessionfinish(session):
    """The run's XLA cache goes with the run (the xdist controller, or a serial run, removes it)."""
    if _OWNER and "JAXPLAN_TEST_XLA_CACHE_DIR" in os.environ:
        shutil.rmtree(os.environ["JAXPLAN_TEST_XLA_CACHE_DIR"], ignore_errors=True)
