"""Planners: Decision Diffuser, Static Plan and Ensemble Action, as batch policies."""

from jaxplan.planners.compaction import chunk_sizes_for, sample_where_needed
from jaxplan.planners.ensemble_action import (
    METHODS,
    PlannerConfig,
    PlannerParams,
    PlannerState,
    make_planner,
    saved_nfe,
)

__all__ = [
    "METHODS",
    "PlannerConfig",
    "PlannerParams",
    "PlannerState",
    "chunk_sizes_for",
    "make_planner",
    "sample_where_needed",
    "saved_nfe",
]
