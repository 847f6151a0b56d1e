"""What the training scripts share: common flags, config overrides, the train-then-export run."""

from __future__ import annotations

import argparse
import json
from typing import Any, Callable, Sequence


def training_parser(doc: str, tiny: dict[str, Any], overrides: Sequence[tuple[str, Callable]]) -> argparse.ArgumentParser:
    """Flags every training script takes, plus `--NAME TYPE` overrides of config fields."""
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="D4RL-format .hdf5 file")
    p.add_argument("--env", default="hopper", help="hopper | walker2d (dataset sizes are checked against it)")
    p.add_argument("--workdir", required=True, help="checkpoints and log.jsonl; resumed if it holds a checkpoint")
    p.add_argument("--tiny", action="store_true", help="tiny CPU config: " + json.dumps(tiny))
    p.add_argument("--export", help="also write the (EMA) params + normalizer + config to this one file")
    p.add_argument("--no-progress", action="store_true")
    for name, typ in overrides:
        p.add_argument(f"--{name}", type=typ)
    return p


def config_from_args(cls: type, args: argparse.Namespace, tiny: dict[str, Any]) -> Any:
    """A config of class `cls`: its defaults, then `tiny` if --tiny, then every flag that was given."""
    changes = dict(tiny) if args.tiny else {}
    fields = set(cls.__dataclass_fields__)
    changes.update({k: v for k, v in vars(args).items() if k in fields and v is not None})
    return cls(**changes)


def run_training(config: Any, args: argparse.Namespace, train_fn: Callable, export_fn: Callable, size_key: str) -> None:
    """Load the dataset, train (or resume), optionally export; one JSON line per stage."""
    from jaxplan.training.config import config_to_dict
    from jaxplan.training.loop import load_env_dataset

    dataset = load_env_dataset(args.dataset, config.env)
    print(json.dumps({"config": config_to_dict(config), size_key: len(dataset)}))
    state = train_fn(config, dataset, args.workdir, progress=not args.no_progress)
    print(json.dumps({"workdir": args.workdir, "step": int(state.step)}))
    if args.export:
        print(json.dumps({"export": args.export, "bytes": export_fn(args.workdir, args.export)}))
