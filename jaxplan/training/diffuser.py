"""Decision Diffuser training: one jitted step (sample, loss, grad, Adam, EMA), scanned, checkpointed."""

from __future__ import annotations

import functools
import statistics
from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import optax
from jax.sharding import Mesh

from jaxplan.data import Dataset, Normalizer, WindowData, make_window_data, sample_windows
from jaxplan.diffusion import make_diffusion_loss, make_schedule
from jaxplan.distributed import check_divisible
from jaxplan.nets import make_unet
from jaxplan.training.checkpoint import dataset_fingerprint, export_model, make_meta
from jaxplan.training.config import DiffuserTrainConfig, compile_key, diffuser_config_from_dict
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
    "make_diffuser_optimizer",
    "init_diffuser_state",
    "make_diffuser_step",
    "diffuser_chunk",
    "diffuser_window_data",
    "diffuser_meta",
    "train_diffuser",
    "load_diffuser",
    "export_diffuser",
    "dataset_loss",
]


def make_diffuser_optimizer(config: DiffuserTrainConfig) -> optax.GradientTransformation:
    """Adam at ``config.learning_rate`` (torch defaults: betas 0.9/0.999, eps 1e-8, as the reference)."""
    return optax.adam(config.learning_rate)


def init_diffuser_state(config: DiffuserTrainConfig) -> TrainState:
    """Fresh TrainState from ``config.seed``: network init and a separate training key stream (jitted)."""
    return _cached_init(compile_key(config))(jnp.asarray(config.seed, jnp.uint32))


@functools.lru_cache(maxsize=8)
def _cached_init(config: Any) -> Callable[[jax.Array], TrainState]:
    """Jitted ``init(seed) -> TrainState`` per distinct network (seed traced: no recompile per seed)."""

    def init(seed: jax.Array) -> TrainState:
        init_rng, train_rng = jax.random.split(jax.random.key(seed))
        params = make_unet(config.unet_config).init(init_rng)
        return create_train_state(params, make_diffuser_optimizer(config), train_rng)

    return jax.jit(init)


def make_diffuser_step(
    config: DiffuserTrainConfig, mesh: Optional[Mesh] = None
) -> Callable[[TrainState, WindowData], tuple[TrainState, Any]]:
    """Pure ``step(state, window_data) -> (state, loss)``: one optimiser update on effective_batch windows.

    With a ``mesh`` the sampled windows are split over its devices (data parallel); the batch
    must divide evenly (ValueError otherwise).
    """
    if mesh is not None:
        check_divisible(config.effective_batch, mesh.size, "DiffuserTrainConfig's batch (batch_size x grad_accum)")
    net = make_unet(config.unet_config)
    apply_fn = mixed_precision(net.apply, config.compute_dtype)
    loss_fn = make_diffusion_loss(apply_fn, make_schedule(config.diffusion_steps), config.condition_dropout)
    optimizer = make_diffuser_optimizer(config)

    def step(state: TrainState, data: WindowData) -> tuple[TrainState, Any]:
        rng, sample_rng, loss_rng = jax.random.split(jax.random.wrap_key_data(state.rng), 3)
        x0, returns = shard_batch(sample_windows(data, sample_rng, config.effective_batch), mesh)
        loss, grads = jax.value_and_grad(loss_fn)(state.params, loss_rng, x0, returns)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        ema = ema_update(state.ema_params, params, state.step, config.ema_decay, config.ema_every, config.ema_start)
        new = TrainState(
            step=state.step + 1, params=params, ema_params=ema, opt_state=opt_state, rng=jax.random.key_data(rng)
        )
        return new, loss

    return step


@functools.lru_cache(maxsize=8)
def _cached_chunk(key: DiffuserTrainConfig, mesh: Optional[Mesh]) -> Callable[..., Any]:
    """One jitted chunk function per distinct step math and mesh (a cache of pure functions)."""
    return scan_steps(make_diffuser_step(key, mesh), mesh)


def diffuser_chunk(config: DiffuserTrainConfig, mesh: Optional[Mesh] = None) -> Callable[..., Any]:
    """Jitted ``chunk(state, window_data, num_steps) -> (state, losses)``, shared by equal configs.

    With a ``mesh``: data parallel over it, state and data replicated (see ``scan_steps``).
    """
    return _cached_chunk(compile_key(config), mesh)


def diffuser_window_data(config: DiffuserTrainConfig, dataset: Dataset, normalizer: Normalizer) -> WindowData:
    """The device-resident training windows of ``dataset`` under ``config``."""
    return make_window_data(
        dataset,
        normalizer,
        horizon=config.horizon,
        returns_scale=config.returns_scale,
        gamma=config.gamma,
        termination_penalty=config.termination_penalty,
        max_path_length=config.max_path_length,
        pad_value=config.pad_value,
    )


