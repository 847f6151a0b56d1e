"""D4RL-faithful MJX environments, a registry and batched rollouts."""

from __future__ import annotations

from typing import Callable

from jaxplan.envs.hopper import Hopper
from jaxplan.envs.locomotion import IMPLS, LocomotionConfig, LocomotionEnv, gymnasium_asset
from jaxplan.envs.rollout import (
    Policy,
    RolloutCarry,
    RolloutResult,
    make_rollout,
    make_stepper,
    per_episode_policy,
    result_of,
    rollout,
    time_rollout,
)
from jaxplan.envs.scores import REF_MAX_SCORE, REF_MIN_SCORE, normalized_score
from jaxplan.envs.walker2d import Walker2d

_ENVS: dict[str, Callable[..., LocomotionEnv]] = {"hopper": Hopper, "walker2d": Walker2d}

# Sizes known without building a model (for checks on data files).
OBSERVATION_SIZES = {"hopper": 11, "walker2d": 17}
ACTION_SIZES = {"hopper": 3, "walker2d": 6}


def names() -> list[str]:
    """Names accepted by `make`."""
    return sorted(_ENVS)


def make(name: str, **overrides) -> LocomotionEnv:
    """Build an environment by name ("hopper" or "walker2d"); overrides edit its config."""
    if name not in _ENVS:
        raise ValueError(f"unknown environment {name!r}; valid names: {names()}")
    return _ENVS[name](**overrides)


__all__ = [
    "ACTION_SIZES",
    "IMPLS",
    "OBSERVATION_SIZES",
    "REF_MAX_SCORE",
    "REF_MIN_SCORE",
    "Hopper",
    "LocomotionConfig",
    "LocomotionEnv",
    "Policy",
    "RolloutCarry",
    "RolloutResult",
    "Walker2d",
    "gymnasium_asset",
    "make",
    "make_stepper",
    "result_of",
    "make_rollout",
    "names",
    "normalized_score",
    "per_episode_policy",
    "rollout",
    "time_rollout",
]
