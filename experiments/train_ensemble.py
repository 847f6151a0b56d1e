"""Train (or resume) an inverse-dynamics Deep Ensemble (MSE or NLL members) on a D4RL-format HDF5 file.

GPU:        python experiments/train_ensemble.py --dataset hopper-medium-expert-v2.hdf5 --env hopper --head nll --workdir runs/ens_nll
CPU smoke:  python experiments/train_ensemble.py --dataset FILE --workdir /tmp/ens --tiny --steps 20
Early stopping on held-out episodes: add --holdout-fraction 0.1 --holdout-every 2000 --patience 5; the log gets
holdout_error, workdir/best.msgpack holds the best check's model and --export writes that one. --holdout-pairs
FILE.npz (plan_quality.py --save-pairs: a diffuser's planned next states with the data's actions) checks on those
pairs instead.
All local devices split each batch (--num-devices N: the first N); several hosts: add
--coordinator-address HOST:PORT --num-processes N --process-id I on each (README, "Several devices").
"""

from __future__ import annotations

from jaxplan.training import EnsembleTrainConfig, export_ensemble, train_ensemble
from jaxplan.distributed import initialize_from_args
from jaxplan.training.cli import config_from_args, run_training, training_parser

TINY = dict(members=2, hidden=(16, 16), batch_size=32, steps_per_call=10, checkpoint_every=100)
OVERRIDES = [
    ("head", str), ("members", int), ("uncertainty", str), ("steps", int), ("max-seconds", float), ("steps-per-call", int),
    ("checkpoint-every", int), ("seed", int), ("batch-size", int), ("learning-rate", float),
    ("ema-start", int), ("normalizer", str), ("compute-dtype", str), ("matmul-precision", str),
    ("hidden", lambda s: tuple(int(h) for h in s.split(","))),  # e.g. 512,512
    ("holdout-fraction", float), ("holdout-pairs", str), ("holdout-every", int), ("patience", int), ("min-delta", float),
]


def main(argv: list[str] | None = None) -> None:
    """Parse, load, train, optionally export."""
    args = training_parser(__doc__, TINY, OVERRIDES, data_parallel=True).parse_args(argv)
    initialize_from_args(args)  # several hosts: before anything touches a device
    config = config_from_args(EnsembleTrainConfig, args, TINY)
    run_training(config, args, train_ensemble, export_ensemble, "transitions")


if __name__ == "__main__":
    main()
