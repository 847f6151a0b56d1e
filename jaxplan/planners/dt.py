"""The Decision Transformer as a batch policy for ``jaxplan.envs.make_rollout``.

Returns-to-go need the rewards received, and a batch policy sees only observations
(``step(params, state, obs, active, rng)``); the reward cannot be recovered from a locomotion
observation (Hopper's forward reward is the x displacement over the frame skip, and x is not
observed). So the rewards come in through the observation: run the DT on ``RewardInObs(env)``,
whose observation is ``[obs, r]`` with r the reward of the step that led to it (0 after a
reset). The policy strips that last entry, and keeps per episode

    R_0 = target,   R_t = R_{t-1} - r_{t-1},

which is the reference's evaluation loop (``pred_return = target - reward / scale``); returns,
lengths and termination reported by the rollout are the wrapped env's own, unchanged.

Per-episode state is a shift buffer of the last K steps (rtg / scale, normalized state,
action, timestep) plus a mask that is False on the left padding of the episode's first K - 1
steps, the same layout as the training segments. Each step shifts in (R_t, s_t, t) with a zero
placeholder action (the causal mask hides a_t from the s_t token that predicts it), runs the
network deterministically, and writes the predicted action into the new slot. Finished
episodes keep their state frozen. The policy ignores ``rng``: DT acts deterministically.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import State, Wrapper
from flax import struct

from jaxplan.envs.rollout import Policy
from jaxplan.nets.transformer import make_dt_network

if TYPE_CHECKING:  # jaxplan.training pulls in orbax; the policy needs only the config's fields
    from jaxplan.training.dt import DTTrainConfig

__all__ = ["TARGET_RETURNS", "RewardInObs", "split_reward", "DTParams", "DTPolicyState", "make_dt_policy"]

# The DT paper's evaluation targets (raw returns), high and low, per environment.
TARGET_RETURNS = {"hopper": (3600.0, 1800.0), "walker2d": (5000.0, 2500.0)}


class RewardInObs(Wrapper):
    """Appends the last step's reward to the observation: ``obs' = [obs, r]`` (r = 0 after reset)."""

    @property
    def observation_size(self) -> int:
        return self.env.observation_size + 1

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        return state.replace(obs=jnp.concatenate([state.obs, jnp.zeros_like(state.obs[..., :1])], axis=-1))

    def step(self, state: State, action: jax.Array) -> State:
        nstate = self.env.step(state.replace(obs=state.obs[..., :-1]), action)
        return nstate.replace(obs=jnp.concatenate([nstate.obs, nstate.reward[..., None].astype(nstate.obs.dtype)], axis=-1))


def split_reward(obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``RewardInObs`` observation ``[..., D + 1]`` -> (obs [..., D], last reward [...])."""
    return obs[..., :-1], obs[..., -1]


class DTParams(NamedTuple):
    """What the DT policy reads that is not per-episode."""

    model: Any  # network params (from load_dt / train_dt)
    normalizer: Any  # the state normalizer the network was trained with
    # Overrides make_dt_policy's target return (scalar or [B], raw return units) so that one
    # compiled rollout serves any target.
    target_return: Any = None


@struct.dataclass
class DTPolicyState:
    """Per-episode context of the last K steps ([B]-leading); slot K - 1 is the newest."""

    rtg: jax.Array  # [B, K] returns-to-go / rtg_scale
    states: jax.Array  # [B, K, D] normalized states
    actions: jax.Array  # [B, K, A] actions taken
    timesteps: jax.Array  # [B, K] int32
    mask: jax.Array  # [B, K] bool, False on padding
    returns_to_go: jax.Array  # [B] R_t of the newest slot, raw units (target minus rewards so far)
    t: jax.Array  # [B] int32 env steps taken


def _push(buf: jax.Array, new: jax.Array) -> jax.Array:
    """Drops the oldest slot of ``buf [B, K, ...]`` and appends ``new [B, ...]``."""
    return jnp.concatenate([buf[:, 1:], new[:, None].astype(buf.dtype)], axis=1)


def make_dt_policy(config: "DTTrainConfig", target_return: float | jax.Array) -> Policy:
    """Build a batch `Policy(init, step)` acting with a Decision Transformer.

    Args:
      config: the DT's training config (``load_dt``'s first result); its ``gpt_config``,
        ``rtg_scale`` and ``max_ep_len`` are used.
      target_return: the return to condition on, raw units (e.g. ``TARGET_RETURNS["hopper"][0]``);
        scalar or one per episode; ``DTParams.target_return`` overrides it.
    Returns:
      A `Policy` whose params are `DTParams` and whose state is `DTPolicyState`. It must run on
      ``RewardInObs(env)`` (observations one longer than the network's); anything else is a
      ValueError at trace time.
    """
    gcfg = config.gpt_config
    scale = float(config.rtg_scale)
    net = make_dt_network(gcfg)
    k, d, a = gcfg.context, gcfg.obs_dim, gcfg.action_dim

    def init(params: DTParams, obs: jax.Array, rng: jax.Array) -> DTPolicyState:
        if obs.shape[-1] != d + 1:
            raise ValueError(
                f"the DT policy expects observations of size {d + 1} (obs_dim {d} plus the reward appended by "
                f"RewardInObs), got {obs.shape[-1]}: wrap the env in jaxplan.planners.dt.RewardInObs"
            )
        b = obs.shape[0]
        target = target_return if params.target_return is None else params.target_return
        return DTPolicyState(
            rtg=jnp.zeros((b, k), jnp.float32),
            states=jnp.zeros((b, k, d), jnp.float32),
            actions=jnp.zeros((b, k, a), jnp.float32),
            timesteps=jnp.zeros((b, k), jnp.int32),
            mask=jnp.zeros((b, k), bool),
            returns_to_go=jnp.broadcast_to(jnp.asarray(target, jnp.float32), (b,)),
            t=jnp.zeros((b,), jnp.int32),
        )

    def step(params: DTParams, st: DTPolicyState, obs: jax.Array, active: jax.Array, rng: jax.Array):
        s, r = split_reward(obs)
        rtg_now = st.returns_to_go - r  # r is 0 at t = 0, so R_0 = target
        b = obs.shape[0]
        rtg = _push(st.rtg, rtg_now / scale)
        states = _push(st.states, params.normalizer.normalize(s))
        actions = _push(st.actions, jnp.zeros((b, a), jnp.float32))
        timesteps = _push(st.timesteps, jnp.minimum(st.t, gcfg.max_ep_len - 1))
        mask = _push(st.mask, jnp.ones((b,), bool))
        action = net.apply(params.model, rtg, states, actions, timesteps, mask)[:, -1]
        new = DTPolicyState(
            rtg=rtg,
            states=states,
            actions=actions.at[:, -1].set(action),
            timesteps=timesteps,
            mask=mask,
            returns_to_go=rtg_now,
            t=st.t + 1,
        )

        def keep_finished(x, y):
            p = active.reshape(active.shape + (1,) * (x.ndim - 1))
            return jnp.where(p, x, y)

        return action, jax.tree.map(keep_finished, new, st)

    return Policy(init, step)
