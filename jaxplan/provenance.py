"""What produced a result: git commit, command line, device, library versions.

Every results file an experiment script writes carries `run_meta()`, so a number in docs/ can be
traced to the code and machine that measured it.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
import sys

import jax


def file_sha256(path: str) -> str:
    """Hex sha256 of a file's bytes (what the model manifests record)."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def model_sha256(**paths: str | None) -> dict[str, str]:
    """{role: sha256} of each model file a run reads (roles as keyword names; None or missing paths skipped)."""
    return {role: file_sha256(p) for role, p in paths.items() if p and os.path.isfile(p)}


def git_commit() -> str:
    """The current git commit (with '+dirty' when tracked files differ from it), or 'unknown'.

    $JAXPLAN_GIT_COMMIT, when set, is returned as is: a `git archive` snapshot run elsewhere (the
    device machine) has no .git, so its caller passes the commit it was archived from.
    """
    if os.environ.get("JAXPLAN_GIT_COMMIT"):
        return os.environ["JAXPLAN_GIT_COMMIT"]
    try:
        commit = subprocess.check_output(["git", "rev-parse", "HEAD"], text=True, stderr=subprocess.DEVNULL).strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD"], stderr=subprocess.DEVNULL).returncode == 1
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("+dirty" if dirty else "")


def cpu_name() -> str:
    """The CPU model string (from /proc/cpuinfo) and its core count."""
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        model = platform.processor() or "unknown CPU"
    return f"{model} ({os.cpu_count()} cores)"


def device_name() -> str:
    """What JAX runs on: the accelerator's name (e.g. 'NVIDIA H100 80GB HBM3'), or the CPU model."""
    d = jax.devices()[0]
    return cpu_name() if d.platform == "cpu" else d.device_kind


def command_line() -> str:
    """The script's command line as run (script base name and its arguments)."""
    return " ".join([os.path.basename(sys.argv[0])] + sys.argv[1:])


def run_meta(**extra) -> dict:
    """Commit, command, device, device count and jax version, plus any `extra` fields."""
    return {"commit": git_commit(), "command": command_line(), "device": device_name(),
            "devices": len(jax.devices()), "jax": jax.__version__, **extra}
