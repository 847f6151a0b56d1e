"""Frozen training configurations; defaults are the Decision Diffuser reference's (METHOD.md §3).

Sources of the defaults:
- anuragajay/decision-diffuser, ``code/config/locomotion_config.py``: horizon 100, dim 128,
  dim_mults (1, 4, 8), condition_dropout 0.25, CDFNormalizer, discount 0.99,
  termination_penalty -100, returns_scale 400.0 (its one dataset, hopper-medium-expert-v2),
  batch_size 32, learning_rate 2e-4, gradient_accumulate_every 2, ema_decay 0.995,
  n_train_steps 1e6. EMA cadence (every 10 steps from step 2000) is the Diffuser trainer's.
  K = 100 denoising steps is the EA paper's (the DD repo uses 200).
- Walker2d returns_scale 550.0: the DD reference config documents only hopper; the Decision
  Stacks code built on it (Zhao & Grover 2023, DD's trainer and config) sets
  ``returns_scale = 550.0 # Determined using rewards from the dataset`` for walker datasets
  (and 400.0 for hopper, 1200.0 for halfcheetah).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

from jaxplan.nets import EnsembleConfig, UnetConfig

__all__ = [
    "RETURNS_SCALES",
    "COMPUTE_DTYPES",
    "MATMUL_PRECISIONS",
    "DiffuserTrainConfig",
    "EnsembleTrainConfig",
    "env_sizes",
    "compile_key",
    "config_to_dict",
    "diffuser_config_from_dict",
    "ensemble_config_from_dict",
]

RETURNS_SCALES = {"hopper": 400.0, "walker2d": 550.0}
COMPUTE_DTYPES = ("float32", "bfloat16")
# None keeps the backend's default (TF32 for float32 convs/matmuls on H100).
MATMUL_PRECISIONS = (None, "default", "high", "highest", "bfloat16", "tensorfloat32", "float32")
NORMALIZERS = ("cdf", "gaussian", "minmax")
PAD_VALUES = ("zero", "normalized_zero")
# Fields that only schedule the loop: a run may resume with different values of these.
LOOP_FIELDS = ("steps", "steps_per_call", "checkpoint_every", "max_to_keep", "max_seconds",
               "holdout_every", "patience", "min_delta")  # the last three: EnsembleTrainConfig's early stopping
# Fields of the optimisation only: a warm start (``init_from``) may change these and LOOP_FIELDS;
# every other field (network, data windows, normalizer, env) must be the exported model's.
OPTIMISER_FIELDS = ("learning_rate", "batch_size", "grad_accum", "ema_decay", "ema_every", "ema_start", "seed",
                    "compute_dtype", "matmul_precision", "condition_dropout")


def env_sizes(env: str) -> tuple[int, int]:
    """(obs_dim, action_dim) of a registered environment; ValueError for an unknown name."""
    try:  # lazy: importing jaxplan.envs loads MuJoCo / MJX
        from jaxplan.envs import ACTION_SIZES, OBSERVATION_SIZES
    except ImportError:  # a training-only machine without MuJoCo: the same sizes, D4RL's
        OBSERVATION_SIZES, ACTION_SIZES = {"hopper": 11, "walker2d": 17}, {"hopper": 3, "walker2d": 6}
    if env not in OBSERVATION_SIZES:
        raise ValueError(f"unknown env {env!r}; valid names: {sorted(OBSERVATION_SIZES)}")
    return OBSERVATION_SIZES[env], ACTION_SIZES[env]


def check_loop_fields(c: Any) -> None:
    """Checks the loop / optimiser fields every training config has (DD, ensemble, DT)."""
    name = type(c).__name__
    for field in ("batch_size", "steps", "steps_per_call", "checkpoint_every", "max_to_keep"):
        if getattr(c, field) < 1:
            raise ValueError(f"{name}.{field} must be >= 1 (got {getattr(c, field)}).")
    if c.max_seconds is not None and c.max_seconds < 0:
        raise ValueError(f"{name}.max_seconds must be >= 0 or None (got {c.max_seconds}).")
    if not c.learning_rate > 0:
        raise ValueError(f"{name}.learning_rate must be > 0 (got {c.learning_rate}).")
    if c.normalizer not in NORMALIZERS:
        raise ValueError(f"{name}.normalizer must be one of {NORMALIZERS} (got {c.normalizer!r}).")
    if c.matmul_precision not in MATMUL_PRECISIONS:
        raise ValueError(f"{name}.matmul_precision must be one of {MATMUL_PRECISIONS} (got {c.matmul_precision!r}).")


def _check_common(c: Any) -> None:
    """Checks the fields shared by the DD and ensemble configs: the loop, EMA and compute dtype."""
    name = type(c).__name__
    check_loop_fields(c)
    if c.ema_every < 1:
        raise ValueError(f"{name}.ema_every must be >= 1 (got {c.ema_every}).")
    if c.ema_start < 0:
        raise ValueError(f"{name}.ema_start must be >= 0 (got {c.ema_start}).")
    if not 0.0 <= c.ema_decay <= 1.0:
        raise ValueError(f"{name}.ema_decay must be in [0, 1] (got {c.ema_decay}).")
    if c.compute_dtype not in COMPUTE_DTYPES:
        raise ValueError(f"{name}.compute_dtype must be one of {COMPUTE_DTYPES} (got {c.compute_dtype!r}).")


@dataclasses.dataclass(frozen=True)
class DiffuserTrainConfig:
    """Decision Diffuser training settings (network, data, optimiser, EMA, loop, checkpoints).

    Gradient accumulation: the reference averages the gradients of ``grad_accum`` micro-batches
    of ``batch_size`` windows. Every micro-batch loss is a mean over equally many elements, so
    that average is exactly the gradient of the mean loss over one batch of
    ``batch_size * grad_accum`` windows; the step computes it as that one batch (64 windows by
    default), which uses the accelerator better. ``effective_batch`` says the number.
    """

    env: str = "hopper"
    horizon: int = 100
    diffusion_steps: int = 100  # K
    dim: int = 128
    dim_mults: tuple[int, ...] = (1, 4, 8)
    condition_dropout: float = 0.25
    returns_scale: Optional[float] = None  # None: RETURNS_SCALES[env]
    gamma: float = 0.99
    termination_penalty: float = -100.0
    max_path_length: int = 1000
    pad_value: str = "zero"
    normalizer: str = "cdf"
    learning_rate: float = 2e-4
    batch_size: int = 32
    grad_accum: int = 2
    ema_decay: float = 0.995
    ema_every: int = 10
    ema_start: int = 2000
    steps: int = 1_000_000
    steps_per_call: int = 100  # training steps per host call (lax.scan length)
    seed: int = 0
    compute_dtype: str = "float32"  # "bfloat16": bf16 matmuls/convs, f32 master weights and loss
    matmul_precision: Optional[str] = None  # jax.default_matmul_precision for float32 compute
    checkpoint_every: int = 10_000
    max_to_keep: int = 2
    max_seconds: Optional[float] = None  # stop (with a checkpoint) once a call ends past this wall time

    def __post_init__(self):
        object.__setattr__(self, "dim_mults", tuple(int(m) for m in self.dim_mults))
        if self.env not in RETURNS_SCALES:
            raise ValueError(f"DiffuserTrainConfig.env must be one of {sorted(RETURNS_SCALES)} (got {self.env!r}).")
        if self.returns_scale is None:
            object.__setattr__(self, "returns_scale", RETURNS_SCALES[self.env])
        if self.horizon < 2:
            raise ValueError(f"DiffuserTrainConfig.horizon must be >= 2 (a plan needs s_t and s_t+1), got {self.horizon}.")
        if self.horizon > self.max_path_length:
            raise ValueError(f"DiffuserTrainConfig.horizon {self.horizon} exceeds max_path_length {self.max_path_length}.")
        if self.diffusion_steps < 1:
            raise ValueError(f"DiffuserTrainConfig.diffusion_steps must be >= 1 (got {self.diffusion_steps}).")
        if self.grad_accum < 1:
            raise ValueError(f"DiffuserTrainConfig.grad_accum must be >= 1 (got {self.grad_accum}).")
        if not self.returns_scale > 0:
            raise ValueError(f"DiffuserTrainConfig.returns_scale must be > 0 (got {self.returns_scale}).")
        if self.pad_value not in PAD_VALUES:
            raise ValueError(f"DiffuserTrainConfig.pad_value must be one of {PAD_VALUES} (got {self.pad_value!r}).")
        _check_common(self)
        self.unet_config  # validates the network settings (horizon vs dim_mults, dim, ...)

    def replace(self, **changes) -> "DiffuserTrainConfig":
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
    def effective_batch(self) -> int:
        """Windows per optimiser step: batch_size * grad_accum."""
        return self.batch_size * self.grad_accum

    @property
    def unet_config(self) -> UnetConfig:
        """The U-Net this config trains."""
        return UnetConfig(
            horizon=self.horizon,
            obs_dim=self.obs_dim,
            dim=self.dim,
            dim_mults=self.dim_mults,
            condition_dropout=self.condition_dropout,
        )


@dataclasses.dataclass(frozen=True)
class EnsembleTrainConfig:
    """Inverse-dynamics Deep Ensemble training settings.

    Defaults: 5 members of 2 x 512 ReLU (EA paper); Adam 2e-4 and the EMA schedule of DD, which
    trains its inverse-dynamics model with the same optimiser. Batches are 256 transitions
    (the papers give no transition batch for a separately trained model). Actions are kept raw:
    D4RL locomotion actions already lie in [-1, 1].
    """

    env: str = "hopper"
    members: int = 5
    hidden: tuple[int, ...] = (512, 512)
    head: str = "mse"  # "mse" or "nll"
    uncertainty: str = "variance"  # "variance" (paper) or "std" (reference code)
    normalizer: str = "cdf"  # must be the Decision Diffuser's: the planner feeds its states
    learning_rate: float = 2e-4
    batch_size: int = 256
    ema_decay: float = 0.995
    ema_every: int = 10
    ema_start: int = 2000
    steps: int = 200_000
    steps_per_call: int = 500
    seed: int = 0
    compute_dtype: str = "float32"
    matmul_precision: Optional[str] = None
    checkpoint_every: int = 50_000
    max_to_keep: int = 2
    max_seconds: Optional[float] = None  # stop (with a checkpoint) once a call ends past this wall time
    # Held-out episodes (off by default: the paper trains on every transition). With holdout_fraction > 0
    # that share of whole episodes is left out of training; every holdout_every steps the EMA ensemble's
    # mean |a_hat - a| on them is logged and the best one kept (workdir/best.msgpack, what --export writes).
    holdout_fraction: float = 0.0
    # An .npz of raw (observations, next_observations, actions) to check on instead, e.g. a diffuser's planned
    # next states with the data's actions (plan_quality.py --save-pairs); held-out episodes are then logged beside.
    holdout_pairs: Optional[str] = None
    holdout_every: int = 2000
    patience: Optional[int] = None  # stop after more than this many checks without a min_delta improvement
    min_delta: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if not 0.0 <= self.holdout_fraction < 1.0:
            raise ValueError(f"EnsembleTrainConfig.holdout_fraction must be in [0, 1) (got {self.holdout_fraction}).")
        if self.holdout_every < 1:
            raise ValueError(f"EnsembleTrainConfig.holdout_every must be >= 1 (got {self.holdout_every}).")
        if self.patience is not None and (self.patience < 0 or not self.holds_out):
            raise ValueError(f"EnsembleTrainConfig.patience needs holdout_fraction > 0 or holdout_pairs, and must be "
                             f">= 0 (got patience {self.patience}, holdout_fraction {self.holdout_fraction}).")
        if self.min_delta < 0:
            raise ValueError(f"EnsembleTrainConfig.min_delta must be >= 0 (got {self.min_delta}).")
        if self.env not in RETURNS_SCALES:
            raise ValueError(f"EnsembleTrainConfig.env must be one of {sorted(RETURNS_SCALES)} (got {self.env!r}).")
        if self.members < 1:
            raise ValueError(f"EnsembleTrainConfig.members must be >= 1 (got {self.members}).")
        _check_common(self)
        self.ensemble_config  # validates head, uncertainty, hidden

    def replace(self, **changes) -> "EnsembleTrainConfig":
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
    def holds_out(self) -> bool:
        """Whether training makes held-out checks (episodes held out, or held-out pairs given)."""
        return self.holdout_fraction > 0 or self.holdout_pairs is not None

    @property
    def ensemble_config(self) -> EnsembleConfig:
        """The ensemble this config trains."""
        return EnsembleConfig(
            obs_dim=self.obs_dim,
            action_dim=self.action_dim,
            members=self.members,
            hidden=self.hidden,
            head=self.head,
            uncertainty=self.uncertainty,
        )


def config_to_dict(config: Any) -> dict[str, Any]:
    """JSON-ready dict of a config (tuples become lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


def _from_dict(cls: type, d: dict[str, Any]) -> Any:
    """Rebuilds a config from ``config_to_dict`` output; unknown keys are a clear error."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{cls.__name__} has no fields {unknown}; the checkpoint is from another version")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def diffuser_config_from_dict(d: dict[str, Any]) -> DiffuserTrainConfig:
    """Inverse of ``config_to_dict`` for DiffuserTrainConfig."""
    return _from_dict(DiffuserTrainConfig, d)


def ensemble_config_from_dict(d: dict[str, Any]) -> EnsembleTrainConfig:
    """Inverse of ``config_to_dict`` for EnsembleTrainConfig."""
    return _from_dict(EnsembleTrainConfig, d)


def compile_key(config: Any) -> Any:
    """The config with loop-only fields and the seed reset: all that the compiled step depends on."""
    defaults = type(config)()
    return config.replace(seed=0, **{f: getattr(defaults, f) for f in LOOP_FIELDS if hasattr(defaults, f)})
