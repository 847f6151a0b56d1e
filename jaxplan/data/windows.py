"""Decision Diffuser training data: state windows with return labels, and inverse-dynamics pairs.

Built once with numpy, then held on the device as pytrees so that the jitted training step
samples its own batches (``sample_windows``, ``sample_transitions``) with no host round trip.

Layout of ``WindowData.observations``: the normalized observations of episode 0, then H pad
rows, then episode 1, then H pad rows, ... A window starting at step s of an episode of
length L covers rows [s, s + H) of that block; since s <= L - 1 it never leaves the block.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxplan.data.dataset import Dataset
from jaxplan.data.normalizers import Normalizer

__all__ = [
    "WindowData",
    "Transitions",
    "discounted_returns",
    "windows_per_episode",
    "make_window_data",
    "gather_windows",
    "sample_windows",
    "transition_arrays",
    "sample_transitions",
    "PAD_VALUES",
]

PAD_VALUES = ("zero", "normalized_zero")


@struct.dataclass
class WindowData:
    """Every training window of a dataset, device-resident.

    Attributes:
      observations: [N + E * H, obs_dim] normalized observations, H pad rows after each episode.
      starts: [W] int32 row in ``observations`` where each window begins.
      returns: [W] float32 return label of each window (discounted return-to-go / returns_scale).
      horizon: H, static.
    """

    observations: jax.Array
    starts: jax.Array
    returns: jax.Array
    horizon: int = struct.field(pytree_node=False)

    @property
    def num_windows(self) -> int:
        """Number of windows W."""
        return int(self.starts.shape[0])

    @property
    def obs_dim(self) -> int:
        """Size of one observation."""
        return int(self.observations.shape[-1])


class Transitions(NamedTuple):
    """(s_t, s_{t+1}, a_t) triples for inverse dynamics; observations normalized."""

    obs: jax.Array  # [T, obs_dim]
    next_obs: jax.Array  # [T, obs_dim]
    actions: jax.Array  # [T, act_dim]


def _check_horizon(horizon: int, max_path_length: int) -> None:
    """Raises ValueError unless 2 <= horizon <= max_path_length."""
    if horizon < 2:
        raise ValueError(f"horizon must be >= 2 (a plan needs s_t and s_t+1), got {horizon}")
    if horizon > max_path_length:
        raise ValueError(f"horizon {horizon} exceeds max_path_length {max_path_length}")


def discounted_returns(
    rewards: np.ndarray, terminal: bool, gamma: float = 0.99, termination_penalty: float = -100.0
) -> np.ndarray:
    """Return-to-go of one episode at every step; the penalty is added to the last reward iff ``terminal``.

    Args:
      rewards: [L] rewards of one episode.
      terminal: whether the episode truly terminated (False for a timeout / truncation).
      gamma: discount.
      termination_penalty: added to the final reward of a terminated episode (0 to disable).

    Returns:
      [L] float64, ``G[t] = sum_{k >= t} gamma^(k - t) r_k``.
    """
    r = np.array(rewards, dtype=np.float64)
    if r.ndim != 1:
        raise ValueError(f"rewards must be one episode's [L] array, got shape {r.shape}")
    if terminal and r.size:
        r[-1] += termination_penalty
    out = np.empty_like(r)
    acc = 0.0
    # A plain backward recursion: exact and stable for any episode length (gamma^-t is not).
    for t in range(r.size - 1, -1, -1):
        acc = r[t] + gamma * acc
        out[t] = acc
    return out


def windows_per_episode(lengths: np.ndarray, horizon: int, max_path_length: int = 1000) -> np.ndarray:
    """Windows per episode: starts 0..min(L - 1, max_path_length - H), inclusive."""
    lengths = np.asarray(lengths, np.int64)
    last_start = np.minimum(lengths - 1, max_path_length - horizon)
    return np.where(lengths > 0, np.maximum(last_start, 0) + 1, 0)


def make_window_data(
    dataset: Dataset,
    normalizer: Normalizer,
    horizon: int,
    returns_scale: float,
    gamma: float = 0.99,
    termination_penalty: float = -100.0,
    max_path_length: int = 1000,
    pad_value: str = "zero",
) -> WindowData:
    """Builds every Decision Diffuser training window of ``dataset``.

    Args:
      dataset: episodes delimited by terminals/timeouts.
      normalizer: fitted on observations; applied before padding.
      horizon: H, states per window.
      returns_scale: return labels are divided by it (400 for hopper in the DD config).
      gamma: discount of the return label.
      termination_penalty: added to the last reward of truly terminated episodes.
      max_path_length: windows start no later than max_path_length - H.
      pad_value: "zero" pads with zeros after normalization; "normalized_zero" pads with
        normalize(0), which is what the DD reference code's padded buffer amounts to.

    Returns:
      WindowData with one entry per (episode, start) pair, episodes in dataset order.
    """
    _check_horizon(horizon, max_path_length)
    if not returns_scale > 0:
        raise ValueError(f"returns_scale must be > 0, got {returns_scale}")
    if pad_value not in PAD_VALUES:
        raise ValueError(f"unknown pad_value {pad_value!r}; valid: {', '.join(PAD_VALUES)}")
    if len(dataset) == 0:
        raise ValueError("cannot build windows from an empty dataset")
    if normalizer.dim != dataset.obs_dim:
        raise ValueError(f"normalizer has {normalizer.dim} dims, observations have {dataset.obs_dim}")
    n, dim, h = len(dataset), dataset.obs_dim, horizon
    lengths, ep_starts = dataset.episode_lengths, dataset.episode_starts
    num_eps = lengths.size

    normed = np.asarray(normalizer.normalize(dataset.observations), np.float32)
    pad_row = np.zeros((dim,), np.float32)
    if pad_value == "normalized_zero":
        pad_row = np.asarray(normalizer.normalize(jnp.zeros((dim,))), np.float32)
    flat = np.broadcast_to(pad_row, (n + num_eps * h, dim)).copy()
    step_episode = np.repeat(np.arange(num_eps), lengths)
    flat[np.arange(n) + h * step_episode] = normed
    block_offsets = ep_starts + h * np.arange(num_eps)  # row of each episode's first step in `flat`

    counts = windows_per_episode(lengths, h, max_path_length)
    win_episode = np.repeat(np.arange(num_eps), counts)
    win_step = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    terminated = dataset.episode_terminated
    rtg = np.concatenate(
        [
            discounted_returns(dataset.rewards[s : s + l], bool(term), gamma, termination_penalty)
            for s, l, term in zip(ep_starts, lengths, terminated)
        ]
    )
    labels = rtg[ep_starts[win_episode] + win_step] / returns_scale
    return WindowData(
        observations=jnp.asarray(flat),
        starts=jnp.asarray(block_offsets[win_episode] + win_step, jnp.int32),
        returns=jnp.asarray(labels, jnp.float32),
        horizon=h,
    )


def gather_windows(window_data: WindowData, index: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Windows ``index [B]`` -> (x [B, H, obs_dim], returns [B, 1]); jittable."""
    take = functools.partial(jax.lax.dynamic_slice_in_dim, window_data.observations, slice_size=window_data.horizon)
    x = jax.vmap(take)(window_data.starts[index])
    return x, window_data.returns[index][:, None]


