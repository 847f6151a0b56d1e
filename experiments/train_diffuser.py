"""Train (or resume) a Decision Diffuser on a D4RL-format HDF5 file.

GPU (paper-size U-Net):   python experiments/train_diffuser.py --dataset hopper-medium-expert-v2.hdf5 --env hopper --workdir runs/dd
CPU smoke:                python experiments/train_diffuser.py --dataset FILE --workdir /tmp/dd --tiny --steps 20
Longer run of an export:  ... --workdir runs/dd2 --dim 32 --init-from jaxplan/assets/models/hopper-medium-expert/diffuser_dim32.msgpack
All local devices split each batch (--num-devices N: the first N); several hosts: add
--coordinator-address HOST:PORT --num-processes N --process-id I on each (README, "Several devices").
"""

from __future__ import annotations

from jaxplan.training import DiffuserTrainConfig, export_diffuser, train_diffuser
from jaxplan.distributed import initialize_from_args
from jaxplan.training.cli import config_from_args, run_training, training_parser

TINY = dict(horizon=8, diffusion_steps=5, dim=8, dim_mults=(1, 2), steps_per_call=10, checkpoint_every=100)
OVERRIDES = [
    ("steps", int), ("max-seconds", float), ("steps-per-call", int), ("checkpoint-every", int), ("seed", int),
    ("horizon", int), ("diffusion-steps", int), ("dim", int), ("batch-size", int), ("grad-accum", int),
    ("learning-rate", float), ("returns-scale", float), ("ema-start", int), ("normalizer", str),
    ("compute-dtype", str), ("matmul-precision", str),
    ("dim-mults", lambda s: tuple(int(m) for m in s.split(","))),  # e.g. 1,4,8
]


def main(argv: list[str] | None = None) -> None:
    """Parse, load, train, optionally export."""
    args = training_parser(__doc__, TINY, OVERRIDES, data_parallel=True, warm_start=True).parse_args(argv)
    initialize_from_args(args)  # several hosts: before anything touches a device
    config = config_from_args(DiffuserTrainConfig, args, TINY)
    run_training(config, args, train_diffuser, export_diffuser, "transitions")


if __name__ == "__main__":
    main()
