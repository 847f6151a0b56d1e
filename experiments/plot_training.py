"""Training curves from log.jsonl files: loss against steps and against training seconds, one line per run.

  python experiments/plot_training.py docs/results/s50/dd_hopper-medium_dim32_log.jsonl \
      docs/results/s50/dd_hopper-medium_dim128_log.jsonl --labels "dim 32" "dim 128" --out loss.png

Each file is a training workdir's log.jsonl (or a workdir, whose log.jsonl is read): one record per
`steps_per_call` steps with "step", "loss" (the mean over those steps) and "seconds" (their wall-clock).
The seconds panel sums them, so the first record's compile counts, as it did for the run's budget.
Curves are smoothed over --window records; the loss axis is logarithmic. Prints, per run, the steps,
the seconds, and the smoothed loss at the end and at the steps every run reached.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np


def read_curve(path: str) -> dict[str, np.ndarray]:
    """(step, loss, cumulative seconds) arrays of one log.jsonl file or workdir; ValueError without loss records."""
    if os.path.isdir(path):
        path = os.path.join(path, "log.jsonl")
    with open(path) as f:
        records = [json.loads(line) for line in f if line.strip()]
    rows = [r for r in records if "step" in r and "loss" in r]
    if not rows:
        raise ValueError(f"{path}: no training records (lines with 'step' and 'loss')")
    return {"step": np.array([r["step"] for r in rows], float), "loss": np.array([r["loss"] for r in rows], float),
            "seconds": np.cumsum([r.get("seconds", 0.0) for r in rows])}


def smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over `window` records (fewer at the start)."""
    c = np.cumsum(np.insert(x, 0, 0.0))
    n = np.minimum(np.arange(1, len(x) + 1), window)
    return (c[1:] - c[np.arange(1, len(x) + 1) - n]) / n


def loss_at(curve: dict[str, np.ndarray], step: float, window: int) -> float:
    """Smoothed loss at the last record at or before `step`."""
    i = int(np.searchsorted(curve["step"], step, side="right")) - 1
    return float(smooth(curve["loss"], window)[max(i, 0)])


def main(argv: list[str] | None = None) -> int:
    """Reads the logs, prints the table, draws the figure."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="+", help="log.jsonl files or training workdirs")
    ap.add_argument("--labels", nargs="*", help="one per log (default: the file names)")
    ap.add_argument("--window", type=int, default=10, help="records to average over (default 10)")
    ap.add_argument("--title", default="training loss")
    ap.add_argument("--out", default="training_loss.png")
    args = ap.parse_args(argv)
    if args.labels and len(args.labels) != len(args.logs):
        ap.error(f"--labels: {len(args.labels)} given for {len(args.logs)} logs")
    if args.window < 1:
        ap.error("--window must be >= 1")
    labels = args.labels or [os.path.basename(os.path.normpath(p)) for p in args.logs]
    try:
        curves = [read_curve(p) for p in args.logs]
    except (OSError, ValueError) as e:
        ap.error(str(e))
    common = min(c["step"][-1] for c in curves)
    print(f"| run | steps | seconds | loss at the end | loss at step {common:,.0f} |")
    print("|---|---|---|---|---|")
    for label, c in zip(labels, curves):
        print(f"| {label} | {c['step'][-1]:,.0f} | {c['seconds'][-1]:.1f} | {loss_at(c, c['step'][-1], args.window):.4f} | "
              f"{loss_at(c, common, args.window):.4f} |")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for label, c in zip(labels, curves):
        y = smooth(c["loss"], args.window)
        axes[0].plot(c["step"], y, label=label)
        axes[1].plot(c["seconds"], y, label=label)
    axes[0].set_xlabel("training step")
    axes[1].set_xlabel("training seconds (the first record's compile included)")
    axes[0].set_ylabel(f"loss (mean of {args.window} records)")
    for ax in axes:
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(args.title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    fig.savefig(args.out, dpi=110)
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
