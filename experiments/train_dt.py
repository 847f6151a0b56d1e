"""Train (or resume) a Decision Transformer baseline on a D4RL-format HDF5 file.

GPU:        python experiments/train_dt.py --dataset hopper-medium-expert-v2.hdf5 --env hopper --workdir runs/dt
CPU smoke:  python experiments/train_dt.py --dataset FILE --workdir /tmp/dt --tiny --steps 20
"""

from __future__ import annotations

import argparse
import json

from jaxplan.training import config_to_dict, load_env_dataset
from jaxplan.training.dt import DTTrainConfig, export_dt, train_dt

TINY = dict(layers=1, dim=16, context=4, batch_size=16, warmup_steps=10, steps_per_call=10, checkpoint_every=100)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line flags; unset flags keep the config's defaults."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="D4RL-format .hdf5 file")
    p.add_argument("--env", default="hopper", help="hopper | walker2d (dataset sizes are checked against it)")
    p.add_argument("--workdir", required=True, help="checkpoints and log.jsonl; resumed if it holds a checkpoint")
    p.add_argument("--tiny", action="store_true", help="tiny CPU config: " + json.dumps(TINY))
    p.add_argument("--export", help="also write params + normalizer + config to this one file")
    p.add_argument("--no-progress", action="store_true")
    for name, typ in [
        ("steps", int), ("max-seconds", float), ("steps-per-call", int), ("checkpoint-every", int), ("seed", int),
        ("batch-size", int), ("learning-rate", float), ("warmup-steps", int), ("context", int), ("layers", int),
        ("dim", int), ("rtg-scale", float), ("matmul-precision", str),
    ]:
        p.add_argument(f"--{name}", type=typ)
    return p.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> DTTrainConfig:
    """DTTrainConfig: defaults, then --tiny, then explicit flags."""
    changes = dict(TINY) if args.tiny else {}
    fields = set(DTTrainConfig.__dataclass_fields__)
    changes.update({k: v for k, v in vars(args).items() if k in fields and v is not None})
    return DTTrainConfig(**changes)


def main(argv: list[str] | None = None) -> None:
    """Parse, load, train, optionally export."""
    args = parse_args(argv)
    config = config_from_args(args)
    dataset = load_env_dataset(args.dataset, config.env)
    print(json.dumps({"config": config_to_dict(config), "transitions": len(dataset)}))
    state = train_dt(config, dataset, args.workdir, progress=not args.no_progress)
    print(json.dumps({"workdir": args.workdir, "step": int(state.step)}))
    if args.export:
        print(json.dumps({"export": args.export, "bytes": export_dt(args.workdir, args.export)}))


if __name__ == "__main__":
    main()
