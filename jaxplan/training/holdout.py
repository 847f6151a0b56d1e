"""Held-out checks during training: log a model's error on episodes it does not train on, keep the best, stop early.

The training loop calls a ``HoldoutMonitor`` every ``every`` steps (and at the last one). It
measures ``error_fn(ema_params)``, writes the EMA params of the best check so far to
``workdir/best.msgpack`` (an ordinary export: ``load_ensemble`` reads it) and its record to
``workdir/best.json`` (``extra_fns``, e.g. the same error on as many training transitions, are
logged beside it and not monitored), and, with a ``patience``, asks the loop to stop once more than
``patience`` checks in a row have not improved on the best by ``min_delta`` (flax's
``EarlyStopping`` keeps that count). ``best.json`` also holds every check's (step, error), so a
run resumed from a checkpoint at step S replays the checks up to S and redoes the later ones,
counting each check once.

The best model is kept in its own file rather than through orbax's ``best_fn`` retention: with
``best_fn`` orbax may delete the newest checkpoint, which resuming needs.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Any, Callable, Optional

from flax.training.early_stopping import EarlyStopping

from jaxplan.distributed import is_main_process
from jaxplan.training.checkpoint import export_model

__all__ = ["BEST_FILE", "BEST_RECORD", "HoldoutMonitor", "read_best"]

BEST_FILE = "best.msgpack"
BEST_RECORD = "best.json"


def read_best(workdir: str) -> Optional[dict[str, Any]]:
    """The best held-out check of a run (``best.json``: step, holdout_error, ...), or None if it made none."""
    path = os.path.join(workdir, BEST_RECORD)
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)


@dataclasses.dataclass
class HoldoutMonitor:
    """Host-side state of the held-out checks of one run (see the module docstring)."""

    error_fn: Callable[[Any], float]  # EMA params -> error on the held-out data (lower is better)
    workdir: str
    every: int
    patience: Optional[int] = None  # None: check and keep the best, never stop
    min_delta: float = 0.0
    held_out: int = 0  # transitions checked, for the record
    extra_fns: dict = dataclasses.field(default_factory=dict)  # log name -> error function, logged beside (not monitored)
    stopper: EarlyStopping = dataclasses.field(init=False)
    best_step: Optional[int] = dataclasses.field(init=False, default=None)
    history: list = dataclasses.field(init=False, default_factory=list)  # [step, error] of every check so far

    def __post_init__(self) -> None:
        # flax's patience is the count of non-improving checks tolerated; None here means "never stop".
        self.stopper = EarlyStopping(min_delta=self.min_delta, patience=self.patience if self.patience is not None else 0)

    @property
    def should_stop(self) -> bool:
        """True once ``patience`` is set and exceeded."""
        return self.patience is not None and bool(self.stopper.should_stop)

    def resume(self, step: Optional[int] = None) -> "HoldoutMonitor":
        """Picks up the checks up to ``step`` (the resumed checkpoint's; None: all) from ``best.json``, if any.

        The checks past ``step`` are dropped, since the resumed run redoes them; a ``best.json``
        written before the record kept its checks resumes its count as saved.
        """
        saved = read_best(self.workdir)
        if saved is None:
            return self
        if "checks" not in saved:
            self.best_step = int(saved["step"])
            self.stopper = self.stopper.replace(
                best_metric=float(saved["holdout_error"]),
                patience_count=int(saved["checks_since_best"]),
                should_stop=bool(saved["stopped"]) and self.patience is not None,
            )
            return self
        for s, error in saved["checks"]:
            if step is None or s <= step:
                self._update(int(s), float(error))
        return self

    def _update(self, step: int, error: float) -> bool:
        """Counts one check; True if it is the best so far."""
        self.stopper = self.stopper.update(error)
        self.history.append([step, error])
        improved = bool(self.stopper.has_improved)
        if improved:
            self.best_step = step
        return improved

    def next_check(self, step: int) -> int:
        """The first check step after ``step``."""
        return (step // self.every + 1) * self.every

    def check(self, step: int, ema_params: Any, normalizer: Any, meta: dict[str, Any]) -> dict[str, Any]:
        """Measures the error at ``step``; keeps the model if it is the best; returns the log fields."""
        error = float(self.error_fn(ema_params))
        if not math.isfinite(error):
            raise FloatingPointError(f"held-out error is {error} at step {step}")
        improved = self._update(step, error)
        record = {
            "step": self.best_step,
            "holdout_error": float(self.stopper.best_metric),
            "checks_since_best": int(self.stopper.patience_count),
            "stopped": self.should_stop,
            "held_out_transitions": self.held_out,
            "checks": self.history,
        }
        if is_main_process():
            if improved:
                export_model(os.path.join(self.workdir, BEST_FILE), {**meta, "step": step, "holdout": record},
                             ema_params, normalizer)
            with open(os.path.join(self.workdir, BEST_RECORD), "w") as f:
                json.dump(record, f, indent=1)
        fields = {"holdout_error": error, "best_step": self.best_step, "best_holdout_error": record["holdout_error"]}
        return {**fields, **{name: float(fn(ema_params)) for name, fn in self.extra_fns.items()}}
