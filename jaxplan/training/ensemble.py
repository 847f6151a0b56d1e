"""Inverse-dynamics Deep Ensemble training: all M members in one vmapped, jitted, scanned step.

``ensemble_loss`` sums the members' mean losses and members share no parameters, so one Adam
over the stacked pytree updates each member exactly as if it were trained alone (Adam is
per-coordinate). Each member sees the same batch; members differ by their initialisation only.
"""

from __future__ import annotations

import functools
import os
from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh

from jaxplan.data import (
    Dataset, Normalizer, Transitions, normalize_transitions, sample_transitions, split_episodes, transition_arrays,
)
from jaxplan.data.windows import raw_transitions, transition_rows, transitions_at
from jaxplan.distributed import check_divisible, put, replicated
from jaxplan.nets import ensemble_loss, make_ensemble, predict
from jaxplan.training.checkpoint import dataset_fingerprint, export_model, make_meta, read_export
from jaxplan.training.config import EnsembleTrainConfig, compile_key, ensemble_config_from_dict
from jaxplan.training.holdout import BEST_FILE, HoldoutMonitor
from jaxplan.training.loop import check_dataset, data_parallel_mesh, load_model, read_meta, train_model
from jaxplan.training.train_state import (
    TrainState,
    create_train_state,
    ema_update,
    mixed_precision,
    scan_steps,
    shard_batch,
)

__all__ = [
    "make_ensemble_optimizer",
    "init_ensemble_state",
    "make_ensemble_step",
    "ensemble_chunk",
    "ensemble_transitions",
    "ensemble_meta",
    "holdout_error_fn",
    "load_pairs",
    "train_ensemble",
    "load_ensemble",
    "export_ensemble",
]


def make_ensemble_optimizer(config: EnsembleTrainConfig) -> optax.GradientTransformation:
    """Adam at ``config.learning_rate``."""
    return optax.adam(config.learning_rate)


def init_ensemble_state(config: EnsembleTrainConfig) -> TrainState:
    """Fresh TrainState from ``config.seed``: network init and a separate training key stream (jitted)."""
    return _cached_init(compile_key(config))(jnp.asarray(config.seed, jnp.uint32))


@functools.lru_cache(maxsize=8)
def _cached_init(config: Any) -> Callable[[jax.Array], TrainState]:
    """Jitted ``init(seed) -> TrainState`` per distinct network (seed traced: no recompile per seed)."""

    def init(seed: jax.Array) -> TrainState:
        init_rng, train_rng = jax.random.split(jax.random.key(seed))
        params = make_ensemble(config.ensemble_config).init(init_rng)
        return create_train_state(params, make_ensemble_optimizer(config), train_rng)

    return jax.jit(init)


def make_ensemble_step(
    config: EnsembleTrainConfig, mesh: Optional[Mesh] = None
) -> Callable[[TrainState, Transitions], tuple[TrainState, Any]]:
    """Pure ``step(state, transitions) -> (state, mean member loss)``: one update of every member.

    With a ``mesh`` the sampled transitions are split over its devices (data parallel); the
    batch must divide evenly (ValueError otherwise).
    """
    if mesh is not None:
        check_divisible(config.batch_size, mesh.size, "EnsembleTrainConfig.batch_size")
    net_config = config.ensemble_config
    optimizer = make_ensemble_optimizer(config)

    def member_loss(params: Any, batch: Transitions) -> jax.Array:
        return ensemble_loss(net_config, params, batch.obs, batch.next_obs, batch.actions)

    loss_fn = mixed_precision(member_loss, config.compute_dtype)

    def step(state: TrainState, data: Transitions) -> tuple[TrainState, Any]:
        rng, sample_rng = jax.random.split(jax.random.wrap_key_data(state.rng))
        batch = shard_batch(sample_transitions(data, sample_rng, config.batch_size), mesh)
        loss, grads = jax.value_and_grad(loss_fn)(state.params, batch)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        ema = ema_update(state.ema_params, params, state.step, config.ema_decay, config.ema_every, config.ema_start)
        new = TrainState(
            step=state.step + 1, params=params, ema_params=ema, opt_state=opt_state, rng=jax.random.key_data(rng)
        )
        return new, loss / config.members

    return step


