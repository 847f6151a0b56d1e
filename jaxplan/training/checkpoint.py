"""orbax CheckpointManager checkpoints of a run, config checks on resume, and one-file model exports.

A checkpoint step holds three items:
  state       the TrainState (params, EMA params, optimiser state, rng, step) as a state dict;
  normalizer  the fitted normalizer's arrays (``normalizer_to_dict`` without its kind);
  meta        JSON: model kind ("diffuser" / "ensemble"), the training config, the network's
              factory arguments, the normalizer kind and the dataset's fingerprint.
The JSON config is enough to rebuild the network (brax's habit of saving factory arguments).
Writes are synchronous, so a returned ``save`` is on disk.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from typing import Any, Optional

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from jaxplan.data import Dataset, Normalizer, normalizer_from_dict, normalizer_to_dict
from jaxplan.training.config import LOOP_FIELDS, config_to_dict
from jaxplan.training.train_state import TrainState

__all__ = [
    "FORMAT_VERSION",
    "CheckpointMismatchError",
    "Checkpointer",
    "dataset_fingerprint",
    "make_meta",
    "check_compatible",
    "export_model",
    "read_export",
]

FORMAT_VERSION = 1
CHECKPOINT_DIR = "checkpoints"


class CheckpointMismatchError(ValueError):
    """A checkpoint was written by another configuration, model kind or dataset."""


def dataset_fingerprint(dataset: Dataset) -> str:
    """SHA-256 (first 16 hex digits) of the arrays that define the training data."""
    h = hashlib.sha256()
    for a in (dataset.observations, dataset.actions, dataset.rewards, dataset.terminals, dataset.timeouts):
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    if dataset.next_observations is not None:
        h.update(np.ascontiguousarray(dataset.next_observations).tobytes())
    return h.hexdigest()[:16]


def make_meta(kind: str, config: Any, network: Any, normalizer_kind: str, fingerprint: str) -> dict[str, Any]:
    """The JSON ``meta`` item of a checkpoint."""
    net = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(network).items()}
    return {
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "config": config_to_dict(config),
        "network": net,
        "normalizer_kind": normalizer_kind,
        "dataset_fingerprint": fingerprint,
    }


def check_compatible(
    saved: dict[str, Any], current: dict[str, Any], where: str, defaults: Optional[dict[str, Any]] = None
) -> None:
    """Raises CheckpointMismatchError unless ``saved`` meta describes the same run as ``current``.

    Loop-only fields (``LOOP_FIELDS``) may differ. A field the saved config lacks (written before
    the field existed) counts as its value in ``defaults`` (the config class's defaults as a dict).
    """
    if saved.get("format_version") != FORMAT_VERSION:
        raise CheckpointMismatchError(
            f"{where}: checkpoint format {saved.get('format_version')} is not {FORMAT_VERSION}"
        )
    if saved.get("kind") != current["kind"]:
        raise CheckpointMismatchError(f"{where}: holds a {saved.get('kind')!r} model, not a {current['kind']!r} one")
    a, b = {**(defaults or {}), **saved.get("config", {})}, current["config"]
    diff = sorted(k for k in set(a) | set(b) if k not in LOOP_FIELDS and a.get(k) != b.get(k))
    if diff:
        detail = ", ".join(f"{k}: checkpoint {a.get(k)!r} vs config {b.get(k)!r}" for k in diff)
        raise CheckpointMismatchError(
            f"{where}: checkpoint was written by another configuration ({detail}); "
            "use a fresh workdir or the checkpoint's config"
        )
    if saved.get("dataset_fingerprint") != current["dataset_fingerprint"]:
        raise CheckpointMismatchError(
            f"{where}: checkpoint was trained on another dataset (fingerprint "
            f"{saved.get('dataset_fingerprint')} vs {current['dataset_fingerprint']})"
        )


def _normalizer_arrays(normalizer: Normalizer) -> dict[str, np.ndarray]:
    """The normalizer's arrays (its kind goes to meta)."""
    d = normalizer_to_dict(normalizer)
    d.pop("kind")
    return d


def _abstract(tree: Any, sharding: Optional[jax.sharding.Sharding] = None) -> Any:
    """ShapeDtypeStructs with ``sharding`` (default: this process's first device), the restore target of ``tree``."""
    sharding = sharding or jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), jnp.result_type(x), sharding=sharding), tree)


