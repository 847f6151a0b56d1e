"""Normalizers: round trips, the CDF's uniformity, constant dimensions, jit, checkpoint dicts."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.data import NORMALIZER_KINDS, fit_normalizer, normalizer_from_dict, normalizer_to_dict


def _data(n: int = 4000, seed: int = 0) -> np.ndarray:
    """Skewed, heavy-tailed, discrete and constant columns: the cases that break normalizers."""
    rng = np.random.default_rng(seed)
    return np.stack(
        [
            rng.normal(size=n),
            rng.exponential(3.0, size=n),
            rng.standard_t(2.0, size=n) * 5,
            rng.integers(0, 3, size=n).astype(np.float64),  # atoms
            np.full(n, 0.7),  # constant
        ],
        axis=1,
    ).astype(np.float32)


@pytest.mark.parametrize("kind", NORMALIZER_KINDS)
def test_round_trip_on_data_any_batch_shape(kind):
    data = _data()
    norm = fit_normalizer(kind, data)
    y = norm.normalize(data)
    assert y.shape == data.shape and bool(jnp.all(jnp.isfinite(y)))
    back = norm.unnormalize(y)
    continuous = [0, 1, 2, 4]  # a CDF cannot invert an atom's jump exactly except at the atom itself
    np.testing.assert_allclose(np.asarray(back)[:, continuous], data[:, continuous], rtol=1e-4, atol=1e-4)
    batched = data[:60].reshape(3, 4, 5, 5)
    np.testing.assert_allclose(norm.normalize(batched), np.asarray(y[:60]).reshape(3, 4, 5, 5), atol=1e-6)


def test_cdf_round_trip_on_atoms_and_constant():
    data = _data()
    norm = fit_normalizer("cdf", data)
    back = np.asarray(norm.unnormalize(norm.normalize(data)))
    np.testing.assert_allclose(back[:, 3], data[:, 3], atol=1e-5)  # atoms map to their jump's top and back
    y = np.asarray(norm.normalize(data))
    assert np.all(y[:, 4] == 0.0)  # constant dimension -> 0, not NaN
    np.testing.assert_allclose(back[:, 4], 0.7, atol=1e-7)


def test_cdf_is_near_uniform_on_data():
    data = _data()
    norm = fit_normalizer("cdf", data)
    assert norm.quantiles.shape == (5, 1024)
    y = np.asarray(norm.normalize(data))
    for d in range(3):
        assert y[:, d].min() == -1.0 and y[:, d].max() == 1.0
        q = np.linspace(0.01, 0.99, 25)
        np.testing.assert_allclose(np.asarray(norm.normalize(np.quantile(data, q, axis=0)))[:, d], 2 * q - 1, atol=3e-3)
        hist, _ = np.histogram(y[:, d], bins=10, range=(-1, 1))
        np.testing.assert_allclose(hist / len(y), 0.1, atol=0.01)
    # Outside the data's range: clamped to the ends, never NaN.
    far = np.asarray(norm.normalize(np.full((1, 5), 1e6, np.float32)))
    np.testing.assert_array_equal(far, [[1, 1, 1, 1, 0]])


def test_gaussian_and_minmax_ranges():
    data = _data()
    g = fit_normalizer("gaussian", data)
    y = np.asarray(g.normalize(data))
    np.testing.assert_allclose(y[:, :4].mean(0), 0, atol=1e-4)
    np.testing.assert_allclose(y[:, :4].std(0), 1, atol=1e-3)
    assert np.all(y[:, 4] == 0) and float(g.std[4]) == pytest.approx(1e-3)
    m = fit_normalizer("minmax", data)
    y = np.asarray(m.normalize(data))
    np.testing.assert_allclose(y[:, :4].min(0), -1, atol=1e-6)
    np.testing.assert_allclose(y[:, :4].max(0), 1, atol=1e-6)
    np.testing.assert_allclose(y[:, 4], 0, atol=1e-6)


@pytest.mark.parametrize("kind", NORMALIZER_KINDS)
def test_jit_and_dict_round_trip(kind):
    data = _data(500)
    norm = fit_normalizer(kind, data)
    f = jax.jit(lambda n, x: n.unnormalize(n.normalize(x)))  # the normalizer is a pytree argument
    np.testing.assert_allclose(f(norm, data[:50]), norm.unnormalize(norm.normalize(data[:50])), rtol=1e-5, atol=1e-5)
    d = normalizer_to_dict(norm)
    assert d["kind"] == kind and all(isinstance(v, np.ndarray) for k, v in d.items() if k != "kind")
    back = normalizer_from_dict(d)
    assert type(back) is type(norm)
    for a, b in zip(jax.tree_util.tree_leaves(norm), jax.tree_util.tree_leaves(back)):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


def test_errors():
    with pytest.raises(ValueError, match="valid kinds: cdf, gaussian, minmax"):
        fit_normalizer("zscore", _data(10))
    with pytest.raises(ValueError, match="NaN or inf; first bad row 2"):
        fit_normalizer("cdf", np.array([[0.0], [1.0], [np.nan]]))
    with pytest.raises(ValueError, match=r"\[N, D\]"):
        fit_normalizer("gaussian", np.zeros(5))
    with pytest.raises(ValueError, match="last axis of size 5"):
        fit_normalizer("minmax", _data(10)).normalize(jnp.zeros((2, 4)))
    with pytest.raises(ValueError, match="unknown normalizer kind"):
        normalizer_from_dict({"kind": "nope"})
    assert fit_normalizer("cdf", _data(10), num_knots=16).quantiles.shape == (5, 16)
