"""Decision Diffuser, Static Plan and Ensemble Action (the paper's Algorithm 1) as batch policies.

All three are one algorithm with a different replanning rule (METHOD.md §2):

- ``dd``: sample a new plan at every env step.
- ``static``: execute a plan to its end (H - 1 actions), then replan.
- ``ensemble_action``: keep executing the plan while the inverse-dynamics ensemble's
  uncertainty u_t about the next planned transition stays below delta; replan when
  u_t >= delta (delta = 0 is DD; delta = +inf is Static; M = 1 means always replan).

The ensemble always sees the *real* current observation and the plan's next state. The
first action of a fresh plan is always executed. Each episode carries its own delta, so a
threshold sweep is one batch, and may carry its own member mask (`PlannerParams.members`), so an
ensemble-size ablation is one batch too, and its own return condition (`PlannerParams.target_return`),
so a grid over (target return, delta) is one batch as well. Plans are sampled only for the episodes that need one
(`compaction.sample_where_needed`), so compute follows the replanning decision.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
from flax import struct

from jaxplan.envs.rollout import Policy
from jaxplan.nets.ensemble import EnsembleConfig, predict
from jaxplan.planners.compaction import chunk_sizes_for, sample_where_needed

METHODS = ("dd", "static", "ensemble_action")


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """How a planner replans; defaults are the paper's (H = 100, target return 0.9)."""

    method: str = "ensemble_action"
    horizon: int = 100
    target_return: float = 0.9  # normalised return the diffuser is conditioned on
    nfe_per_plan: int = 200  # network evaluations per plan (K x 2 with guidance), for counting
    # Sub-batch sizes for the sampler, as fractions of the batch (one compile each).
    chunk_fractions: tuple[float, ...] = (1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"unknown planner method {self.method!r}; valid: {list(METHODS)}")
        if self.horizon < 2:
            raise ValueError(f"horizon must be >= 2 (a plan needs a next state), got {self.horizon}")
        chunk_sizes_for(1, self.chunk_fractions)  # validates the fractions

    def replace(self, **changes) -> "PlannerConfig":
        """A copy with `changes` applied."""
        return dataclasses.replace(self, **changes)


class PlannerParams(NamedTuple):
    """Everything the planner reads that is not per-episode: networks and normalisers."""

    unet: Any  # diffusion model (EMA) parameters
    ensemble: Any  # stacked inverse-dynamics member parameters
    diffuser_normalizer: Any  # normaliser the diffuser's states live in
    ensemble_normalizer: Any  # normaliser of the ensemble's inputs
    # Threshold(s) overriding make_planner's `delta` (scalar or [B]); passing it here lets one
    # compiled rollout serve any threshold. A [B] array may be shorter than a padded batch.
    delta: Any = None
    # Member mask(s), [M] or [B, M] (nonzero = in the ensemble; None: all M): each episode acts and
    # decides with its own sub-ensemble, so one compiled rollout serves every member subset (the
    # ensemble-size ablation). A row with one member always replans (M = 1). A [B, M] array may be
    # shorter than a padded batch.
    members: Any = None
    # Return condition(s) overriding `PlannerConfig.target_return` (scalar or [B]): one compiled
    # rollout serves several conditions, e.g. a grid of (target return, delta). A [B] array may be
    # shorter than a padded batch.
    target_return: Any = None


@struct.dataclass
class PlannerState:
    """Per-episode planner state ([B]-leading) plus batch-level counters (scalars)."""

    plan: jax.Array  # [B, H, obs_dim] current plan, in raw state units
    index: jax.Array  # [B] position in the plan of the next target state (H: no plan left)
    delta: jax.Array  # [B] replanning threshold
    steps: jax.Array  # [B] env steps taken
    replans: jax.Array  # [B] plans sampled for this episode
    last_u: jax.Array  # [B] uncertainty of the last executed action
    sampler_calls: jax.Array  # [] sub-batch sampler invocations (denoiser runs of K steps)
    sampler_rows: jax.Array  # [] rows those invocations processed (padding included)


def saved_nfe(state: PlannerState) -> jax.Array:
    """Per-episode fraction of env steps that needed no new plan (the paper's saved NFE)."""
    return 1.0 - state.replans / jnp.maximum(state.steps, 1)


def _per_episode(value: float | jax.Array, b: int, row: tuple[int, ...] = ()) -> jax.Array:
    """One value of shape `row` per episode, [b, *row], from one value or a [B', *row] array, B' <= b
    (a threshold: row (); a member mask: row (M,)).

    A shorter array is padded with its last row: `make_rollout` pads a batch to a multiple
    of the device count with copies of its last episode, so a per-episode value given for
    the B requested episodes still fits the padded batch.
    """
    v = jnp.asarray(value, jnp.float32)
    if v.ndim == len(row) + 1 and 0 < v.shape[0] < b:
        v = jnp.concatenate([v, jnp.repeat(v[-1:], b - v.shape[0], axis=0)])
    return jnp.broadcast_to(v, (b, *row))


