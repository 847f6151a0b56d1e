"""Decision Diffuser windows, return labels and inverse-dynamics transitions."""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

from jaxplan.data import (
    Dataset,
    discounted_returns,
    fit_normalizer,
    gather_windows,
    make_window_data,
    sample_transitions,
    sample_windows,
    transition_arrays,
    windows_per_episode,
)

LENGTHS = (5, 3)  # episode 0 terminates, episode 1 times out


def _dataset(with_next: bool = True) -> Dataset:
    """Two episodes; observation = (episode id + 1, step + 1) so rows are recognisable."""
    ep = np.concatenate([np.full(n, i) for i, n in enumerate(LENGTHS)])
    step = np.concatenate([np.arange(n) for n in LENGTHS])
    obs = np.stack([ep + 1.0, step + 1.0], axis=1).astype(np.float32)
    n = len(ep)
    terminals, timeouts = np.zeros(n, bool), np.zeros(n, bool)
    terminals[LENGTHS[0] - 1] = True
    timeouts[-1] = True
    return Dataset(
        observations=obs,
        actions=np.stack([ep, step], axis=1).astype(np.float32) / 10,
        rewards=np.ones(n, np.float32),
        terminals=terminals,
        timeouts=timeouts,
        next_observations=obs + np.array([0.0, 1.0], np.float32) if with_next else None,
    )


def _norm(d: Dataset):
    return fit_normalizer("minmax", d.observations)


def test_discounted_returns_by_hand():
    np.testing.assert_allclose(discounted_returns([1, 2, 3], True, gamma=0.5, termination_penalty=-10), [0.25, -1.5, -7])
    np.testing.assert_allclose(discounted_returns([1, 1], False, gamma=0.5, termination_penalty=-10), [1.5, 1.0])
    assert discounted_returns([], True).shape == (0,)


@pytest.mark.parametrize("horizon, max_path_length, expected", [(4, 1000, [5, 3]), (4, 6, [3, 3]), (3, 3, [1, 1]), (2, 4, [3, 3])])
def test_window_count_matches_formula(horizon, max_path_length, expected):
    d = _dataset()
    wd = make_window_data(d, _norm(d), horizon, returns_scale=1.0, max_path_length=max_path_length)
    np.testing.assert_array_equal(windows_per_episode(d.episode_lengths, horizon, max_path_length), expected)
    assert wd.num_windows == sum(expected)
    # Formula: every start 0..min(L - 1, max_path_length - H), inclusive.
    assert wd.num_windows == sum(min(n - 1, max_path_length - horizon) + 1 for n in LENGTHS)


def test_single_step_episode_contributes_a_window():
    assert list(windows_per_episode(np.array([1, 2]), 4, 1000)) == [1, 2]


def test_layout_padding_and_labels():
    d, h = _dataset(), 4
    norm = _norm(d)
    wd = make_window_data(d, norm, h, returns_scale=10.0, gamma=0.5, termination_penalty=-100.0)
    flat = np.asarray(wd.observations)
    normed = np.asarray(norm.normalize(d.observations))
    assert flat.shape == (8 + 2 * h, 2)
    np.testing.assert_allclose(flat[0:5], normed[0:5])
    np.testing.assert_array_equal(flat[5 : 5 + h], 0.0)  # zeros after normalization
    np.testing.assert_allclose(flat[5 + h : 8 + h], normed[5:8])
    np.testing.assert_array_equal(flat[8 + h :], 0.0)
    np.testing.assert_array_equal(wd.starts, [0, 1, 2, 3, 4, 9, 10, 11])
    # Episode 0 (terminal, rewards 1): the -100 lands on its last reward; episode 1 (timeout): none.
    g0 = discounted_returns(np.array([1, 1, 1, 1, -99.0]), False, gamma=0.5)
    np.testing.assert_allclose(wd.returns[:5], g0 / 10, rtol=1e-6)
    np.testing.assert_allclose(wd.returns[5:], np.array([1.75, 1.5, 1.0]) / 10, rtol=1e-6)
    # The last window of episode 0 starts at its last step and runs into the padding.
    x, r = gather_windows(wd, np.array([4]))
    np.testing.assert_allclose(x[0, 0], normed[4])
    np.testing.assert_array_equal(x[0, 1:], 0.0)
    np.testing.assert_allclose(r, [[-9.9]], rtol=1e-6)


def test_reference_style_padding():
    d = _dataset()
    norm = _norm(d)
    wd = make_window_data(d, norm, 4, returns_scale=1.0, pad_value="normalized_zero")
    np.testing.assert_allclose(np.asarray(wd.observations)[5:9], np.tile(norm.normalize(np.zeros(2)), (4, 1)))


def test_sample_windows_under_jit_returns_real_windows():
    d = _dataset()
    wd = make_window_data(d, _norm(d), 3, returns_scale=400.0)
    all_x, all_r = (np.asarray(a) for a in gather_windows(wd, np.arange(wd.num_windows)))
    sample = jax.jit(functools.partial(sample_windows, batch_size=64))
    x, r = sample(wd, jax.random.PRNGKey(0))
    assert x.shape == (64, 3, 2) and r.shape == (64, 1)
    for xi, ri in zip(np.asarray(x), np.asarray(r)):
        match = np.flatnonzero(np.all(np.isclose(all_x, xi), axis=(1, 2)))
        assert match.size and np.isclose(all_r[match, 0], ri[0]).any()
    x2, _ = sample(wd, jax.random.PRNGKey(1))
    assert not np.array_equal(x, x2)


def test_window_validation():
    d = _dataset()
    with pytest.raises(ValueError, match="horizon must be >= 2"):
        make_window_data(d, _norm(d), 1, returns_scale=1.0)
    with pytest.raises(ValueError, match="exceeds max_path_length 10"):
        make_window_data(d, _norm(d), 11, returns_scale=1.0, max_path_length=10)
    with pytest.raises(ValueError, match="returns_scale"):
        make_window_data(d, _norm(d), 4, returns_scale=0.0)
    with pytest.raises(ValueError, match="normalizer has 3 dims"):
        make_window_data(d, fit_normalizer("minmax", np.zeros((4, 3))), 4, returns_scale=1.0)


@pytest.mark.parametrize("with_next", [True, False])
def test_transitions_stay_inside_episodes(with_next):
    d = _dataset(with_next)
    norm = _norm(d)
    tr = transition_arrays(d, norm)
    assert len(tr.obs) == (8 if with_next else 8 - 2)
    obs, nxt = np.asarray(norm.unnormalize(tr.obs)), np.asarray(norm.unnormalize(tr.next_obs))
    if with_next:
        np.testing.assert_allclose(tr.next_obs, norm.normalize(d.next_observations), atol=1e-6)
    else:
        np.testing.assert_allclose(nxt[:, 0], obs[:, 0], atol=1e-5)  # same episode
        np.testing.assert_allclose(nxt[:, 1], obs[:, 1] + 1, atol=1e-5)  # the very next step
    # Actions stay raw and line up with their s_t: action = (episode, step) / 10.
    np.testing.assert_allclose(np.asarray(tr.actions) * 10 + 1, obs, atol=1e-4)
    batch = jax.jit(functools.partial(sample_transitions, batch_size=16))(tr, jax.random.PRNGKey(0))
    assert batch.obs.shape == (16, 2) and batch.actions.shape == (16, 2)
    np.testing.assert_allclose(np.asarray(norm.unnormalize(batch.obs)), np.asarray(batch.actions) * 10 + 1, atol=1e-4)
