"""Hopper (D4RL / Gymnasium Hopper-v4 dynamics) on MJX."""

from __future__ import annotations

import dataclasses

from jaxplan.envs.locomotion import LocomotionConfig, LocomotionEnv


def default_config() -> LocomotionConfig:
    """Hopper-v4: z > 0.7, |angle| < 0.2, state_vector()[2:] inside (-100, 100)."""
    return LocomotionConfig(
        xml_file="hopper.xml",
        healthy_z_range=(0.7, float("inf")),
        healthy_angle_range=(-0.2, 0.2),
        healthy_state_range=(-100.0, 100.0),
    )


class Hopper(LocomotionEnv):
    """One-legged hopper; 11-dim observation, 3-dim action in [-1, 1]."""

    def __init__(self, config: LocomotionConfig | None = None, **overrides):
        config = dataclasses.replace(config or default_config(), **overrides)
        super().__init__("hopper", config)