def plan_action(
    ensemble_config: EnsembleConfig, ensemble: Any, normalizer: Any, obs: jax.Array, plan: jax.Array, index: jax.Array,
    members: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """The ensemble's action [B, A] and uncertainty [B] for reaching plan[b, index[b]] (clipped to H - 1) from obs;
    `members` ([B, M] mask, optional) picks each row's sub-ensemble."""
    h = plan.shape[1]
    target = jnp.take_along_axis(plan, jnp.clip(index, 0, h - 1)[:, None, None], axis=1)[:, 0]
    return predict(ensemble_config, ensemble, normalizer.normalize(obs), normalizer.normalize(target), members)


def make_planner(
    sample_fn: Callable[[Any, jax.Array, jax.Array, jax.Array], jax.Array],
    ensemble_config: EnsembleConfig,
    config: PlannerConfig,
    delta: float | jax.Array = 0.0,
) -> Policy:
    """Build a batch `Policy(init, step)` for `jaxplan.envs.make_rollout`.

    Args:
      sample_fn: `sample(unet_params, keys [C], obs_normalized [C, D], target_return) -> plan
        [C, H, D]` (normalised), e.g. `jaxplan.diffusion.make_sampler(...)`, with one key per row.
      ensemble_config: the inverse-dynamics ensemble's config (head, uncertainty form, M).
      config: the replanning rule and bookkeeping.
      delta: threshold for `ensemble_action` (scalar or one per episode); ignored otherwise.
    Returns:
      A `Policy` whose params are `PlannerParams` and whose state is `PlannerState`.
    """
    h = config.horizon
    always = config.method == "dd" or (config.method == "ensemble_action" and ensemble_config.members == 1)

    def init(params: PlannerParams, obs: jax.Array, rng: jax.Array) -> PlannerState:
        b, d = obs.shape
        zi = jnp.zeros((b,), jnp.int32)
        return PlannerState(
            plan=jnp.zeros((b, h, d), jnp.float32),
            index=jnp.full((b,), h, jnp.int32),
            delta=_per_episode(delta if params.delta is None else params.delta, b),
            steps=zi,
            replans=zi,
            last_u=jnp.zeros((b,), jnp.float32),
            sampler_calls=jnp.zeros((), jnp.int32),
            sampler_rows=jnp.zeros((), jnp.int32),
        )

    def step(params: PlannerParams, st: PlannerState, obs: jax.Array, active: jax.Array, rng: jax.Array):
        b = obs.shape[0]
        mask = None if params.members is None else _per_episode(params.members, b, jnp.shape(params.members)[-1:])

        def act(plan: jax.Array, index: jax.Array):
            return plan_action(ensemble_config, params.ensemble, params.ensemble_normalizer, obs, plan, index, mask)

        exhausted = st.index >= h
        if always:
            need = active
        elif config.method == "static":
            need = active & exhausted
        else:
            a_keep, u_next = act(st.plan, st.index)
            need = active & (exhausted | ~(u_next < st.delta))  # NaN u also replans
            if mask is not None:
                need = need | (active & (jnp.sum(mask != 0, axis=-1) <= 1))  # a one-member row always replans

        dn = params.diffuser_normalizer
        # The sampler's per-row inputs: the observation, and the return condition when it is per episode.
        per_target = params.target_return is not None
        inputs = (obs, _per_episode(params.target_return, b)) if per_target else obs

        def sample_rows(keys, rows):
            obs_rows, target = rows if per_target else (rows, config.target_return)
            plan = sample_fn(params.unet, keys, dn.normalize(obs_rows), target)
            return dn.unnormalize(plan)

        if b == 1 and not always and config.method == "ensemble_action":
            # One episode: without a new plan the action is the decision pass's own (same obs,
            # plan and index), so one conditional holds the sampler and the second ensemble
            # pass (2-core CPU, session 13: a step without a plan 2.24 -> 1.25 ms, bench_host_step.py).
            one, zero = jnp.ones((), jnp.int32), jnp.zeros((), jnp.int32)

            def replan(_):
                plan = sample_rows(rng, inputs).astype(st.plan.dtype)
                index = jnp.ones_like(st.index)
                return (plan, index, *act(plan, index), one, one)

            def keep(_):
                return st.plan, st.index, a_keep, u_next, zero, zero

            plan, index, action, u, calls, rows = jax.lax.cond(need[0], replan, keep, None)
        else:
            plan, calls, rows = sample_where_needed(
                sample_rows, need, rng, inputs, st.plan, chunk_sizes_for(b, config.chunk_fractions)
            )
            index = jnp.where(need, 1, st.index)
            action, u = act(plan, index)
        live = active.astype(jnp.int32)
        new = st.replace(
            plan=plan,
            index=index + live,
            steps=st.steps + live,
            replans=st.replans + need.astype(jnp.int32),
            last_u=jnp.where(active, u, st.last_u),
            sampler_calls=st.sampler_calls + calls,
            sampler_rows=st.sampler_rows + rows,
        )
        return action, new

    return Policy(init, step)