@functools.lru_cache(maxsize=8)
def _cached_chunk(key: EnsembleTrainConfig, mesh: Optional[Mesh]) -> Callable[..., Any]:
    """One jitted chunk function per distinct step math and mesh (a cache of pure functions)."""
    return scan_steps(make_ensemble_step(key, mesh), mesh)


def ensemble_chunk(config: EnsembleTrainConfig, mesh: Optional[Mesh] = None) -> Callable[..., Any]:
    """Jitted ``chunk(state, transitions, num_steps) -> (state, losses)``, shared by equal configs.

    With a ``mesh``: data parallel over it, state and data replicated (see ``scan_steps``).
    """
    return _cached_chunk(compile_key(config), mesh)


def ensemble_transitions(config: EnsembleTrainConfig, dataset: Dataset, normalizer: Normalizer) -> Transitions:
    """Device-resident (s_t, s_{t+1}, a_t) with normalized states and raw actions."""
    return transition_arrays(dataset, normalizer)


def ensemble_meta(config: EnsembleTrainConfig, fingerprint: str) -> dict[str, Any]:
    """Checkpoint meta of an ensemble run."""
    return make_meta("ensemble", config, config.ensemble_config, config.normalizer, fingerprint)


def holdout_error_fn(config: EnsembleTrainConfig, held_out: Transitions) -> Callable[[Any], jax.Array]:
    """Jitted ``error(params)``: the ensemble's mean |a_hat - a| on ``held_out`` (normalized states, raw actions).

    ``a_hat`` is the members' mean action, the one Ensemble Action executes.
    """
    error = _cached_error(config.ensemble_config)
    return lambda params: error(params, held_out)


@functools.lru_cache(maxsize=8)
def _cached_error(net_config: Any) -> Callable[[Any, Transitions], jax.Array]:
    """Jitted ``error(params, transitions)`` per network; the data is an argument, not a baked-in constant."""

    def error(params: Any, data: Transitions) -> jax.Array:
        action, _ = predict(net_config, params, data.obs, data.next_obs)
        return jnp.mean(jnp.abs(action - data.actions))

    return jax.jit(error)


def load_pairs(path: str, obs_dim: int, action_dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw (observations, next_observations, actions) from an .npz of held-out pairs; clear errors on a bad file."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such file of held-out pairs (plan_quality.py --save-pairs writes one)")
    with np.load(path) as f:
        missing = [k for k in ("observations", "next_observations", "actions") if k not in f]
        if missing:
            raise ValueError(f"{path}: held-out pairs need arrays {missing} (has {sorted(f.keys())})")
        obs, nxt, act = (np.asarray(f[k], np.float32) for k in ("observations", "next_observations", "actions"))
    n = obs.shape[0]
    if obs.shape != (n, obs_dim) or nxt.shape != (n, obs_dim) or act.shape != (n, action_dim) or n == 0:
        raise ValueError(f"{path}: pairs of shapes {obs.shape}, {nxt.shape}, {act.shape}; this ensemble needs "
                         f"[N, {obs_dim}], [N, {obs_dim}], [N, {action_dim}] with N >= 1")
    if not (np.isfinite(obs).all() and np.isfinite(nxt).all() and np.isfinite(act).all()):
        raise ValueError(f"{path}: held-out pairs hold NaN or inf")
    return obs, nxt, act