class Checkpointer:
    """A run's orbax CheckpointManager (``workdir/checkpoints``), synchronous, keeping ``max_to_keep``."""

    def __init__(self, workdir: str, max_to_keep: Optional[int] = 2, create: bool = True):
        self.workdir = os.path.abspath(workdir)
        self.directory = os.path.join(self.workdir, CHECKPOINT_DIR)
        if not create and not os.path.isdir(self.directory):
            raise FileNotFoundError(f"no checkpoints under {self.workdir} (expected {self.directory})")
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep, create=create, enable_async_checkpointing=False
        )
        self.manager = ocp.CheckpointManager(
            self.directory, options=options, item_names=("state", "normalizer", "meta")
        )

    def latest_step(self) -> Optional[int]:
        """Newest saved step, or None."""
        return self.manager.latest_step()

    def _step(self, step: Optional[int]) -> int:
        """``step`` or the newest; FileNotFoundError when there is none."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        return int(step)

    def save(self, state: TrainState, normalizer: Normalizer, meta: dict[str, Any]) -> int:
        """Writes ``state`` at its own step (blocking until written); returns the step."""
        step = int(state.step)
        self.manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(flax.serialization.to_state_dict(state)),
                normalizer=ocp.args.StandardSave(_normalizer_arrays(normalizer)),
                meta=ocp.args.JsonSave(meta),
            ),
            force=True,
        )
        self.manager.wait_until_finished()
        return step

    def read_meta(self, step: Optional[int] = None) -> dict[str, Any]:
        """The JSON meta item of ``step`` (default newest)."""
        step = self._step(step)
        return self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta

    def restore_normalizer(self, step: Optional[int] = None) -> Normalizer:
        """The normalizer saved at ``step`` (default newest)."""
        step = self._step(step)
        kind = self.read_meta(step)["normalizer_kind"]
        arrays = self.manager.restore(step, args=ocp.args.Composite(normalizer=ocp.args.StandardRestore())).normalizer
        return normalizer_from_dict({"kind": kind, **{k: np.asarray(v) for k, v in arrays.items()}})

    def restore_state(
        self, target: TrainState, step: Optional[int] = None, sharding: Optional[jax.sharding.Sharding] = None
    ) -> TrainState:
        """The TrainState at ``step`` (default newest), shaped like ``target`` (arrays or ShapeDtypeStructs).

        Its arrays are placed with ``sharding`` (e.g. replicated over a data-parallel mesh);
        default the default device.
        """
        step = self._step(step)
        target_dict = flax.serialization.to_state_dict(target)
        restored = self.manager.restore(
            step, args=ocp.args.Composite(state=ocp.args.StandardRestore(_abstract(target_dict, sharding)))
        ).state
        want = jax.tree.map(lambda x: (tuple(np.shape(x)), jnp.result_type(x)), target_dict)
        got = jax.tree.map(lambda x: (tuple(np.shape(x)), jnp.result_type(x)), restored)
        if want != got:
            raise CheckpointMismatchError(f"{self.directory} step {step}: saved arrays do not match the network")
        return flax.serialization.from_state_dict(target, restored)

    def close(self) -> None:
        """Waits for pending writes and releases the manager."""
        self.manager.wait_until_finished()
        self.manager.close()


EXPORT_DTYPES = ("float32", "bfloat16")


def export_model(path: str, meta: dict[str, Any], params: Any, normalizer: Normalizer, param_dtype: str = "float32") -> int:
    """Writes one msgpack file with meta (JSON), params and normalizer; returns its size in bytes.

    For shipping a trained model (EMA params only, no optimiser state); ``load_diffuser`` /
    ``load_ensemble`` accept the file in place of a workdir. With several processes, process 0 writes it.
    ``param_dtype="bfloat16"`` stores the floating-point params rounded to bfloat16 (half the bytes: a
    U-Net twice as wide fits the same file limit); ``read_export`` turns them back into float32.
    """
    if param_dtype not in EXPORT_DTYPES:
        raise ValueError(f"param_dtype {param_dtype!r}: one of {EXPORT_DTYPES}")
    stored = jnp.bfloat16 if param_dtype == "bfloat16" else None

    def leaf(x: Any) -> np.ndarray:
        x = np.asarray(x)
        return np.asarray(jnp.asarray(x, stored)) if stored is not None and np.issubdtype(x.dtype, np.floating) else x

    meta = dict(meta, param_dtype=param_dtype) if param_dtype != "float32" else meta
    payload = {
        "meta": json.dumps(meta),
        "params": jax.tree.map(leaf, params),
        "normalizer": _normalizer_arrays(normalizer),
    }
    data = flax.serialization.msgpack_serialize(payload)
    if jax.process_index() == 0:  # with several processes, one writes
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        tmp = f"{path}.partial"  # written whole, then renamed: a killed export leaves no truncated file at `path`
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    return len(data)


def read_export(path: str) -> tuple[dict[str, Any], Any, Normalizer]:
    """Inverse of ``export_model``: (meta, params, normalizer)."""
    with open(path, "rb") as f:
        payload = flax.serialization.msgpack_restore(f.read())
    meta = json.loads(payload["meta"])
    params = jax.tree.map(jnp.asarray, payload["params"])
    if meta.get("param_dtype", "float32") != "float32":  # stored rounded (export_model's param_dtype): compute in float32
        params = jax.tree.map(lambda x: x.astype(jnp.float32) if jnp.issubdtype(x.dtype, jnp.floating) else x, params)
    normalizer = normalizer_from_dict({"kind": meta["normalizer_kind"], **payload["normalizer"]})
    return meta, params, normalizer
