"""Choosing delta to hit a target replanning rate, instead of hand-picking it per dataset."""

from __future__ import annotations

import numpy as np


def delta_grid(u_samples: np.ndarray, num: int = 16) -> np.ndarray:
    """Candidate thresholds: quantiles of observed uncertainties (from held-out transitions
    or a short rollout), spread so the grid covers replanning rates from ~all to ~none."""
    u = np.asarray(u_samples, np.float64).ravel()
    u = u[np.isfinite(u)]
    if u.size == 0:
        raise ValueError("delta_grid needs at least one finite uncertainty sample")
    q = np.quantile(u, np.linspace(0.0, 1.0, num))
    return np.unique(np.concatenate([[0.0], q, [q[-1] * 10 + 1e-6]]))


def pick_delta(deltas: np.ndarray, saved: np.ndarray, target_saved: float) -> float:
    """The threshold whose measured saved-NFE fraction is nearest the target (linear interpolation
    between the two bracketing grid points; saved NFE grows with delta)."""
    deltas, saved = np.asarray(deltas, np.float64), np.asarray(saved, np.float64)
    if deltas.shape != saved.shape or deltas.size == 0:
        raise ValueError("deltas and saved must be non-empty and of the same shape")
    if not 0.0 <= target_saved <= 1.0:
        raise ValueError(f"target_saved must be in [0, 1], got {target_saved}")
    order = np.argsort(deltas)
    d, s = deltas[order], np.maximum.accumulate(saved[order])  # enforce monotone
    if target_saved <= s[0]:
        return float(d[0])
    if target_saved >= s[-1]:
        return float(d[-1])
    i = int(np.searchsorted(s, target_saved))
    lo, hi = i - 1, i
    if s[hi] == s[lo]:
        return float(d[hi])
    w = (target_saved - s[lo]) / (s[hi] - s[lo])
    return float(d[lo] + w * (d[hi] - d[lo]))


def grid_rollout(env, policy, params, grid: np.ndarray, episodes_per_delta: int, steps: int, seed: int,
                 chunk_steps: int | None = None, progress=None, target_returns: np.ndarray | None = None):
    """The RolloutResult of the same `episodes_per_delta` episodes under every threshold of `grid`, one batch
    (grid-major: episode j of threshold i is row i * episodes_per_delta + j); `chunk_steps` and `progress`
    as `make_rollout`'s (pieces that report, and stop once every episode ended). With `target_returns`
    (an Ensemble Action planner reading `params.target_return`), every (target, threshold) pair: row
    (t * len(grid) + i) * episodes_per_delta + j, still the same episodes throughout."""
    import jax
    import jax.numpy as jnp

    from jaxplan.envs.rollout import make_rollout

    if target_returns is not None and (np.ndim(target_returns) != 1 or len(target_returns) == 0):
        raise ValueError(f"target_returns must be a non-empty 1-D array, got {target_returns!r}")
    n_targets = 1 if target_returns is None else len(target_returns)
    rows = len(grid) * episodes_per_delta
    deltas = jnp.tile(jnp.repeat(jnp.asarray(grid, jnp.float32), episodes_per_delta), n_targets)
    params = params._replace(delta=deltas)
    if target_returns is not None:
        params = params._replace(target_return=jnp.repeat(jnp.asarray(target_returns, jnp.float32), rows))
    # Every (target, threshold) runs the same episodes (initial states and keys): differences are theirs.
    run = make_rollout(env, policy, steps, chunk_steps=chunk_steps)
    return run(jax.random.PRNGKey(seed), int(deltas.shape[0]), params, repeats=n_targets * len(grid), progress=progress)