def train_ensemble(
    config: EnsembleTrainConfig,
    dataset: Dataset,
    workdir: str,
    progress: bool = True,
    devices: Optional[Sequence[Any]] = None,
) -> TrainState:
    """Trains (or resumes) an inverse-dynamics ensemble; same contract as ``train_diffuser``.

    With ``config.holdout_fraction > 0`` that share of whole episodes (drawn by ``config.seed``)
    is kept out of training and out of the normalizer's fit; every ``config.holdout_every`` steps
    the EMA ensemble's mean action error on them joins the log (``holdout_error``, beside
    ``train_error`` on as many training transitions), the best
    model so far is written to ``workdir/best.msgpack`` and, with ``config.patience``, training
    stops early (``jaxplan.training.holdout``). With ``config.holdout_pairs`` the checks measure the
    same error on that file's pairs instead (``load_pairs``), and held-out episodes are logged beside
    as ``episodes_holdout_error``.

    Args:
      config: the run's settings (members, hidden, head "mse" / "nll", ...).
      dataset: offline data of ``config.env`` (sizes checked); all of it (the held-out split is made here).
      workdir: checkpoints and ``log.jsonl``; an existing checkpoint is resumed, one of another
        config or dataset raises CheckpointMismatchError.
      progress: show a tqdm bar.
      devices: devices to split each batch over, as ``train_diffuser``'s (``batch_size`` must
        be a multiple of their number); default ``jax.devices()``.

    Returns:
      The final TrainState; its params have a leading member axis M.
    """
    check_dataset(config.env, config.obs_dim, config.action_dim, dataset)
    meta = ensemble_meta(config, dataset_fingerprint(dataset))
    mesh = data_parallel_mesh(devices)
    make_monitor = None
    if config.holds_out:
        held_out = None
        if config.holdout_fraction > 0:
            dataset, held_out = split_episodes(dataset, config.holdout_fraction, config.seed)
        pairs = None if config.holdout_pairs is None else load_pairs(config.holdout_pairs, config.obs_dim, config.action_dim)

        def make_monitor(normalizer: Normalizer, mesh: Optional[Mesh]) -> HoldoutMonitor:
            def check(obs: np.ndarray, next_obs: np.ndarray, actions: np.ndarray) -> Callable[[Any], jax.Array]:
                data = normalize_transitions(obs, next_obs, actions, normalizer)
                return holdout_error_fn(config, data if mesh is None else put(data, replicated(mesh)))

            held = None if held_out is None else raw_transitions(held_out)
            monitored = pairs if pairs is not None else held  # the pairs when given, else the held-out episodes
            extra = {}  # logged beside, not monitored
            if held is not None:
                if pairs is not None:
                    extra["episodes_holdout_error"] = check(*held)
                rows = transition_rows(dataset)  # as many training transitions as held out, drawn once
                pick = np.random.default_rng(config.seed).choice(rows.size, min(held[0].shape[0], rows.size), replace=False)
                extra["train_error"] = check(*transitions_at(dataset, rows[np.sort(pick)]))
            return HoldoutMonitor(check(*monitored), workdir, config.holdout_every, config.patience, config.min_delta,
                                  held_out=int(monitored[0].shape[0]), extra_fns=extra)

    return train_model(
        config, dataset, workdir, meta, init_ensemble_state, ensemble_transitions,
        ensemble_chunk(config, mesh), progress, f"ensemble-{config.head}", mesh, make_monitor=make_monitor,
    )


def load_ensemble(path: str, step: Optional[int] = None) -> tuple[EnsembleTrainConfig, Any, Normalizer]:
    """Loads a trained ensemble for planning.

    Args:
      path: a training workdir (newest checkpoint, or ``step``) or a file from ``export_ensemble``.
      step: checkpoint step (workdir only).

    Returns:
      (config, EMA params [M, ...], normalizer); use with ``jaxplan.nets.predict(config.ensemble_config, ...)``.
    """
    return load_model(path, "ensemble", ensemble_config_from_dict, init_ensemble_state, step)


def export_ensemble(workdir: str, path: str, step: Optional[int] = None, param_dtype: str = "float32") -> int:
    """Writes a workdir's EMA params, normalizer and config to one file; returns its bytes (about half with ``param_dtype="bfloat16"``).

    Without a ``step``: the best held-out check's model if the run made checks
    (``workdir/best.msgpack``, its meta naming the step), else the newest checkpoint.
    """
    best = os.path.join(workdir, BEST_FILE)
    if step is None and os.path.isfile(best):
        meta, params, normalizer = read_export(best)
        return export_model(path, meta, params, normalizer, param_dtype)
    _, params, normalizer = load_ensemble(workdir, step)
    return export_model(path, read_meta(workdir, step), params, normalizer, param_dtype)
