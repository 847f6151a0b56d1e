"""Compatibility shim: brax 0.14.2 on jax >= 0.10 (google/brax issue #671).

brax 0.14.2's `ppo.train`, `sac.train`, `apg.train` and `brax/training/pmap.py` call
`jax.device_put_replicated`, which jax 0.10 removed (brax's main branch no longer needs it; no
release has the fix yet). `install()` defines a faithful replacement on the `jax` module when,
and only when, jax lacks it: every leaf is stacked along a new leading axis of length
`len(devices)` and sharded one slice per device, which is what `pmap` expects as input.

This is the one documented piece of global state in jaxplan: it adds an attribute to the
`jax` module. It is idempotent and does nothing on a jax that still has the function.
brax 0.14.2 does not call `jax.device_put_sharded`, so it is left alone.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["device_put_replicated", "install", "installed"]

_MARK = "_jaxplan_brax_compat"


def device_put_replicated(x: Any, devices: Sequence[jax.Device]) -> Any:
    """Stack every leaf of `x` `len(devices)` times on a new axis 0, one slice per device."""
    devices = list(devices)
    if not devices:
        raise ValueError("device_put_replicated needs at least one device")
    sharding = NamedSharding(Mesh(np.array(devices), ("d",)), PartitionSpec("d"))

    def put(leaf):
        leaf = jnp.asarray(leaf)
        return jax.device_put(jnp.broadcast_to(leaf[None], (len(devices),) + leaf.shape), sharding)

    return jax.tree.map(put, x)


setattr(device_put_replicated, _MARK, True)


def installed() -> bool:
    """Whether `jax.device_put_replicated` is the shim (False when jax has its own or none)."""
    return getattr(getattr(jax, "device_put_replicated", None), _MARK, False)


def install() -> bool:
    """Define `jax.device_put_replicated` if jax lacks it; returns True when the shim is in use."""
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = device_put_replicated
    return installed()
