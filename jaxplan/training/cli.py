"""What the training scripts share: common flags, config overrides, the train-then-export run."""

from __future__ import annotations

import argparse
import json
from typing import Any, Callable, Sequence

from jaxplan.distributed import add_distributed_flags, is_main_process


def training_parser(
    doc: str, tiny: dict[str, Any], overrides: Sequence[tuple[str, Callable]], data_parallel: bool = False,
    warm_start: bool = False,
) -> argparse.ArgumentParser:
    """Flags every training script takes, plus `--NAME TYPE` overrides of config fields.

    `data_parallel` adds `--num-devices` and the multi-host flags (`jaxplan.distributed`), for
    trainers that take a `devices` argument; `warm_start` adds `--init-from`, for trainers that
    take an `init_from` argument.
    """
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="D4RL-format .hdf5 file")
    p.add_argument("--env", default="hopper", help="hopper | walker2d (dataset sizes are checked against it)")
    p.add_argument("--workdir", required=True, help="checkpoints and log.jsonl; resumed if it holds a checkpoint")
    p.add_argument("--tiny", action="store_true", help="tiny CPU config: " + json.dumps(tiny))
    p.add_argument("--export", help="also write the (EMA) params + normalizer + config to this one file")
    p.add_argument("--export-dtype", choices=("float32", "bfloat16"), default="float32",
                   help="dtype the export stores the params in (bfloat16: half the bytes; loaded back as float32)")
    p.add_argument("--no-progress", action="store_true")
    for name, typ in overrides:
        p.add_argument(f"--{name}", type=typ)
    if warm_start:
        p.add_argument("--init-from", help="exported model to warm-start a fresh --workdir from (its weights and "
                       "normalizer; new optimiser; only optimiser/loop flags may differ from its config)")
    if data_parallel:
        p.add_argument("--num-devices", type=int, help="split batches over the first N devices (default: all)")
        add_distributed_flags(p)
    return p


def devices_from_args(args: argparse.Namespace) -> list | None:
    """The first `--num-devices` devices, or None (all) when the flag is absent."""
    import jax

    n = getattr(args, "num_devices", None)
    if n is None:
        return None
    if not 1 <= n <= len(jax.devices()):
        raise ValueError(f"--num-devices must be in [1, {len(jax.devices())}] (the devices there are), got {n}")
    return jax.devices()[:n]


def config_from_args(cls: type, args: argparse.Namespace, tiny: dict[str, Any]) -> Any:
    """A config of class `cls`: its defaults, then `tiny` if --tiny, then every flag that was given."""
    changes = dict(tiny) if args.tiny else {}
    fields = set(cls.__dataclass_fields__)
    changes.update({k: v for k, v in vars(args).items() if k in fields and v is not None})
    return cls(**changes)


def run_training(config: Any, args: argparse.Namespace, train_fn: Callable, export_fn: Callable, size_key: str) -> None:
    """Load the dataset, train (or resume) on `--num-devices` devices, optionally export; one JSON line per stage (process 0)."""
    from jaxplan.training.config import config_to_dict
    from jaxplan.training.loop import load_env_dataset

    dataset = load_env_dataset(args.dataset, config.env)
    say = print if is_main_process() else (lambda *a: None)
    say(json.dumps({"config": config_to_dict(config), size_key: len(dataset)}))
    devices = devices_from_args(args)
    kw = {} if devices is None else {"devices": devices}
    if getattr(args, "init_from", None):
        kw["init_from"] = args.init_from
    state = train_fn(config, dataset, args.workdir, progress=not args.no_progress, **kw)
    say(json.dumps({"workdir": args.workdir, "step": int(state.step)}))
    from jaxplan.training.holdout import read_best

    best = read_best(args.workdir)
    if best is not None:
        say(json.dumps({"best": best}))
    if args.export:
        size = export_fn(args.workdir, args.export, param_dtype=args.export_dtype)
        say(json.dumps({"export": args.export, "bytes": size, "param_dtype": args.export_dtype}))
