"""The host loop shared by both trainers: scanned chunks, progress bar, JSON-lines log, checkpoints."""

from __future__ import annotations

import functools
import json
import os
import time
from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from tqdm.auto import tqdm

from jaxplan.data import Dataset, Normalizer, fit_normalizer
from jaxplan.distributed import data_mesh, is_main_process, put, replicated
from jaxplan.provenance import file_sha256
from jaxplan.training.checkpoint import (
    Checkpointer,
    CheckpointMismatchError,
    check_compatible,
    read_export,
)
from jaxplan.training.config import config_to_dict
from jaxplan.training.holdout import HoldoutMonitor
from jaxplan.training.train_state import TrainState, precision_context

__all__ = [
    "LOG_FILE",
    "check_dataset",
    "data_parallel_mesh",
    "load_env_dataset",
    "read_log",
    "run_loop",
    "train_model",
    "load_model",
    "read_meta",
    "warm_start_params",
]

LOG_FILE = "log.jsonl"
Chunk = Callable[[TrainState, Any, int], tuple[TrainState, jax.Array]]


def check_dataset(env: str, obs_dim: int, action_dim: int, dataset: Dataset) -> None:
    """ValueError unless the dataset's observation and action sizes are the environment's."""
    if (dataset.obs_dim, dataset.action_dim) != (obs_dim, action_dim):
        raise ValueError(
            f"dataset has obs_dim {dataset.obs_dim} and action_dim {dataset.action_dim}, but env {env!r} "
            f"has {obs_dim} and {action_dim}: the data is from another environment"
        )


def data_parallel_mesh(devices: Optional[Sequence[Any]] = None) -> Optional[Mesh]:
    """The 1-D mesh a run splits its batches over (default every device), or None for the default device alone.

    None keeps the single-device program, so a one-device run is bit for bit what it was
    before data parallelism existed.
    """
    devices = list(jax.devices() if devices is None else devices)
    if devices == [jax.devices()[0]]:
        return None
    return data_mesh(devices)


def load_env_dataset(path: str, env: str) -> Dataset:
    """Reads a D4RL HDF5 file for ``env``; a file of other observation / action sizes is a clear error."""
    from jaxplan.data import load_d4rl
    from jaxplan.training.config import env_sizes

    obs_dim, action_dim = env_sizes(env)
    dataset = load_d4rl(path)
    if (dataset.obs_dim, dataset.action_dim) != (obs_dim, action_dim):
        raise ValueError(
            f"{path}: observations have {dataset.obs_dim} dims and actions {dataset.action_dim}, but env "
            f"{env!r} has {obs_dim} and {action_dim}: the file is from another environment"
        )
    return dataset


def read_log(workdir: str) -> list[dict[str, Any]]:
    """The JSON-lines training log of ``workdir`` as a list of records."""
    with open(os.path.join(workdir, LOG_FILE)) as f:
        return [json.loads(line) for line in f if line.strip()]


