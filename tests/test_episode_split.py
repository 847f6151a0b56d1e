"""jaxplan.data.split_episodes: whole episodes held out, none shared, reproducible by seed."""

import numpy as np
import pytest

from test_training import toy_dataset

from jaxplan.data import split_episodes


def _episode_keys(d):
    """Each episode's first observation, as a hashable key (the toy episodes all start apart)."""
    return {d.observations[s].tobytes() for s in d.episode_starts}


def test_split_keeps_whole_episodes_and_shares_none():
    d = toy_dataset(num_episodes=10, length=7)
    kept, held = split_episodes(d, 0.3, seed=0)
    assert (kept.num_episodes, held.num_episodes) == (7, 3)
    assert len(kept) + len(held) == len(d)
    assert all(n == 7 for n in np.concatenate([kept.episode_lengths, held.episode_lengths]))
    assert not _episode_keys(kept) & _episode_keys(held)
    assert _episode_keys(kept) | _episode_keys(held) == _episode_keys(d)
    # Rows keep their flags: the held part's returns are some of the dataset's episode returns.
    assert set(np.round(held.episode_returns, 6)) <= set(np.round(d.episode_returns, 6))


def test_split_is_reproducible_by_seed():
    d = toy_dataset(num_episodes=10, length=5)
    a, b = split_episodes(d, 0.3, seed=1)[1], split_episodes(d, 0.3, seed=1)[1]
    np.testing.assert_array_equal(a.observations, b.observations)
    others = [split_episodes(d, 0.3, seed=s)[1] for s in range(2, 6)]
    assert any(_episode_keys(o) != _episode_keys(a) for o in others)


@pytest.mark.parametrize("episodes, fraction, match", [
    (10, 0.0, r"in \(0, 1\)"), (10, 1.0, r"in \(0, 1\)"), (10, 0.01, "0 held out"), (1, 0.5, "1 kept|0 kept"),
])
def test_split_that_leaves_a_part_empty_is_an_error(episodes, fraction, match):
    with pytest.raises(ValueError, match=match):
        split_episodes(toy_dataset(num_episodes=episodes, length=5), fraction)
