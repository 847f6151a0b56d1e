"""Walker2d (D4RL / Gymnasium Walker2d-v4 dynamics, not walker2d_v5.xml) on MJX."""

from __future__ import annotations

import dataclasses

from jaxplan.envs.locomotion import LocomotionConfig, LocomotionEnv


def default_config() -> LocomotionConfig:
    """Walker2d-v4: 0.8 < z < 2.0, |angle| < 1.0, no bound on the rest of the state."""
    return LocomotionConfig(
        xml_file="walker2d.xml",
        healthy_z_range=(0.8, 2.0),
        healthy_angle_range=(-1.0, 1.0),
        healthy_state_range=None,
    )


class Walker2d(LocomotionEnv):
    """Two-legged planar walker; 17-dim observation, 6-dim action in [-1, 1]."""

    def __init__(self, config: LocomotionConfig | None = None, **overrides):
        config = dataclasses.replace(config or default_config(), **overrides)
        super().__init__("walker2d", config)
