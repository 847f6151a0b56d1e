"""Train (or resume) a Decision Transformer baseline on a D4RL-format HDF5 file.

GPU:        python experiments/train_dt.py --dataset hopper-medium-expert-v2.hdf5 --env hopper --workdir runs/dt
CPU smoke:  python experiments/train_dt.py --dataset FILE --workdir /tmp/dt --tiny --steps 20
"""

from __future__ import annotations

from jaxplan.training.cli import config_from_args, run_training, training_parser
from jaxplan.training.dt import DTTrainConfig, export_dt, train_dt

TINY = dict(layers=1, dim=16, context=4, batch_size=16, warmup_steps=10, steps_per_call=10, checkpoint_every=100)
OVERRIDES = [
    ("steps", int), ("max-seconds", float), ("steps-per-call", int), ("checkpoint-every", int), ("seed", int),
    ("batch-size", int), ("learning-rate", float), ("warmup-steps", int), ("context", int), ("layers", int),
    ("dim", int), ("rtg-scale", float), ("matmul-precision", str),
]


def main(argv: list[str] | None = None) -> None:
    """Parse, load, train, optionally export."""
    args = training_parser(__doc__, TINY, OVERRIDES).parse_args(argv)
    config = config_from_args(DTTrainConfig, args, TINY)
    run_training(config, args, train_dt, export_dt, "transitions")


if __name__ == "__main__":
    main()