def diffuser_meta(config: DiffuserTrainConfig, fingerprint: str) -> dict[str, Any]:
    """Checkpoint meta of a diffuser run."""
    return make_meta("diffuser", config, config.unet_config, config.normalizer, fingerprint)


def train_diffuser(
    config: DiffuserTrainConfig,
    dataset: Dataset,
    workdir: str,
    progress: bool = True,
    devices: Optional[Sequence[Any]] = None,
    init_from: Optional[str] = None,
) -> TrainState:
    """Trains (or resumes) a Decision Diffuser.

    Args:
      config: the run's settings; ``config.steps`` is the total, counted from step 0.
      dataset: offline data of ``config.env`` (sizes checked).
      workdir: checkpoints (``checkpoints/``) and ``log.jsonl`` go here. If it holds a
        checkpoint, the run resumes from the newest one with its saved normalizer and rng, and
        continues the same run; a checkpoint of another config or dataset raises
        CheckpointMismatchError.
      progress: show a tqdm bar.
      devices: devices to split each batch over (data parallel, parameters replicated);
        default ``jax.devices()``. One device runs the single-device program; with n devices
        ``effective_batch`` must be a multiple of n, and results equal the one-device run's up
        to floating-point reduction order (resuming on as many devices stays bit-exact).
      init_from: an ``export_diffuser`` file to start a fresh ``workdir`` from (its EMA params
        and normalizer, a new optimiser, step 0); only optimiser and loop fields of ``config``
        may differ from its own. Ignored when ``workdir`` holds a checkpoint (that run resumes).

    Returns:
      The final TrainState (also saved as the last checkpoint).
    """
    check_dataset(config.env, config.obs_dim, config.action_dim, dataset)
    meta = diffuser_meta(config, dataset_fingerprint(dataset))
    mesh = data_parallel_mesh(devices)
    return train_model(
        config, dataset, workdir, meta, init_diffuser_state, diffuser_window_data,
        diffuser_chunk(config, mesh), progress, "diffuser", mesh, init_from,
    )


def load_diffuser(path: str, step: Optional[int] = None) -> tuple[DiffuserTrainConfig, Any, Normalizer]:
    """Loads a trained Decision Diffuser for planning.

    Args:
      path: a training workdir (newest checkpoint, or ``step``) or a file from ``export_diffuser``.
      step: checkpoint step (workdir only).

    Returns:
      (config, EMA params, normalizer); ``make_unet(config.unet_config).apply`` runs the params.
    """
    return load_model(path, "diffuser", diffuser_config_from_dict, init_diffuser_state, step)


def export_diffuser(workdir: str, path: str, step: Optional[int] = None, param_dtype: str = "float32") -> int:
    """Writes a workdir's EMA params, normalizer and config to one file; returns its bytes (about half with ``param_dtype="bfloat16"``)."""
    _, params, normalizer = load_diffuser(workdir, step)
    return export_model(path, read_meta(workdir, step), params, normalizer, param_dtype)


@functools.lru_cache(maxsize=8)
def _cached_eval_loss(key: DiffuserTrainConfig) -> Callable[..., jax.Array]:
    """The jitted float32 ``loss_fn(params, rng, x0, returns)`` of one network and schedule."""
    net = make_unet(key.unet_config)
    return jax.jit(make_diffusion_loss(net.apply, make_schedule(key.diffusion_steps), key.condition_dropout))


def dataset_loss(
    config: DiffuserTrainConfig,
    params: Any,
    normalizer: Normalizer,
    dataset: Dataset,
    batches: int = 16,
    batch_size: int = 256,
    seed: int = 0,
) -> tuple[float, float]:
    """Mean denoising loss (and its standard error over ``batches``) of ``params`` on ``dataset``'s windows.

    The training loss (random noise level, condition dropout, inpainted first state) on
    ``batches`` x ``batch_size`` windows drawn with ``seed``, built under ``normalizer`` (the
    model's own, so a held-out file is seen as the model sees its inputs). On the training file
    it is what the training loss measures; on held-out episodes of the same policies it shows how
    far the model has memorised its windows rather than learnt their distribution.
    """
    if batches < 2 or batch_size < 1:
        raise ValueError(f"batches must be >= 2 and batch_size >= 1, got {batches}, {batch_size}")
    check_dataset(config.env, config.obs_dim, config.action_dim, dataset)
    loss_fn = _cached_eval_loss(compile_key(config))
    data = diffuser_window_data(config, dataset, normalizer)
    keys = jax.random.split(jax.random.PRNGKey(seed), 2 * batches)
    losses = []
    for i in range(batches):
        x0, returns = sample_windows(data, keys[2 * i], batch_size)
        losses.append(float(loss_fn(params, keys[2 * i + 1], x0, returns)))
    return statistics.fmean(losses), statistics.stdev(losses) / batches**0.5
