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
(evaluate_grid.py's evaluate.json files too: their reported episodes, Static as a level line; --paper adds the
paper's hopper medium-expert points)
"""

from __future__ import annotations

import argparse
import json
import os
import textwrap
import time
from typing import Optional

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


# The paper's threshold sweep on hopper medium-expert (METHOD.md section 5): normalized return about 109 at
# delta 0 and 57 at 0.99; saved NFE 19.6% at 0.01, 98.0% at 0.1, 98.5% at 0.25.
PAPER_SWEEP = {"return": ((0.0, 109.0), (0.99, 57.0)), "saved_nfe": ((0.01, 0.196), (0.1, 0.980), (0.25, 0.985))}


def plot(series: list[tuple[str, list[dict]]], path: str, title: str, statics: Optional[dict[str, float]] = None,
         paper: bool = False) -> None:
    """Return and saved NFE against delta on a symlog x axis; one line per (label, rows) series.

    ``statics`` maps a series label to its Static return (a dotted level line); ``paper`` adds the
    paper's hopper medium-expert sweep points (``PAPER_SWEEP``) in grey.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    legend = len(series) > 1 or bool(statics) or paper
    fig, ax1 = plt.subplots(figsize=(6.4, 5.2 if legend else 3.8))
    ax2 = ax1.twinx()
    positive = [r["delta"] for _, rows in series for r in rows if r["delta"] > 0]
    for i, (label, rows) in enumerate(series):
        rows = sorted(rows, key=lambda r: r["delta"])
        d = np.array([r["delta"] for r in rows])
        suffix = f" ({label})" if label else ""
        ls = ["-", "--", ":"][i % 3]
        ax1.errorbar(d, [r["return_mean"] for r in rows], yerr=[r.get("return_se_over_seeds", r.get("return_se", 0.0)) for r in rows],
                     marker="o", capsize=3, color="C0", ls=ls, label="return" + suffix)
        ax2.plot(d, [100 * r["saved_nfe"] for r in rows], marker="s", color="C1", ls=ls, label="saved NFE" + suffix)
        if statics and label in statics:
            ax1.axhline(statics[label], color="C2", ls=ls, lw=1, label="Static's return" + suffix)
    if paper:
        ax1.plot(*zip(*PAPER_SWEEP["return"]), "D", color="0.45", ms=6, label="paper: return")
        ax2.plot([x for x, _ in PAPER_SWEEP["saved_nfe"]], [100 * y for _, y in PAPER_SWEEP["saved_nfe"]], "x", color="0.45",
                 ms=7, mew=2, label="paper: saved NFE")
    ax1.set_xscale("symlog", linthresh=min([1e-2, *positive]))
    ax1.set_xlabel("uncertainty threshold delta")
    ax1.set_ylabel("normalized return", color="C0")
    ax2.set_ylabel("saved NFE (%)", color="C1")
    ax2.set_ylim(0, 100)
    if legend:  # below the axes, where it hides no point
        h1, l1 = ax1.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax1.legend(h1 + h2, l1 + l2, fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.16))
    ax1.set_title(textwrap.fill(title, 80), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def read_series(path: str) -> tuple[str, list[dict], Optional[float]]:
    """(label, rows, Static's return or None) from a sweep_delta.json or an evaluate_grid.py evaluate.json file.

    A grid file gives its reported episodes' points, DD as delta 0, and its Static row separately.
    """
    with open(path) as f:
        data = json.load(f)
    if "grid" in data:
        points = [g for g in data["grid"] if g.get("delta") is not None and "reported" in g]
        if not points:
            raise SystemExit(f"{path}: an evaluate_grid file without reported grid points")
        rows = [{"delta": float(g["delta"]), **{k: g["reported"][k] for k in ("return_mean", "return_se", "saved_nfe")}}
                for g in points]
        static = [g["reported"]["return_mean"] for g in data["grid"] if g.get("delta") is None and "reported" in g]
        head = data.get("meta", {}).get("ensemble_head") or os.path.basename(os.path.dirname(path))
        n = points[0]["reported"].get("episodes")
        label = f"{head.upper()} head" + (f", {n} episodes" if n else "")
        return label, rows, (static[0] if static else None)
    if "rows" in data and all("saved_nfe" in r and "delta" in r for r in data["rows"]):
        return os.path.splitext(os.path.basename(path))[0], data["rows"], None
    raise SystemExit(f"{path}: neither a sweep_delta.json file ('rows' with delta and saved_nfe) nor an evaluate_grid file ('grid')")


def plot_files(paths: list[str], out: str, title: str, paper: bool = False) -> None:
    """One figure from several sweep_delta.json or evaluate_grid.py files, each its own series."""
    read = [read_series(p) for p in paths]
    statics = {label: static for label, _, static in read if static is not None}
    plot([(label, rows) for label, rows, _ in read], out, title, statics, paper)
    print(f"drew {len(read)} series into {out}")


def main(argv: Optional[list[str]] = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="hopper", choices=envs.names())
    ap.add_argument("--diffuser")
    ap.add_argument("--ensemble")
    ap.add_argument("--plot-from", nargs="+", metavar="JSON",
                    help="no run: draw these sweep_delta.json or evaluate_grid.py evaluate.json files into one --out PNG")
    ap.add_argument("--paper", action="store_true", help="with --plot-from: add the paper's hopper medium-expert sweep points")
    ap.add_argument("--title", help="with --plot-from: the figure's title")
    ap.add_argument("--deltas", type=float, nargs="+", default=[0.0, 0.001, 0.01, 0.05, 0.1, 0.25, 0.5, 0.99])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=10, help="episodes per (delta, seed)")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--out", default="out/sweep_delta")
    add_denoiser_flags(ap)
    add_target_return_flag(ap)
    add_distributed_flags(ap)
    args = ap.parse_args(argv)
    if args.plot_from:
        plot_files(args.plot_from, args.out, args.title or f"{args.env}: return and saved NFE vs delta", args.paper)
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
