"""An offline RL dataset in D4RL's flat layout (episodes concatenated), with episode views.

Episodes are delimited by flags: an episode ends at step t when ``terminals[t]`` or
``timeouts[t]`` is set; a trailing segment with no flag at its last step is still an
episode (it ends at N). Nothing here ever drops or reorders steps.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["Dataset", "DatasetError", "concatenate"]


class DatasetError(ValueError):
    """A dataset (in memory or on disk) is malformed; the message names the source and the problem."""


def _as_float32(x: Any) -> np.ndarray:
    """Converts to a float32 array (a no-op copy-free view when it already is one)."""
    return np.asarray(x, dtype=np.float32)


def as_flags(x: Any, key: str, source: str) -> np.ndarray:
    """Converts a 0/1 (or bool) array to bool, refusing any other value instead of guessing."""
    arr = np.asarray(x)
    if arr.dtype == np.bool_:
        return arr
    bad = ~np.isin(arr, (0, 1))
    if bad.any():
        first = int(np.argwhere(bad)[0][0])
        raise DatasetError(
            f"{source}: '{key}' must hold only 0/1 or booleans; index {first} holds {arr.flat[np.argmax(bad)]!r}"
        )
    return arr.astype(np.bool_)


def first_nonfinite_index(x: np.ndarray) -> int | None:
    """Index along axis 0 of the first row holding NaN or inf, or None when all are finite."""
    if x.size == 0 or not np.issubdtype(x.dtype, np.floating):
        return None
    finite = np.isfinite(x)
    if finite.all():
        return None
    rows_ok = finite.reshape(x.shape[0], -1).all(axis=1)
    return int(np.argmin(rows_ok))


@dataclasses.dataclass(frozen=True, eq=False)
class Dataset:
    """Flat offline dataset with D4RL's key names.

    Attributes:
      observations: [N, obs_dim] float32.
      actions: [N, act_dim] float32.
      rewards: [N] float32.
      terminals: [N] bool, true terminations (the MDP ended).
      timeouts: [N] bool, truncations (time limit, or a recorded end with no termination).
      next_observations: [N, obs_dim] float32, or None when the source had none.
      infos: per-step extras, each with leading dimension N (e.g. ``qpos``, ``qvel``).
      metadata: free-form ``str -> scalar | str | array`` (nested keys joined with '/').
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    next_observations: np.ndarray | None = None
    infos: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)
    metadata: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        # Coerce to the documented dtypes; shapes and values are checked by validate().
        set_ = functools.partial(object.__setattr__, self)
        set_("observations", _as_float32(self.observations))
        set_("actions", _as_float32(self.actions))
        set_("rewards", _as_float32(self.rewards))
        set_("terminals", as_flags(self.terminals, "terminals", "Dataset"))
        set_("timeouts", as_flags(self.timeouts, "timeouts", "Dataset"))
        if self.next_observations is not None:
            set_("next_observations", _as_float32(self.next_observations))
        set_("infos", {str(k): np.asarray(v) for k, v in self.infos.items()})
        set_("metadata", dict(self.metadata))

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    @property
    def obs_dim(self) -> int:
        """Size of one observation."""
        return int(self.observations.shape[-1])

    @property
    def action_dim(self) -> int:
        """Size of one action."""
        return int(self.actions.shape[-1])

    @functools.cached_property
    def episode_ends(self) -> np.ndarray:
        """Exclusive end index of every episode, [num_episodes] int64."""
        flagged = np.flatnonzero(self.terminals | self.timeouts) + 1
        n = len(self)
        if n and (flagged.size == 0 or flagged[-1] != n):
            flagged = np.append(flagged, n)  # trailing unflagged segment is an episode too
        return flagged.astype(np.int64)

    @property
    def episode_starts(self) -> np.ndarray:
        """Start index of every episode, [num_episodes] int64."""
        ends = self.episode_ends
        return np.concatenate([[0], ends[:-1]]).astype(np.int64) if ends.size else ends

    @property
    def num_episodes(self) -> int:
        """Number of episodes (flag-delimited segments)."""
        return int(self.episode_ends.size)

    @property
    def episode_lengths(self) -> np.ndarray:
        """Steps in every episode, [num_episodes] int64."""
        return self.episode_ends - self.episode_starts

    @property
    def episode_returns(self) -> np.ndarray:
        """Undiscounted return of every episode, [num_episodes] float64."""
        if not self.num_episodes:
            return np.zeros((0,), np.float64)
        return np.add.reduceat(self.rewards.astype(np.float64), self.episode_starts)

    @property
    def episode_terminated(self) -> np.ndarray:
        """Whether each episode ended in a true termination (terminal flag at its last step)."""
        return self.terminals[self.episode_ends - 1] if self.num_episodes else np.zeros((0,), bool)

    def slice(self, start: int, stop: int) -> "Dataset":
        """Steps [start, stop) as a new Dataset (metadata shared by value)."""
        return Dataset(
            observations=self.observations[start:stop],
            actions=self.actions[start:stop],
            rewards=self.rewards[start:stop],
            terminals=self.terminals[start:stop],
            timeouts=self.timeouts[start:stop],
            next_observations=None if self.next_observations is None else self.next_observations[start:stop],
            infos={k: v[start:stop] for k, v in self.infos.items()},
            metadata=dict(self.metadata),
        )

    def episode(self, i: int) -> "Dataset":
        """Episode ``i`` (negative indices count from the end) as a sub-Dataset."""
        n = self.num_episodes
        if not -n <= i < n:
            raise IndexError(f"episode {i} out of range: the dataset has {n} episodes")
        i %= n
        return self.slice(int(self.episode_starts[i]), int(self.episode_ends[i]))

    def validate(
        self, obs_dim: int | None = None, action_dim: int | None = None, source: str = "Dataset"
    ) -> "Dataset":
        """Checks ranks, lengths, finiteness and sizes; raises DatasetError naming ``source``.

        Args:
          obs_dim: expected observation size, or None to accept any.
          action_dim: expected action size, or None to accept any.
          source: what to call this data in error messages (e.g. a file path).

        Returns:
          self, so calls can be chained.
        """
        ranks = {"observations": 2, "actions": 2, "rewards": 1, "terminals": 1, "timeouts": 1}
        arrays = {k: getattr(self, k) for k in ranks}
        if self.next_observations is not None:
            ranks["next_observations"] = 2
            arrays["next_observations"] = self.next_observations
        for key, rank in ranks.items():
            if arrays[key].ndim != rank:
                raise DatasetError(
                    f"{source}: '{key}' must have rank {rank}, got shape {arrays[key].shape}"
                )
        for key, value in self.infos.items():
            if value.ndim < 1:
                raise DatasetError(f"{source}: 'infos/{key}' must have a leading step axis, got a scalar")
            arrays[f"infos/{key}"] = value
        lengths = {k: int(v.shape[0]) for k, v in arrays.items()}
        if len(set(lengths.values())) > 1:
            listing = ", ".join(f"{k}={n}" for k, n in lengths.items())
            raise DatasetError(f"{source}: arrays have different lengths: {listing}")
        if self.next_observations is not None and self.next_observations.shape != self.observations.shape:
            raise DatasetError(
                f"{source}: 'next_observations' has shape {self.next_observations.shape}, "
                f"'observations' has {self.observations.shape}"
            )
        for key, value in arrays.items():
            bad = first_nonfinite_index(value)
            if bad is not None:
                raise DatasetError(f"{source}: '{key}' holds NaN or inf; first bad index {bad}")
        if obs_dim is not None and self.obs_dim != obs_dim:
            raise DatasetError(
                f"{source}: observations have size {self.obs_dim}, expected {obs_dim}"
            )
        if action_dim is not None and self.action_dim != action_dim:
            raise DatasetError(f"{source}: actions have size {self.action_dim}, expected {action_dim}")
        return self