def run_loop(
    state: TrainState,
    chunk: Chunk,
    data: Any,
    config: Any,
    checkpointer: Checkpointer,
    normalizer: Normalizer,
    meta: dict[str, Any],
    progress: bool = True,
    desc: str = "train",
    monitor: Optional[HoldoutMonitor] = None,
) -> TrainState:
    """Runs ``chunk`` until ``config.steps``, checkpointing every ``config.checkpoint_every`` and at the end.

    A chunk never crosses a checkpoint step, so a resumed run visits the same step boundaries.
    With ``config.max_seconds`` the loop stops early, after a checkpoint, once a call ends past
    that wall time; rerunning resumes it. With a ``monitor`` a chunk never crosses one of its
    check steps either; each check's fields join that step's log record, and when the monitor
    says stop (early stopping) the loop stops after a checkpoint.
    Each host call appends ``{"step", "loss", "loss_last", "steps_per_s", ...}`` to
    ``workdir/log.jsonl``; the first record's rate includes compilation. With several
    processes only process 0 writes the log and shows the bar; all of them save checkpoints
    (orbax writes each array once).
    """
    step = int(state.step)
    total = config.steps
    log_path = os.path.join(checkpointer.workdir, LOG_FILE)
    started = time.perf_counter()
    main = is_main_process()
    bar = tqdm(total=total, initial=step, desc=desc, unit="step", disable=not (progress and main), dynamic_ncols=True)
    with open(log_path if main else os.devnull, "a") as log, precision_context(config.matmul_precision):
        while step < total and not (monitor is not None and monitor.should_stop):
            next_ckpt = (step // config.checkpoint_every + 1) * config.checkpoint_every
            n = min(config.steps_per_call, total - step, next_ckpt - step)
            if monitor is not None:
                n = min(n, monitor.next_check(step) - step)
            t0 = time.perf_counter()
            state, losses = chunk(state, data, n)
            losses = np.asarray(losses)  # blocks: the rate below is device time plus dispatch
            dt = time.perf_counter() - t0
            step += n
            record = {
                "step": step,
                "loss": float(losses.mean()),
                "loss_last": float(losses[-1]),
                "steps_per_s": n / dt,
                "seconds": dt,
            }
            if not np.isfinite(record["loss"]):
                bar.close()
                raise FloatingPointError(f"{desc}: non-finite loss {record['loss']} at step {step}")
            stop = False
            if monitor is not None and (step % monitor.every == 0 or step == total):
                record.update(monitor.check(step, state.ema_params, normalizer, meta))
                stop = monitor.should_stop
            log.write(json.dumps(record) + "\n")
            log.flush()
            bar.update(n)
            postfix = dict(loss=f"{record['loss']:.4f}", sps=f"{record['steps_per_s']:.1f}")
            if monitor is not None and monitor.best_step is not None:
                postfix["best"] = f"{monitor.stopper.best_metric:.4f}@{monitor.best_step}"
            bar.set_postfix(**postfix)
            out_of_time = config.max_seconds is not None and time.perf_counter() - started > config.max_seconds
            if step % config.checkpoint_every == 0 or step == total or out_of_time or stop:
                checkpointer.save(state, normalizer, meta)
            if stop and main:
                by = f" by more than {monitor.min_delta:g}" if monitor.min_delta else ""
                tqdm.write(f"{desc}: early stop at step {step}: the held-out error has not improved{by} in "
                           f"{monitor.stopper.patience_count} checks since step {monitor.best_step} "
                           f"({monitor.stopper.best_metric:.5f})")
            if out_of_time:
                break
    bar.close()
    return state


def train_model(
    config: Any,
    dataset: Dataset,
    workdir: str,
    meta: dict[str, Any],
    init_fn: Callable[[Any], TrainState],
    make_data: Callable[[Any, Dataset, Normalizer], Any],
    chunk: Chunk,
    progress: bool,
    desc: str,
    mesh: Optional[Mesh] = None,
    init_from: Optional[str] = None,
    make_monitor: Optional[Callable[[Normalizer, Optional[Mesh]], HoldoutMonitor]] = None,
) -> TrainState:
    """Fresh start, warm start or resume in ``workdir``, then ``run_loop``; the recipe the trainers share.

    On resume the checkpoint's meta must match ``meta`` (CheckpointMismatchError otherwise), and
    the saved normalizer, not a refit, builds the data, so the run continues bit for bit.
    ``init_from`` (an exported file; ignored when ``workdir`` already holds a checkpoint) starts
    step 0 from that model's EMA params and normalizer with a fresh optimiser: a longer run of a
    committed model. Only optimiser and loop fields may differ from its config
    (``warm_start_params``). With a ``mesh`` (``chunk`` built for it) state and data are
    replicated on its devices; without, they live on the default device. ``make_monitor(normalizer,
    mesh)`` builds the run's held-out checks (``HoldoutMonitor``), resumed from the workdir's
    ``best.json`` when the run resumes.
    """
    os.makedirs(workdir, exist_ok=True)
    ckpt = Checkpointer(workdir, config.max_to_keep)
    try:
        resume = ckpt.latest_step()
        warm = None
        if resume is not None:
            check_compatible(ckpt.read_meta(resume), meta, ckpt.directory, config_to_dict(type(config)()))
            normalizer = ckpt.restore_normalizer(resume)
        elif init_from is not None:
            warm, normalizer = warm_start_params(init_from, meta, jax.eval_shape(functools.partial(init_fn, config)).params)
            meta = {**meta, "init_from": {"file": os.path.basename(init_from), "sha256": file_sha256(init_from)}}
        else:
            normalizer = fit_normalizer(config.normalizer, dataset.observations)
        data = make_data(config, dataset, normalizer)
        sharding = None if mesh is None else replicated(mesh)
        if resume is not None:
            state = ckpt.restore_state(jax.eval_shape(functools.partial(init_fn, config)), resume, sharding)
        else:
            state = init_fn(config)
            if warm is not None:
                state = state.replace(params=warm, ema_params=jax.tree.map(jnp.copy, warm))
        # Committed like restored arrays, so fresh and resumed runs hit the same compiled chunk.
        if mesh is None:
            state = jax.device_put(state, jax.devices()[0])
        else:
            state, data = put((state, data), sharding)
        monitor = None if make_monitor is None else make_monitor(normalizer, mesh)
        if monitor is not None and resume is not None:
            monitor.resume(resume)
        return run_loop(state, chunk, data, config, ckpt, normalizer, meta, progress, desc, monitor)
    finally:
        ckpt.close()


def warm_start_params(path: str, meta: dict[str, Any], params_shape: Any) -> tuple[Any, Normalizer]:
    """(params, normalizer) of the exported model at ``path``, checked against the run ``meta`` describes.

    ValueError if it is another kind of model, if a field other than the optimiser's and the
    loop's differs (each named), or if its parameter tree or shapes are not ``params_shape``'s.
    """
    from jaxplan.training.config import LOOP_FIELDS, OPTIMISER_FIELDS

    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such exported file to warm-start from")
    saved, params, normalizer = read_export(path)
    if saved.get("kind") != meta["kind"]:
        raise ValueError(f"{path} holds a {saved.get('kind')!r} model; this run trains a {meta['kind']!r} one")
    free = set(LOOP_FIELDS) | set(OPTIMISER_FIELDS)
    a, b = saved.get("config", {}), meta["config"]
    diff = sorted(k for k in set(a) | set(b) if k not in free and a.get(k) != b.get(k))
    if diff:
        detail = ", ".join(f"{k}: export {a.get(k)!r} vs config {b.get(k)!r}" for k in diff)
        raise ValueError(f"{path}: cannot warm-start from a model of another configuration ({detail})")
    want = jax.tree.map(lambda x: (tuple(x.shape), str(x.dtype)), params_shape)
    got = jax.tree.map(lambda x: (tuple(x.shape), str(x.dtype)), params)
    if want != got:
        raise ValueError(f"{path}: its parameter shapes are not this configuration's network")
    return params, normalizer


def load_model(
    path: str,
    kind: str,
    from_dict: Callable[[dict[str, Any]], Any],
    init_fn: Callable[[Any], TrainState],
    step: Optional[int] = None,
) -> tuple[Any, Any, Normalizer]:
    """(config, EMA params, normalizer) from a workdir's checkpoint or an exported file."""
    if os.path.isfile(path):
        meta, params, normalizer = read_export(path)
        _expect_kind(meta, kind, path)
        return from_dict(meta["config"]), params, normalizer
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such file or directory ({'an' if kind[0] in 'aeiou' else 'a'} {kind} is loaded from an exported file "
                                "or from a training workdir)")
    ckpt = Checkpointer(path, max_to_keep=None, create=False)
    try:
        meta = ckpt.read_meta(step)
        _expect_kind(meta, kind, path)
        config = from_dict(meta["config"])
        state = ckpt.restore_state(jax.eval_shape(functools.partial(init_fn, config)), step)
        return config, state.ema_params, ckpt.restore_normalizer(step)
    finally:
        ckpt.close()


def read_meta(workdir: str, step: Optional[int] = None) -> dict[str, Any]:
    """The meta item of a workdir's checkpoint (default newest)."""
    ckpt = Checkpointer(workdir, max_to_keep=None, create=False)
    try:
        return ckpt.read_meta(step)
    finally:
        ckpt.close()


def _expect_kind(meta: dict[str, Any], kind: str, path: str) -> None:
    """CheckpointMismatchError when ``path`` holds another model kind."""
    if meta.get("kind") != kind:
        raise CheckpointMismatchError(f"{path} holds a {meta.get('kind')!r} model, not a {kind!r} one")
