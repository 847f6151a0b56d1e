"""Whole-episode splits of a dataset: a held-out part for checking a model on data it was not trained on."""

from __future__ import annotations

import numpy as np

from jaxplan.data.dataset import Dataset

__all__ = ["split_episodes"]


def _rows(dataset: Dataset, keep: np.ndarray) -> Dataset:
    """The steps where ``keep`` is True, as a new Dataset (metadata shared by value)."""
    take = lambda a: None if a is None else a[keep]
    return Dataset(
        observations=take(dataset.observations),
        actions=take(dataset.actions),
        rewards=take(dataset.rewards),
        terminals=take(dataset.terminals),
        timeouts=take(dataset.timeouts),
        next_observations=take(dataset.next_observations),
        infos={k: take(v) for k, v in dataset.infos.items()},
        metadata=dict(dataset.metadata),
    )


def split_episodes(dataset: Dataset, fraction: float, seed: int = 0) -> tuple[Dataset, Dataset]:
    """(kept, held_out): ``round(fraction * episodes)`` whole episodes, drawn by ``seed``, go to held_out.

    Episodes are never cut, so no held-out transition shares an episode with a kept one; both
    parts keep the dataset's order of episodes. ValueError unless both parts get at least one.
    """
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must be in (0, 1), got {fraction}")
    n = dataset.num_episodes
    held = int(round(fraction * n))
    if not 1 <= held < n:
        raise ValueError(
            f"holding out {fraction:g} of {n} episodes leaves {held} held out and {n - held} kept; "
            "each part needs at least one episode (use a larger dataset or another fraction)"
        )
    chosen = np.zeros(n, bool)
    chosen[np.random.default_rng(seed).choice(n, size=held, replace=False)] = True
    # Every episode but the last ends on a flagged step, so taking whole episodes keeps every boundary.
    rows = np.repeat(chosen, dataset.episode_lengths)
    return _rows(dataset, ~rows), _rows(dataset, rows)
