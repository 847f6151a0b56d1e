"""Per-dimension normalizers as pytrees: fit with numpy, apply with jnp (jittable, any batch shape).

Each normalizer maps the last axis of ``x [..., D]``. ``normalizer_to_dict`` and
``normalizer_from_dict`` turn one into plain numpy arrays plus a kind string and back, so it
can be saved beside a model's parameters.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, ClassVar, Union

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = [
    "CDFNormalizer",
    "GaussianNormalizer",
    "MinMaxNormalizer",
    "Normalizer",
    "NORMALIZER_KINDS",
    "fit_cdf",
    "fit_gaussian",
    "fit_minmax",
    "fit_normalizer",
    "normalizer_to_dict",
    "normalizer_from_dict",
]


def _flatten_last(x: jax.Array, dim: int) -> jax.Array:
    """[..., D] -> [M, D], checking D."""
    if x.shape[-1:] != (dim,):
        raise ValueError(f"expected last axis of size {dim}, got shape {x.shape}")
    return x.reshape(-1, dim)


@struct.dataclass
class CDFNormalizer:
    """Per-dimension empirical CDF mapped to [-1, 1], stored as quantile knots.

    ``quantiles[d, k]`` is the data's ``probs[k]`` quantile in dimension d; the forward map
    interpolates the CDF linearly between knots (clamping outside the data's range), the
    inverse interpolates the quantile function. Constant dimensions map to 0 and back to
    their constant.
    """

    quantiles: jax.Array  # [D, K] float32, nondecreasing along K
    probs: jax.Array  # [K] float32, increasing from 0 to 1
    constant: jax.Array  # [D] bool
    kind: ClassVar[str] = "cdf"

    @property
    def dim(self) -> int:
        """Number of dimensions normalized."""
        return int(self.quantiles.shape[0])

    def normalize(self, x: jax.Array) -> jax.Array:
        """Data space -> [-1, 1]."""
        x = jnp.asarray(x, jnp.float32)
        flat = _flatten_last(x, self.dim)
        # Ties among knots (atoms in the data) map to the top of the CDF jump, as the reference's
        # unique-value empirical CDF does.
        p = jax.vmap(jnp.interp, in_axes=(1, 0, None), out_axes=1)(flat, self.quantiles, self.probs)
        y = jnp.where(self.constant, 0.0, 2.0 * p - 1.0)
        return y.reshape(x.shape)

    def unnormalize(self, y: jax.Array) -> jax.Array:
        """[-1, 1] -> data space (inputs outside [-1, 1] are clamped to the data's range)."""
        y = jnp.asarray(y, jnp.float32)
        flat = _flatten_last(y, self.dim)
        p = (jnp.clip(flat, -1.0, 1.0) + 1.0) / 2.0
        x = jax.vmap(jnp.interp, in_axes=(1, None, 0), out_axes=1)(p, self.probs, self.quantiles)
        return x.reshape(y.shape)


@struct.dataclass
class GaussianNormalizer:
    """(x - mean) / std per dimension; std is floored at fit time."""

    mean: jax.Array  # [D] float32
    std: jax.Array  # [D] float32, > 0
    kind: ClassVar[str] = "gaussian"

    @property
    def dim(self) -> int:
        """Number of dimensions normalized."""
        return int(self.mean.shape[0])

    def normalize(self, x: jax.Array) -> jax.Array:
        """Data space -> standardized."""
        x = jnp.asarray(x, jnp.float32)
        _flatten_last(x, self.dim)
        return (x - self.mean) / self.std

    def unnormalize(self, y: jax.Array) -> jax.Array:
        """Standardized -> data space."""
        y = jnp.asarray(y, jnp.float32)
        _flatten_last(y, self.dim)
        return y * self.std + self.mean


@struct.dataclass
class MinMaxNormalizer:
    """Maps [low, high] to [-1, 1] per dimension (no clipping either way)."""

    low: jax.Array  # [D] float32
    high: jax.Array  # [D] float32, > low
    kind: ClassVar[str] = "minmax"

    @property
    def dim(self) -> int:
        """Number of dimensions normalized."""
        return int(self.low.shape[0])

    def normalize(self, x: jax.Array) -> jax.Array:
        """Data space -> [-1, 1] on the fitted range."""
        x = jnp.asarray(x, jnp.float32)
        _flatten_last(x, self.dim)
        return 2.0 * (x - self.low) / (self.high - self.low) - 1.0

    def unnormalize(self, y: jax.Array) -> jax.Array:
        """[-1, 1] -> data space."""
        y = jnp.asarray(y, jnp.float32)
        _flatten_last(y, self.dim)
        return (y + 1.0) / 2.0 * (self.high - self.low) + self.low


Normalizer = Union[CDFNormalizer, GaussianNormalizer, MinMaxNormalizer]


def _as_fit_data(data: np.ndarray) -> np.ndarray:
    """Checks fit data ([..., D], finite, non-empty) and flattens it to [N, D] float64."""
    data = np.asarray(data, dtype=np.float64)
    if data.ndim < 2:
        raise ValueError(f"normalizer data must be [N, D] (use data[:, None] for one dimension), got {data.shape}")
    data = data.reshape(-1, data.shape[-1])
    if data.shape[0] == 0:
        raise ValueError("cannot fit a normalizer on zero rows")
    if not np.isfinite(data).all():
        row = int(np.argmin(np.isfinite(data).all(axis=1)))
        raise ValueError(f"normalizer data holds NaN or inf; first bad row {row}")
    return data


def fit_cdf(data: np.ndarray, num_knots: int = 1024) -> CDFNormalizer:
    """Fits a CDFNormalizer with ``num_knots`` evenly spaced quantile levels in [0, 1]."""
    if num_knots < 2:
        raise ValueError(f"num_knots must be >= 2, got {num_knots}")
    data = _as_fit_data(data)
    probs = np.linspace(0.0, 1.0, num_knots)
    knots = np.quantile(data, probs, axis=0).T.astype(np.float32)  # [D, K]; ends are min and max
    knots = np.maximum.accumulate(knots, axis=1)  # guard against rounding breaking monotonicity
    constant = data.max(axis=0) == data.min(axis=0)
    return CDFNormalizer(
        quantiles=jnp.asarray(knots), probs=jnp.asarray(probs, jnp.float32), constant=jnp.asarray(constant)
    )


def fit_gaussian(data: np.ndarray, min_std: float = 1e-3) -> GaussianNormalizer:
    """Fits a GaussianNormalizer; std is floored at ``min_std`` so constant dimensions stay finite."""
    if not min_std > 0:
        raise ValueError(f"min_std must be > 0, got {min_std}")
    data = _as_fit_data(data)
    std = np.maximum(data.std(axis=0), min_std)
    return GaussianNormalizer(
        mean=jnp.asarray(data.mean(axis=0), jnp.float32), std=jnp.asarray(std, jnp.float32)
    )


def fit_minmax(data: np.ndarray, min_half_range: float = 1e-3) -> MinMaxNormalizer:
    """Fits a MinMaxNormalizer; ranges narrower than 2 * min_half_range are widened about their centre."""
    if not min_half_range > 0:
        raise ValueError(f"min_half_range must be > 0, got {min_half_range}")
    data = _as_fit_data(data)
    low, high = data.min(axis=0), data.max(axis=0)
    centre = (low + high) / 2.0
    half = np.maximum((high - low) / 2.0, min_half_range)
    narrow = (high - low) / 2.0 < min_half_range
    low = np.where(narrow, centre - half, low)
    high = np.where(narrow, centre + half, high)
    return MinMaxNormalizer(low=jnp.asarray(low, jnp.float32), high=jnp.asarray(high, jnp.float32))


_FITTERS: dict[str, Callable[..., Normalizer]] = {"cdf": fit_cdf, "gaussian": fit_gaussian, "minmax": fit_minmax}
_CLASSES: dict[str, type] = {"cdf": CDFNormalizer, "gaussian": GaussianNormalizer, "minmax": MinMaxNormalizer}
NORMALIZER_KINDS = tuple(_FITTERS)


def _check_kind(kind: str) -> None:
    """Raises ValueError listing the valid kinds when ``kind`` is not one."""
    if kind not in _FITTERS:
        raise ValueError(f"unknown normalizer kind {kind!r}; valid kinds: {', '.join(NORMALIZER_KINDS)}")


def fit_normalizer(kind: str, data: np.ndarray, **kw: Any) -> Normalizer:
    """Fits a normalizer of ``kind`` on ``data``.

    Args:
      kind: one of "cdf", "gaussian", "minmax".
      data: [N, D] (or [..., D]) finite samples.
      **kw: passed to the kind's fitter (``num_knots`` for cdf, ``min_std`` for gaussian,
        ``min_half_range`` for minmax).

    Returns:
      The fitted normalizer (a pytree; its methods are jittable).
    """
    _check_kind(kind)
    return _FITTERS[kind](data, **kw)


def normalizer_to_dict(normalizer: Normalizer) -> dict[str, Any]:
    """Plain numpy arrays plus ``'kind'``, for checkpoints."""
    out: dict[str, Any] = {"kind": normalizer.kind}
    for field in dataclasses.fields(normalizer):
        out[field.name] = np.asarray(getattr(normalizer, field.name))
    return out


def normalizer_from_dict(d: dict[str, Any]) -> Normalizer:
    """Inverse of ``normalizer_to_dict``."""
    kind = d.get("kind")
    kind = kind.decode() if isinstance(kind, bytes) else str(kind)
    _check_kind(kind)
    cls = _CLASSES[kind]
    names = [f.name for f in dataclasses.fields(cls)]
    missing = [n for n in names if n not in d]
    if missing:
        raise ValueError(f"{kind} normalizer dict is missing {missing}")
    return cls(**{n: jnp.asarray(d[n]) for n in names})