def rollout_over_grid(env, policy, params, grid: np.ndarray, episodes_per_delta: int, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """One batched rollout of the same `episodes_per_delta` episodes under every threshold of `grid`
    (an Ensemble Action planner reading `params.delta`): raw returns and saved NFE, each (grid size, episodes)."""
    from jaxplan.planners.ensemble_action import saved_nfe

    res = grid_rollout(env, policy, params, grid, episodes_per_delta, steps, seed)
    shape = (len(grid), episodes_per_delta)
    return np.asarray(res.returns).reshape(shape), np.asarray(saved_nfe(res.policy_state)).reshape(shape)


def calibrate_by_rollout(
    env,
    policy,
    params,
    grid: np.ndarray,
    target_saved: float,
    *,
    episodes_per_delta: int = 4,
    steps: int = 100,
    seed: int = 0,
) -> tuple[float, np.ndarray]:
    """Delta for a target saved NFE from one batched rollout over a grid of thresholds.

    `policy` is an Ensemble Action planner that reads its threshold from `params.delta`
    (a `PlannerParams`); every grid value gets `episodes_per_delta` episodes of `steps` steps,
    all in one call. Use seeds apart from the reported ones. Returns (delta, saved per grid value).
    """
    grid = np.asarray(grid, np.float64)
    if grid.ndim != 1 or grid.size == 0:
        raise ValueError("grid must be a non-empty 1-D array of thresholds")
    _, saved = rollout_over_grid(env, policy, params, grid, episodes_per_delta, steps, seed)
    saved = saved.mean(1)
    return pick_delta(grid, saved, target_saved), saved


def pick_delta_by_return(deltas: np.ndarray, returns: np.ndarray, reference: float, tolerance: float = 5.0) -> float:
    """The largest threshold whose validation return is within `tolerance` of `reference` (DD's
    return, delta = 0); the smallest threshold if none is (it saves least, so it is safest)."""
    deltas, returns = np.asarray(deltas, np.float64), np.asarray(returns, np.float64)
    if deltas.shape != returns.shape or deltas.size == 0:
        raise ValueError("deltas and returns must be non-empty and of the same shape")
    if tolerance < 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    ok = returns >= reference - tolerance
    return float(deltas[ok].max()) if ok.any() else float(deltas.min())


def pick_most_saved_by_return(deltas: np.ndarray, returns: np.ndarray, saved: np.ndarray, reference: float,
                              tolerance: float = 5.0) -> int:
    """Index of the candidate (e.g. a (return condition, threshold) pair) that saves the most NFE while its
    validation return stays within `tolerance` of `reference` (DD's at the paper's condition); ties go to the
    higher return, then the lower threshold. None within it: -1 (the caller keeps its reference's own choice)."""
    arrays = [np.asarray(a, np.float64) for a in (deltas, returns, saved)]
    if any(a.shape != arrays[0].shape for a in arrays) or arrays[0].ndim != 1 or arrays[0].size == 0:
        raise ValueError("deltas, returns and saved must be non-empty 1-D arrays of one shape")
    if tolerance < 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    deltas, returns, saved = arrays
    ok = np.flatnonzero(returns >= reference - tolerance)
    if ok.size == 0:
        return -1
    order = np.lexsort((deltas[ok], -returns[ok], -saved[ok]))  # last key first: most saved, then return, then delta
    return int(ok[order[0]])


def select_by_rollout(
    env,
    policy,
    params,
    grid: np.ndarray,
    score_fn,
    *,
    tolerance: float = 5.0,
    episodes_per_delta: int = 4,
    steps: int = 1000,
    seed: int = 0,
) -> tuple[float, dict]:
    """Delta chosen on validation seeds by return: full episodes for delta = 0 (DD) and every grid
    value in one batched rollout, then the largest delta within `tolerance` of DD's return.

    `score_fn` maps raw returns to the reported scale (e.g. normalized x100). Use a `seed` apart
    from the reported ones. Returns (delta, a record of the grid, returns and saved NFE)."""
    grid = np.asarray(grid, np.float64)
    if grid.ndim != 1 or grid.size == 0 or (grid < 0).any():
        raise ValueError("grid must be a non-empty 1-D array of thresholds >= 0")
    grid = np.unique(np.concatenate([[0.0], grid]))
    returns, saved = rollout_over_grid(env, policy, params, grid, episodes_per_delta, steps, seed)
    returns, saved = np.asarray(score_fn(returns)).mean(1), saved.mean(1)
    delta = pick_delta_by_return(grid, returns, float(returns[0]), tolerance)
    return delta, {"grid": grid.tolist(), "returns": returns.tolist(), "saved": saved.tolist(), "reference_return": float(returns[0]),
                   "tolerance": tolerance, "episodes_per_delta": episodes_per_delta, "steps": steps, "seed": seed, "rule": "largest delta within tolerance of DD's validation return"}