def concatenate(datasets: Sequence[Dataset], mark_boundaries: bool = True) -> Dataset:
    """Concatenates datasets in order (e.g. medium-expert = medium + expert).

    Args:
      datasets: at least one Dataset; all must agree on sizes, on having next_observations,
        and on their infos keys.
      mark_boundaries: when a part's last step carries no flag, set its timeout so that its
        trailing episode does not merge with the next part's first one. The indices changed
        are recorded in ``metadata['concatenate/boundary_timeouts']``.

    Returns:
      One Dataset; each part's metadata is kept under ``part{i}/<key>``.
    """
    if not datasets:
        raise DatasetError("concatenate: got no datasets")
    first = datasets[0]
    for i, d in enumerate(datasets):
        d.validate(source=f"concatenate part {i}")
        if (d.obs_dim, d.action_dim) != (first.obs_dim, first.action_dim):
            raise DatasetError(
                f"concatenate part {i}: sizes (obs {d.obs_dim}, act {d.action_dim}) differ from "
                f"part 0's (obs {first.obs_dim}, act {first.action_dim})"
            )
        if (d.next_observations is None) != (first.next_observations is None):
            raise DatasetError(
                f"concatenate part {i}: next_observations present in some parts only; refusing to drop them"
            )
        if set(d.infos) != set(first.infos):
            raise DatasetError(
                f"concatenate part {i}: infos keys {sorted(d.infos)} differ from part 0's {sorted(first.infos)}"
            )
    timeouts = [d.timeouts.copy() for d in datasets]
    boundary = []
    offset = 0
    for i, d in enumerate(datasets):
        last = len(d) - 1
        if mark_boundaries and i < len(datasets) - 1 and len(d) and not (d.terminals[last] or d.timeouts[last]):
            timeouts[i][last] = True
            boundary.append(offset + last)
        offset += len(d)
    metadata: dict[str, Any] = {
        "concatenate/num_parts": len(datasets),
        "concatenate/part_lengths": np.array([len(d) for d in datasets], np.int64),
        "concatenate/boundary_timeouts": np.array(boundary, np.int64),
    }
    for i, d in enumerate(datasets):
        metadata.update({f"part{i}/{k}": v for k, v in d.metadata.items()})
    cat = np.concatenate
    return Dataset(
        observations=cat([d.observations for d in datasets]),
        actions=cat([d.actions for d in datasets]),
        rewards=cat([d.rewards for d in datasets]),
        terminals=cat([d.terminals for d in datasets]),
        timeouts=cat(timeouts),
        next_observations=None
        if first.next_observations is None
        else cat([d.next_observations for d in datasets]),
        infos={k: cat([d.infos[k] for d in datasets]) for k in first.infos},
        metadata=metadata,
    )
