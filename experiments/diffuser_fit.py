"""Has a diffuser learnt its data's distribution, or memorised its training windows?

  python experiments/diffuser_fit.py --env hopper \\
      --diffuser jaxplan/assets/models/hopper-medium-expert/diffuser_dim32.msgpack \\
      --dataset .data/hopper-medium-expert.hdf5 \\
      --held-out .data/hopper-medium-expert_seed1.hdf5 --out out/diffuser_fit

For each --diffuser, the denoising loss it was trained on (random noise level, condition dropout,
first state inpainted) on windows of --dataset (its training file) and of each --held-out file
(episodes of the same behaviour policies it never saw: `make_datasets.py --seed 1`), all under the
diffuser's own normaliser, with the same noise draws for every model. A held-out loss several times
the training loss means the model reproduces its training windows rather than the policies'
distribution, and its plans will not generalise to states the episodes reach off those windows
(session 65: hopper medium-expert's committed diffuser, 0.0211 on a regenerated twin of its 60,000
training transitions, 0.0869 on held-out ones). Writes diffuser_fit.json and a bar chart diffuser_fit.png.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jaxplan.envs as envs
from jaxplan.cli import positive_int
from jaxplan.provenance import run_meta
from jaxplan.training import dataset_loss, load_diffuser
from jaxplan.training.loop import load_env_dataset


def plot(rows: list[dict], files: list[str], path: str) -> None:
    """One group of bars per diffuser: its loss on each file, with the standard error."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(max(5, 1.4 * len(rows) * len(files) + 1.5), 4.0))
    width = 0.8 / len(files)
    x = np.arange(len(rows))
    for j, f in enumerate(files):
        means = [r["losses"][f]["mean"] for r in rows]
        ses = [r["losses"][f]["se"] for r in rows]
        label = os.path.basename(f) + (" (training file)" if j == 0 else " (held out)")
        ax.bar(x + (j - (len(files) - 1) / 2) * width, means, width, yerr=ses, label=label)
    ax.set_xticks(x, [r["label"] for r in rows], fontsize=8, rotation=15, ha="right")
    ax.set_ylabel("denoising loss")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    """Measures each --diffuser's loss on --dataset and on each --held-out file."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, choices=envs.names())
    p.add_argument("--diffuser", nargs="+", required=True, help="exported diffusers (or training workdirs)")
    p.add_argument("--dataset", required=True, help="the diffusers' training file (D4RL-format .hdf5)")
    p.add_argument("--held-out", nargs="+", required=True, help="files of episodes the diffusers never saw")
    p.add_argument("--batches", type=positive_int, default=16)
    p.add_argument("--batch-size", type=positive_int, default=256)
    p.add_argument("--labels", nargs="+", default=None, help="one short name per --diffuser for the plot (default: file names)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/diffuser_fit")
    args = p.parse_args(argv)
    if args.batches < 2:
        p.error("argument --batches: must be >= 2 (the standard error needs two)")
    if args.labels is not None and len(args.labels) != len(args.diffuser):
        p.error(f"argument --labels: {len(args.labels)} labels for {len(args.diffuser)} diffusers")
    labels = args.labels or [os.path.basename(d) for d in args.diffuser]
    files = [args.dataset, *args.held_out]
    datasets = {f: load_env_dataset(f, args.env) for f in files}
    rows = []
    for path, label in zip(args.diffuser, labels):
        config, params, normalizer = load_diffuser(path)
        if config.env != args.env:
            raise SystemExit(f"{path}: a {config.env} diffuser, not {args.env}")
        losses = {}
        for f in files:
            mean, se = dataset_loss(config, params, normalizer, datasets[f], args.batches, args.batch_size, args.seed)
            losses[f] = {"mean": mean, "se": se, "transitions": len(datasets[f])}
        rows.append({"diffuser": path, "label": label, "losses": losses,
                     "held_out_over_training": [losses[f]["mean"] / losses[args.dataset]["mean"] for f in args.held_out]})
    os.makedirs(args.out, exist_ok=True)
    plot(rows, files, os.path.join(args.out, "diffuser_fit.png"))
    meta = run_meta(seed=args.seed, batches=args.batches, batch_size=args.batch_size, dataset=args.dataset,
                    held_out=args.held_out)
    with open(os.path.join(args.out, "diffuser_fit.json"), "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=1)
    print(f"denoising loss, mean +- SE over {args.batches} x {args.batch_size} windows (seed {args.seed})")
    print("| diffuser | " + " | ".join(os.path.basename(f) for f in files) + " | held out / training |")
    print("|---|" + "---|" * len(files) + "---|")
    for r in rows:
        cells = [f"{r['losses'][f]['mean']:.4f} +- {r['losses'][f]['se']:.4f}" for f in files]
        print(f"| {r['diffuser']} | " + " | ".join(cells) + " | "
              + ", ".join(f"{x:.2f}" for x in r["held_out_over_training"]) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