def sample_windows(window_data: WindowData, rng: jax.Array, batch_size: int) -> tuple[jax.Array, jax.Array]:
    """Uniformly samples windows (with replacement); pure and jittable with static ``batch_size``.

    Args:
      window_data: from make_window_data.
      rng: a PRNG key.
      batch_size: B.

    Returns:
      (x [B, H, obs_dim] normalized states, returns [B, 1] labels).
    """
    index = jax.random.randint(rng, (batch_size,), 0, window_data.starts.shape[0])
    return gather_windows(window_data, index)


def transition_rows(dataset: Dataset) -> np.ndarray:
    """The rows t that ``raw_transitions`` returns, in its order: every row with ``next_observations``,
    else every row but each episode's last."""
    if dataset.next_observations is not None:
        return np.arange(len(dataset))
    keep = np.ones(len(dataset), bool)
    keep[dataset.episode_ends - 1] = False
    return np.flatnonzero(keep)


def transitions_at(dataset: Dataset, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s_t, s_{t+1}, a_t) at the given rows t (some of ``transition_rows``), as host arrays."""
    nxt = dataset.next_observations[rows] if dataset.next_observations is not None else dataset.observations[rows + 1]
    return dataset.observations[rows], nxt, dataset.actions[rows]


def raw_transitions(dataset: Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s_t, s_{t+1}, a_t) as host arrays, never across an episode boundary (see ``transition_arrays``)."""
    if dataset.next_observations is not None:
        return dataset.observations, dataset.next_observations, dataset.actions
    return transitions_at(dataset, transition_rows(dataset))


def transition_arrays(
    dataset: Dataset, normalizer: Normalizer, action_normalizer: Normalizer | None = None
) -> Transitions:
    """Inverse-dynamics pairs (s_t, s_{t+1}) -> a_t, never across an episode boundary.

    With ``next_observations`` every step is used; without, s_{t+1} = observations[t + 1]
    inside the episode and only each episode's last step is left out.

    Args:
      dataset: the offline data.
      normalizer: applied to both observations.
      action_normalizer: applied to actions if given (the DD reference trains on normalized
        actions); None keeps actions raw.

    Returns:
      Transitions of device arrays.
    """
    if normalizer.dim != dataset.obs_dim:
        raise ValueError(f"normalizer has {normalizer.dim} dims, observations have {dataset.obs_dim}")
    obs, nxt, act = raw_transitions(dataset)
    if obs.shape[0] == 0:
        raise ValueError("no transitions: every episode has a single step and next_observations is absent")
    return normalize_transitions(obs, nxt, act, normalizer, action_normalizer)


def normalize_transitions(
    obs: np.ndarray, next_obs: np.ndarray, actions: np.ndarray, normalizer: Normalizer,
    action_normalizer: Normalizer | None = None,
) -> Transitions:
    """Host (s_t, s_{t+1}, a_t) as device Transitions: both states normalized, actions raw unless ``action_normalizer``."""
    act = jnp.asarray(actions) if action_normalizer is None else action_normalizer.normalize(actions)
    return Transitions(obs=normalizer.normalize(obs), next_obs=normalizer.normalize(next_obs), actions=act)


def sample_transitions(arrays: Transitions, rng: jax.Array, batch_size: int) -> Transitions:
    """Uniformly samples ``batch_size`` transitions (with replacement); jittable with static batch_size."""
    index = jax.random.randint(rng, (batch_size,), 0, arrays[0].shape[0])
    return Transitions(*(a[index] for a in arrays))
