"""Decision Transformer training: one jitted scanned step (segment sampling, masked action MSE, AdamW).

Defaults are the reference's gym experiment (kzl/decision-transformer, ``gym/experiment.py``):
K = 20, batch 64, AdamW lr 1e-4 / weight decay 1e-4 on every parameter, linear warmup over
10k steps then constant, gradient-norm clip 0.25, returns-to-go divided by 1000, states
normalised by the dataset's mean and std, 10 x 10k = 100k steps.

Segments: the reference draws an episode with probability proportional to its length and a
uniform start in it, and left-pads segments cut short by the episode's end. Here a step t is
drawn uniformly from all the dataset's steps (the same marginal over anchors) and the segment
is the K steps ending at t, left-padded where it would cross the episode's start, which is
also the shape of the contexts the policy sees early in an episode. Padding is masked out of
attention and of the loss. Returns-to-go are undiscounted sums to the end of the episode.

Checkpoints reuse the diffuser/ensemble machinery (``training.loop.train_model``: orbax
``Checkpointer``, config/dataset checks, resume). The DT has no EMA: the step keeps
``ema_params`` equal to ``params``, so the shared loader and exporter return the trained weights.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from jaxplan.data import Dataset, Normalizer
from jaxplan.nets.transformer import GPTConfig, make_dt_network
from jaxplan.training.checkpoint import dataset_fingerprint, export_model, make_meta
from jaxplan.training.config import _from_dict, check_loop_fields, compile_key, env_sizes
from jaxplan.training.loop import check_dataset, load_model, read_meta, train_model
from jaxplan.training.train_state import TrainState, create_train_state, scan_steps

__all__ = [
    "DTTrainConfig",
    "DTData",
    "Segments",
    "dt_config_from_dict",
    "make_dt_data",
    "sample_segments",
    "make_dt_optimizer",
    "init_dt_state",
    "make_dt_step",
    "dt_chunk",
    "dt_meta",
    "train_dt",
    "load_dt",
    "export_dt",
]


@dataclasses.dataclass(frozen=True)
class DTTrainConfig:
    """Decision Transformer training settings; defaults are the DT paper's gym configuration."""

    env: str = "hopper"
    context: int = 20  # K
    layers: int = 3
    heads: int = 1
    dim: int = 128
    dropout: float = 0.1
    activation: str = "relu"
    max_ep_len: int = 1000
    rtg_scale: float = 1000.0  # returns-to-go are fed as R / rtg_scale
    normalizer: str = "gaussian"  # states: (s - mean) / std of the dataset
    learning_rate: float = 1e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 10_000
    grad_clip: float = 0.25
    batch_size: int = 64
    steps: int = 100_000
    steps_per_call: int = 100  # training steps per host call (lax.scan length)
    seed: int = 0
    matmul_precision: Optional[str] = None
    checkpoint_every: int = 10_000
    max_to_keep: int = 2
    max_seconds: Optional[float] = None  # stop (with a checkpoint) once a call ends past this wall time

    def __post_init__(self):
        env_sizes(self.env)  # ValueError for an unknown env
        check_loop_fields(self)
        if self.context < 1:
            raise ValueError(f"DTTrainConfig.context must be >= 1 (got {self.context}).")
        if self.warmup_steps < 0:
            raise ValueError(f"DTTrainConfig.warmup_steps must be >= 0 (got {self.warmup_steps}).")
        for name in ("rtg_scale", "grad_clip"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DTTrainConfig.{name} must be > 0 (got {getattr(self, name)}).")
        if self.weight_decay < 0:
            raise ValueError(f"DTTrainConfig.weight_decay must be >= 0 (got {self.weight_decay}).")
        self.gpt_config  # validates the network settings

    def replace(self, **changes) -> "DTTrainConfig":
        """Returns a copy with ``changes`` applied (the config itself is never mutated)."""
        return dataclasses.replace(self, **changes)

    @property
    def obs_dim(self) -> int:
        """Observation size of ``env``."""
        return env_sizes(self.env)[0]

    @property
    def action_dim(self) -> int:
        """Action size of ``env``."""
        return env_sizes(self.env)[1]

    @property
    def gpt_config(self) -> GPTConfig:
        """The network this config trains."""
        return GPTConfig(
            obs_dim=self.obs_dim,
            action_dim=self.action_dim,
            context=self.context,
            layers=self.layers,
            heads=self.heads,
            dim=self.dim,
            dropout=self.dropout,
            max_ep_len=self.max_ep_len,
            activation=self.activation,
        )


def dt_config_from_dict(d: dict[str, Any]) -> DTTrainConfig:
    """Inverse of ``config_to_dict`` for DTTrainConfig."""
    return _from_dict(DTTrainConfig, d)


@struct.dataclass
class DTData:
    """Every step of a dataset as DT inputs, device-resident ([N]-leading)."""

    states: jax.Array  # [N, D] normalized
    actions: jax.Array  # [N, A] raw
    rtg: jax.Array  # [N] return-to-go from this step to the episode's end, / rtg_scale
    timesteps: jax.Array  # [N] int32 step within the episode
    episode_start: jax.Array  # [N] int32 first row of this step's episode


@struct.dataclass
class Segments:
    """A batch of K-step contexts; ``mask`` is False on left padding."""

    rtg: jax.Array  # [B, K]
    states: jax.Array  # [B, K, D]
    actions: jax.Array  # [B, K, A]
    timesteps: jax.Array  # [B, K] int32
    mask: jax.Array  # [B, K] bool


def make_dt_data(config: DTTrainConfig, dataset: Dataset, normalizer: Normalizer) -> DTData:
    """Normalized states, raw actions, scaled returns-to-go and episode indices of ``dataset``."""
    if len(dataset) == 0:
        raise ValueError("cannot train a Decision Transformer on an empty dataset")
    starts, ends = dataset.episode_starts, dataset.episode_ends
    lengths = ends - starts
    episode_start = np.repeat(starts, lengths)
    timesteps = np.arange(len(dataset)) - episode_start
    rewards = dataset.rewards.astype(np.float64)
    # Undiscounted reward-to-go per episode: reverse cumulative sum within each episode.
    csum = np.concatenate([[0.0], np.cumsum(rewards)])
    rtg = csum[np.repeat(ends, lengths)] - csum[:-1]
    return DTData(
        states=jnp.asarray(normalizer.normalize(dataset.observations), jnp.float32),
        actions=jnp.asarray(dataset.actions, jnp.float32),
        rtg=jnp.asarray(rtg / config.rtg_scale, jnp.float32),
        timesteps=jnp.asarray(np.minimum(timesteps, config.max_ep_len - 1), jnp.int32),
        episode_start=jnp.asarray(episode_start, jnp.int32),
    )


def sample_segments(data: DTData, rng: jax.Array, batch_size: int, context: int) -> Segments:
    """``batch_size`` contexts of ``context`` steps, each ending at a uniformly drawn dataset step."""
    end = jax.random.randint(rng, (batch_size,), 0, data.rtg.shape[0])
    idx = end[:, None] + jnp.arange(1 - context, 1)[None, :]  # [B, K], last column = end
    first = data.episode_start[end][:, None]
    mask = idx >= first
    idx = jnp.maximum(idx, first)

    def take(x: jax.Array) -> jax.Array:
        g = x[idx]
        m = mask.reshape(mask.shape + (1,) * (g.ndim - 2))
        return jnp.where(m, g, jnp.zeros_like(g))

    return Segments(
        rtg=take(data.rtg), states=take(data.states), actions=take(data.actions),
        timesteps=take(data.timesteps), mask=mask,
    )


def make_dt_optimizer(config: DTTrainConfig) -> optax.GradientTransformation:
    """Clip the global gradient norm, then AdamW with linear warmup (torch's LambdaLR min((t+1)/w, 1))."""
    warmup = max(config.warmup_steps, 1)
    schedule = lambda count: config.learning_rate * jnp.minimum((count + 1) / warmup, 1.0)
    return optax.chain(
        optax.clip_by_global_norm(config.grad_clip),
        optax.adamw(schedule, weight_decay=config.weight_decay),
    )


def init_dt_state(config: DTTrainConfig) -> TrainState:
    """Fresh TrainState from ``config.seed``: network init and a separate training key stream (jitted)."""
    return _cached_init(compile_key(config))(jnp.asarray(config.seed, jnp.uint32))


@functools.lru_cache(maxsize=8)
def _cached_init(config: DTTrainConfig) -> Callable[[jax.Array], TrainState]:
    """Jitted ``init(seed) -> TrainState`` per distinct network (seed traced: no recompile per seed)."""

    def init(seed: jax.Array) -> TrainState:
        init_rng, train_rng = jax.random.split(jax.random.key(seed))
        params = make_dt_network(config.gpt_config).init(init_rng)
        return create_train_state(params, make_dt_optimizer(config), train_rng)

    return jax.jit(init)


def dt_loss(apply_fn: Callable[..., jax.Array], params: Any, batch: Segments, dropout_rng: Optional[jax.Array]) -> jax.Array:
    """Mean squared action error over the real (unpadded) steps of the batch."""
    pred = apply_fn(params, batch.rtg, batch.states, batch.actions, batch.timesteps, batch.mask, dropout_rng)
    m = batch.mask[..., None].astype(jnp.float32)
    return jnp.sum(m * (pred - batch.actions) ** 2) / (jnp.sum(m) * pred.shape[-1])


def make_dt_step(config: DTTrainConfig) -> Callable[[TrainState, DTData], tuple[TrainState, Any]]:
    """Pure ``step(state, data) -> (state, loss)``: sample segments, masked MSE, clipped AdamW."""
    net = make_dt_network(config.gpt_config)
    optimizer = make_dt_optimizer(config)

    def step(state: TrainState, data: DTData) -> tuple[TrainState, Any]:
        rng, sample_rng, dropout_rng = jax.random.split(jax.random.wrap_key_data(state.rng), 3)
        batch = sample_segments(data, sample_rng, config.batch_size, config.context)
        loss, grads = jax.value_and_grad(lambda p: dt_loss(net.apply, p, batch, dropout_rng))(state.params)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        new = TrainState(
            step=state.step + 1, params=params, ema_params=params, opt_state=opt_state, rng=jax.random.key_data(rng)
        )
        return new, loss

    return step


@functools.lru_cache(maxsize=8)
def _cached_chunk(key: DTTrainConfig) -> Callable[..., Any]:
    """One jitted chunk function per distinct step math."""
    return scan_steps(make_dt_step(key))


def dt_chunk(config: DTTrainConfig) -> Callable[..., Any]:
    """Jitted ``chunk(state, data, num_steps) -> (state, losses)``, shared by equal configs."""
    return _cached_chunk(compile_key(config))


def dt_meta(config: DTTrainConfig, fingerprint: str) -> dict[str, Any]:
    """Checkpoint meta of a DT run."""
    return make_meta("dt", config, config.gpt_config, config.normalizer, fingerprint)


def train_dt(config: DTTrainConfig, dataset: Dataset, workdir: str, progress: bool = True) -> TrainState:
    """Trains (or resumes) a Decision Transformer.

    Args:
      config: the run's settings; ``config.steps`` is the total, counted from step 0.
      dataset: offline data of ``config.env`` (sizes checked).
      workdir: checkpoints (``checkpoints/``) and ``log.jsonl``. A checkpoint there is resumed
        (saved normalizer and rng: the run continues bit for bit); one of another config or
        dataset raises CheckpointMismatchError.
      progress: show a tqdm bar.

    Returns:
      The final TrainState (also saved as the last checkpoint).
    """
    check_dataset(config.env, config.obs_dim, config.action_dim, dataset)
    meta = dt_meta(config, dataset_fingerprint(dataset))
    return train_model(config, dataset, workdir, meta, init_dt_state, make_dt_data, dt_chunk(config), progress, "dt")


def load_dt(path: str, step: Optional[int] = None) -> tuple[DTTrainConfig, Any, Normalizer]:
    """Loads a trained Decision Transformer.

    Args:
      path: a training workdir (newest checkpoint, or ``step``) or a file from ``export_dt``.
      step: checkpoint step (workdir only).

    Returns:
      (config, params, state normalizer); ``jaxplan.planners.dt.make_dt_policy(config, target)``
      acts with ``DTParams(params, normalizer)``.
    """
    return load_model(path, "dt", dt_config_from_dict, init_dt_state, step)


def export_dt(workdir: str, path: str, step: Optional[int] = None, param_dtype: str = "float32") -> int:
    """Writes a workdir's params, normalizer and config to one file; returns its bytes (about half with ``param_dtype="bfloat16"``)."""
    _, params, normalizer = load_dt(workdir, step)
    return export_model(path, read_meta(workdir, step), params, normalizer, param_dtype)
