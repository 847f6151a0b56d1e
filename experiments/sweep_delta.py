"""Threshold sweep (the paper's Figure 4): return and saved NFE against delta, in ONE jitted call.

Every delta runs the same (seed x episode) episodes (same initial states and keys:
`make_rollout`'s `repeats`) inside one batch (delta is per episode), so the whole grid runs as
one `make_rollout` call, deltas are compared on paired episodes, and the sampler still runs
only for the episodes that need a plan.

Usage: python experiments/sweep_delta.py --env hopper --diffuser DD --ensemble E \
           --deltas 0 0.01 0.05 0.1 0.25 0.5 0.99 --seeds 5 --episodes 10 --out DIR
The grid's episodes are split over all devices; several hosts: add --coordinator-address
HOST:PORT --num-processes N --process-id I on each (process 0 writes the files).
Several runs in one figure: python experiments/sweep_delta.py --plot-from A.json B.json --out fig.png
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxplan.envs as envs
from jaxplan.cli import add_denoiser_flags, add_target_return_flag, denoiser_options
from jaxplan.distributed import add_distributed_flags, initialize_from_args, is_main_process
from jaxplan.planners.build import load_models, planner_from_models
from jaxplan.provenance import model_sha256, run_meta


def sweep(env_name: str, models, deltas, seeds: int, episodes: int, steps: int, seed: int = 0, **denoiser) -> list[dict]:
    """Run the (delta x seed x episode) grid as one batch; one row per delta (`denoiser`: see planner_from_models)."""
    deltas = np.asarray(deltas, np.float32)
    per_delta = seeds * episodes
    batch = len(deltas) * per_delta
    env = envs.make(env_name)
    policy, params = planner_from_models(models, "ensemble_action", **denoiser)
    run = envs.make_rollout(env, policy, steps)
    params = params._replace(delta=jnp.repeat(jnp.asarray(deltas), per_delta))
    t0 = time.perf_counter()
    res = jax.block_until_ready(run(jax.random.PRNGKey(seed), batch, params, repeats=len(deltas)))  # same episodes per delta
    wall = time.perf_counter() - t0
    score = envs.normalized_score(env_name, np.asarray(res.returns)).reshape(len(deltas), seeds, episodes)
    replans = np.asarray(res.policy_state.replans).reshape(len(deltas), -1).sum(1)
    n_steps = np.asarray(res.policy_state.steps).reshape(len(deltas), -1).sum(1)
    rows = []
    for i, d in enumerate(deltas):
        seed_means = score[i].mean(1)
        rows.append({
            "env": env_name, "delta": float(d), "seeds": seeds, "episodes_per_seed": episodes,
            "return_mean": float(score[i].mean()),
            "return_se_over_seeds": float(seed_means.std(ddof=1) / np.sqrt(seeds)) if seeds > 1 else 0.0,
            "saved_nfe": float(1 - replans[i] / max(n_steps[i], 1)),
            "wall_seconds_whole_grid_incl_compile": wall,
        })
    return rows


def plot(series: list[tuple[str, list[dict]]], path: str, title: str) -> None:
    """Return and saved NFE against delta on a symlog x axis; one line per (label, rows) series."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax1 = plt.subplots(figsize=(6, 3.8))
    ax2 = ax1.twinx()
    for i, (label, rows) in enumerate(series):
        rows = sorted(rows, key=lambda r: r["delta"])
        d = np.array([r["delta"] for r in rows])
        suffix = f" ({label})" if label else ""
        ax1.errorbar(d, [r["return_mean"] for r in rows], yerr=[r["return_se_over_seeds"] for r in rows], marker="o",
                     capsize=3, color="C0", ls=["-", "--", ":"][i % 3], label="return" + suffix)
        ax2.plot(d, [100 * r["saved_nfe"] for r in rows], marker="s", color="C1", ls=["-", "--", ":"][i % 3], label="saved NFE" + suffix)
    ax1.set_xscale("symlog", linthresh=1e-2)
    ax1.set_xlabel("uncertainty threshold delta")
    ax1.set_ylabel("normalized return", color="C0")
    ax2.set_ylabel("saved NFE (%)", color="C1")
    ax2.set_ylim(0, 100)
    if len(series) > 1:
        h1, l1 = ax1.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax1.legend(h1 + h2, l1 + l2, fontsize=6, loc="center right")
    ax1.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_files(paths: list[str], out: str, title: str) -> None:
    """One figure from several sweep_delta.json files (each its own series, labelled by file name)."""
    series = []
    for p in paths:
        with open(p) as f:
            data = json.load(f)
        if "rows" not in data:
            raise SystemExit(f"{p}: not a sweep_delta.json file (no 'rows')")
        series.append((os.path.splitext(os.path.basename(p))[0], data["rows"]))
    plot(series, out, title)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="hopper", choices=envs.names())
    ap.add_argument("--diffuser")
    ap.add_argument("--ensemble")
    ap.add_argument("--plot-from", nargs="+", metavar="JSON", help="no run: draw these sweep_delta.json files into one --out PNG")
    ap.add_argument("--deltas", type=float, nargs="+", default=[0.0, 0.001, 0.01, 0.05, 0.1, 0.25, 0.5, 0.99])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=10, help="episodes per (delta, seed)")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--out", default="out/sweep_delta")
    add_denoiser_flags(ap)
    add_target_return_flag(ap)
    add_distributed_flags(ap)
    args = ap.parse_args()
    if args.plot_from:
        plot_files(args.plot_from, args.out, f"{args.env}: return and saved NFE vs delta")
        return
    if not (args.diffuser and args.ensemble):
        ap.error("--diffuser and --ensemble are needed (unless --plot-from)")
    initialize_from_args(args)  # several hosts: before anything touches a device
    rows = sweep(args.env, load_models(args.diffuser, args.ensemble, args.env), args.deltas, args.seeds, args.episodes, args.steps,
                 target_return=args.target_return, **denoiser_options(args))
    if not is_main_process():
        return
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "sweep_delta.json"), "w") as f:
        json.dump({**run_meta(args=vars(args), model_sha256=model_sha256(diffuser=args.diffuser, ensemble=args.ensemble)), "rows": rows}, f, indent=1)
    plot([("", rows)], os.path.join(args.out, "sweep_delta.png"), f"{args.env}: return and saved NFE vs delta")
    print(f"{'delta':>8s} {'return':>14s} {'saved NFE':>9s}")
    for r in rows:
        print(f"{r['delta']:8.4g} {r['return_mean']:6.1f} ± {r['return_se_over_seeds']:5.1f} {r['saved_nfe']:9.1%}")


if __name__ == "__main__":
    main()
