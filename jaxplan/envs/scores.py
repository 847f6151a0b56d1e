"""D4RL's normalized score."""

from __future__ import annotations

import numpy as np

# D4RL's reference returns (d4rl/infos.py) for the v2 locomotion datasets.
REF_MIN_SCORE = {"hopper": -20.272305, "walker2d": 1.629008}
REF_MAX_SCORE = {"hopper": 3234.3, "walker2d": 4592.3}


def normalized_score(name: str, returns):
    """D4RL's normalized score x100: 100 (R - R_random) / (R_expert - R_random)."""
    if name not in REF_MIN_SCORE:
        raise ValueError(f"no D4RL reference scores for {name!r}; valid: {sorted(REF_MIN_SCORE)}")
    lo, hi = REF_MIN_SCORE[name], REF_MAX_SCORE[name]
    return 100.0 * (np.asarray(returns, dtype=np.float64) - lo) / (hi - lo)
