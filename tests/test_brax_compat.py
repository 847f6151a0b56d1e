"""The brax compatibility shim: jax.device_put_replicated where jax removed it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.training import brax_compat


def test_replicated_stacks_one_slice_per_device():
    devices = jax.local_devices()
    tree = {"a": jnp.arange(6.0).reshape(2, 3), "b": (jnp.int32(7),)}
    out = brax_compat.device_put_replicated(tree, devices)
    assert out["a"].shape == (len(devices), 2, 3)
    assert out["b"][0].shape == (len(devices),)
    np.testing.assert_array_equal(out["a"][0], tree["a"])
    assert out["a"].dtype == tree["a"].dtype and out["b"][0].dtype == jnp.int32
    assert len(out["a"].sharding.device_set) == len(devices)


def test_replicated_feeds_pmap():
    devices = jax.local_devices()
    x = brax_compat.device_put_replicated(jnp.ones((3,)), devices)
    y = jax.pmap(lambda v: v * 2)(x)
    np.testing.assert_array_equal(np.asarray(y), np.full((len(devices), 3), 2.0))


def test_install_is_idempotent_and_only_when_missing():
    native = getattr(jax, "device_put_replicated", None)
    if native is not None and not brax_compat.installed():
        # jax still has its own: install leaves it alone.
        assert brax_compat.install() is False
        assert jax.device_put_replicated is native
        return
    assert brax_compat.install() is True
    first = jax.device_put_replicated
    assert brax_compat.install() is True
    assert jax.device_put_replicated is first is brax_compat.device_put_replicated


def test_brax_pmap_helper_works_after_install():
    from brax.training import pmap

    brax_compat.install()
    out = pmap.bcast_local_devices(jnp.zeros((2,)), 1)
    assert out.shape == (1, 2)
