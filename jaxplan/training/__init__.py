"""jaxplan.training: train states, jitted scanned training steps, orbax checkpoints, train/load entry points."""

from jaxplan.training.checkpoint import CheckpointMismatchError as CheckpointMismatchError
from jaxplan.training.checkpoint import Checkpointer as Checkpointer
from jaxplan.training.checkpoint import dataset_fingerprint as dataset_fingerprint
from jaxplan.training.checkpoint import read_export as read_export
from jaxplan.training.config import COMPUTE_DTYPES as COMPUTE_DTYPES
from jaxplan.training.config import MATMUL_PRECISIONS as MATMUL_PRECISIONS
from jaxplan.training.config import RETURNS_SCALES as RETURNS_SCALES
from jaxplan.training.config import DiffuserTrainConfig as DiffuserTrainConfig
from jaxplan.training.config import EnsembleTrainConfig as EnsembleTrainConfig
from jaxplan.training.config import config_to_dict as config_to_dict
from jaxplan.training.config import diffuser_config_from_dict as diffuser_config_from_dict
from jaxplan.training.config import ensemble_config_from_dict as ensemble_config_from_dict
from jaxplan.training.diffuser import dataset_loss as dataset_loss
from jaxplan.training.diffuser import diffuser_chunk as diffuser_chunk
from jaxplan.training.diffuser import diffuser_window_data as diffuser_window_data
from jaxplan.training.diffuser import export_diffuser as export_diffuser
from jaxplan.training.diffuser import init_diffuser_state as init_diffuser_state
from jaxplan.training.diffuser import load_diffuser as load_diffuser
from jaxplan.training.diffuser import make_diffuser_step as make_diffuser_step
from jaxplan.training.diffuser import train_diffuser as train_diffuser
from jaxplan.training.ensemble import ensemble_chunk as ensemble_chunk
from jaxplan.training.ensemble import ensemble_transitions as ensemble_transitions
from jaxplan.training.ensemble import export_ensemble as export_ensemble
from jaxplan.training.ensemble import init_ensemble_state as init_ensemble_state
from jaxplan.training.ensemble import load_ensemble as load_ensemble
from jaxplan.training.ensemble import make_ensemble_step as make_ensemble_step
from jaxplan.training.ensemble import train_ensemble as train_ensemble
from jaxplan.training.holdout import HoldoutMonitor as HoldoutMonitor
from jaxplan.training.holdout import read_best as read_best
from jaxplan.training.loop import check_dataset as check_dataset
from jaxplan.training.loop import load_env_dataset as load_env_dataset
from jaxplan.training.loop import read_log as read_log
from jaxplan.training.train_state import TrainState as TrainState
from jaxplan.training.train_state import cast_floating as cast_floating
from jaxplan.training.train_state import create_train_state as create_train_state
from jaxplan.training.train_state import ema_update as ema_update
from jaxplan.training.train_state import mixed_precision as mixed_precision
from jaxplan.training.train_state import precision_context as precision_context
from jaxplan.training.train_state import scan_steps as scan_steps

__all__ = [
    "COMPUTE_DTYPES",
    "MATMUL_PRECISIONS",
    "RETURNS_SCALES",
    "CheckpointMismatchError",
    "Checkpointer",
    "DiffuserTrainConfig",
    "EnsembleTrainConfig",
    "HoldoutMonitor",
    "TrainState",
    "cast_floating",
    "check_dataset",
    "config_to_dict",
    "create_train_state",
    "dataset_fingerprint",
    "dataset_loss",
    "diffuser_chunk",
    "diffuser_config_from_dict",
    "diffuser_window_data",
    "ema_update",
    "ensemble_chunk",
    "ensemble_config_from_dict",
    "ensemble_transitions",
    "export_diffuser",
    "export_ensemble",
    "init_diffuser_state",
    "init_ensemble_state",
    "load_diffuser",
    "load_ensemble",
    "load_env_dataset",
    "make_diffuser_step",
    "make_ensemble_step",
    "mixed_precision",
    "precision_context",
    "read_best",
    "read_export",
    "read_log",
    "scan_steps",
    "train_diffuser",
    "train_ensemble",
]
