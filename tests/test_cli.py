"""Training scripts' shared flag handling: defaults, then --tiny, then explicit flags."""

import pytest

from jaxplan.training import DiffuserTrainConfig, EnsembleTrainConfig
from jaxplan.training.cli import config_from_args, training_parser

TINY = {"horizon": 8, "dim": 8, "dim_mults": (1, 2), "diffusion_steps": 5}
OVERRIDES = [("steps", int), ("dim", int), ("dim-mults", lambda s: tuple(int(m) for m in s.split(",")))]


def _parse(argv):
    return training_parser("doc", TINY, OVERRIDES).parse_args(["--dataset", "d.hdf5", "--workdir", "w"] + argv)


def test_defaults_then_tiny_then_flags():
    cfg = config_from_args(DiffuserTrainConfig, _parse([]), TINY)
    assert (cfg.horizon, cfg.dim, cfg.steps) == (100, 128, 1_000_000)  # the paper's defaults
    cfg = config_from_args(DiffuserTrainConfig, _parse(["--tiny", "--steps", "7", "--dim", "16"]), TINY)
    assert (cfg.horizon, cfg.dim, cfg.dim_mults, cfg.steps) == (8, 16, (1, 2), 7)


def test_flags_not_in_the_config_are_ignored_and_bad_values_error():
    cfg = config_from_args(EnsembleTrainConfig, _parse(["--steps", "3", "--dim", "4"]), {})
    assert cfg.steps == 3 and cfg.members == 5  # `dim` is no ensemble field
    with pytest.raises(ValueError):
        config_from_args(DiffuserTrainConfig, _parse(["--tiny", "--steps", "0"]), TINY)  # steps must be >= 1
