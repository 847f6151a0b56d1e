"""Table I's rows for one dataset and one ensemble from ONE batched rollout, delta chosen on validation episodes.

  python experiments/evaluate_grid.py --env hopper --dataset-name medium-expert \\
      --diffuser jaxplan/assets/models/hopper-medium-expert/diffuser_dim32.msgpack \\
      --ensemble jaxplan/assets/models/hopper-medium-expert/ensemble_nll.msgpack \\
      --grid 0.01 0.02 0.05 0.1 0.2 0.5 --validation-episodes 30 --episodes 50 --out DIR

DD is Ensemble Action at delta = 0 and Static at delta = inf (both exactly: tests/test_planners.py),
so one batch holds every method: (0, the grid, inf) x (V validation + R reported episodes), the
same episodes under every threshold (`make_rollout`'s repeats). The validation episodes and the
reported ones are disjoint (their own initial states and keys). On the validation episodes only:
EA's delta is the largest grid value whose mean return is within --tolerance of DD's (evaluate.py's
'select' rule), ea_calibrated's the smallest grid value whose saved NFE reaches --target-saved.
The rows (dd, static, ea_<head>, ea_calibrated) come from the reported episodes, in evaluate.py's
evaluate.json schema (so make_table1.py merges them), with the whole grid beside them, a plot,
and a printed table. One compiled program instead of evaluate.py's one per method and per validation run;
the price is that the wall-clock is the whole grid's, not a method's (timing.py times methods).
--target-returns T1 T2 ... puts every (return condition, threshold) pair in the same batch, on the same
episodes (each episode carries its own condition): one folder per target (OUT/target<T>/, each the
one-target schema), and with the paper's 0.9 among them the target chosen with delta on validation
(`choose_target_return.py`, into OUT), a departure from the paper's fixed 0.9.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import time

import jax
import numpy as np

import jaxplan.envs as envs
from jaxplan.cli import add_denoiser_flags, add_target_return_flag, denoiser_options, positive_int, run_with_bar
from jaxplan.planners.build import load_models, planner_from_models
from jaxplan.planners.calibration import grid_rollout, pick_delta_by_return
from jaxplan.provenance import model_sha256, run_meta


def run_grid(env_name: str, models, deltas: np.ndarray, episodes: int, steps: int, seed: int,
             chunk_steps: int | None = None, progress: bool = False,
             chunk_fractions: tuple[float, ...] | None = None, target_returns: list[float] | None = None,
             **denoiser) -> dict | list[dict]:
    """Every delta on the same `episodes` episodes, one batch: normalized returns, replans, steps, each [G, episodes]
    (with `target_returns`, every (target, delta) pair, still one batch: one such dict per target, in their order).

    `denoiser`: `conv_impl` / `sample_dtype` / `target_return` for `planner_from_models`."""
    policy, params = planner_from_models(models, "ensemble_action", chunk_fractions=chunk_fractions, **denoiser)
    run = functools.partial(grid_rollout, envs.make(env_name), policy, params, deltas, episodes, steps, seed,
                            chunk_steps=chunk_steps, target_returns=None if target_returns is None else np.asarray(target_returns))
    res = run_with_bar(run, (), steps, "rollout", progress, log_lines=True)
    shape = (len(deltas), episodes) if target_returns is None else (len(target_returns), len(deltas), episodes)
    ps = res.policy_state
    per_episode = {
        "score": np.asarray(envs.normalized_score(env_name, np.asarray(res.returns))).reshape(shape),
        "replans": np.asarray(ps.replans).reshape(shape),
        "steps": np.asarray(ps.steps).reshape(shape),
    }
    totals = {"denoiser_rows": int(ps.sampler_rows), "sampler_calls": int(ps.sampler_calls)}  # the whole batch's
    if target_returns is None:
        return {**per_episode, **totals}
    return [{**{key: a[k] for key, a in per_episode.items()}, **totals} for k in range(len(target_returns))]


def summarize(out: dict[str, np.ndarray], i: int, cols: slice) -> dict:
    """Mean, standard error and saved NFE of grid row i over the episode columns `cols`."""
    s = out["score"][i, cols]
    n = s.size
    return {
        "return_mean": float(s.mean()), "return_se": float(s.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0,
        "saved_nfe": float(1 - out["replans"][i, cols].sum() / max(int(out["steps"][i, cols].sum()), 1)),
        "episodes": int(n), "env_steps": int(out["steps"][i, cols].sum()),
        "mean_episode_length": float(out["steps"][i, cols].mean()),
    }


def choose(deltas: np.ndarray, val: list[dict], tolerance: float, target_saved: float) -> tuple[int, int]:
    """Grid indices of EA's delta (by validation return) and ea_calibrated's (first to reach the saved target)."""
    grid = np.arange(1, len(deltas) - 1)  # the thresholds between DD (0) and Static (inf)
    ret = np.array([val[i]["return_mean"] for i in grid])
    ea = int(grid[np.flatnonzero(deltas[grid] == pick_delta_by_return(deltas[grid], ret, val[0]["return_mean"], tolerance))[0]])
    saved = np.array([val[i]["saved_nfe"] for i in grid])
    hit = np.flatnonzero(saved >= target_saved)
    cal = int(grid[hit[0]] if hit.size else grid[-1])
    return ea, cal


def calibration_rule(val_row: dict, target_saved: float) -> dict:
    """ea_calibrated's selection record: the rule, and whether its validation saved NFE reached the target."""
    if val_row["saved_nfe"] >= target_saved:
        return {"rule": f"smallest grid delta with validation saved NFE >= {target_saved}", "target_reached": True}
    return {"rule": f"no grid delta reached validation saved NFE >= {target_saved}: the largest grid delta",
            "target_reached": False}


def plot(deltas: np.ndarray, val: list[dict], rep: list[dict], chosen: dict, path: str, title: str) -> None:
    """Return and saved NFE against delta, validation and reported episodes; Static drawn at the right edge."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(len(deltas))
    labels = ["0 (DD)"] + [f"{d:g}" for d in deltas[1:-1]] + ["inf (Static)"]
    fig, ax1 = plt.subplots(figsize=(7, 3.8))
    ax2 = ax1.twinx()
    for rows, ls, name in ((val, "--", "validation"), (rep, "-", "reported")):
        ax1.errorbar(x, [r["return_mean"] for r in rows], yerr=[r["return_se"] for r in rows], marker="o", capsize=3,
                     color="C0", ls=ls, label=f"return ({name})")
        ax2.plot(x, [100 * r["saved_nfe"] for r in rows], marker="s", color="C1", ls=ls, label=f"saved NFE ({name})")
    for name, i in chosen.items():
        ax1.axvline(i, color="gray", lw=0.8, ls=":")
        ax1.annotate(name, (i, ax1.get_ylim()[1]), fontsize=7, ha="center", va="bottom")
    ax1.set_xticks(x, labels, fontsize=7)
    ax1.set_xlabel("uncertainty threshold delta")
    ax1.set_ylabel("normalized return", color="C0")
    ax2.set_ylabel("saved NFE (%)", color="C1")
    ax2.set_ylim(0, 100)
    h1, l1 = ax1.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax1.legend(h1 + h2, l1 + l2, fontsize=6, loc="center left")
    ax1.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_grid(out: dict, deltas: np.ndarray, args: argparse.Namespace, head: str, wall: float, batch: int,
               folder: str, target: float, shas: dict, **extra) -> None:
    """One target's rows (validation choice, reported figures), whole grid, meta and plot into `folder`; prints its table."""
    v, r = args.validation_episodes, args.episodes
    val = [summarize(out, i, slice(0, v)) for i in range(len(deltas))]
    rep = [summarize(out, i, slice(v, v + r)) for i in range(len(deltas))]
    ea, cal = choose(deltas, val, args.tolerance, args.target_saved)
    picks = {"dd": 0, "static": len(deltas) - 1, f"ea_{head}": ea, "ea_calibrated": cal}
    common = {"env": args.env, "dataset": args.dataset_name, "seed": args.seed, "validation_episodes": v,
              "wall_seconds_whole_grid_incl_compile": wall}
    calibration = {"ea_calibrated": calibration_rule(val[cal], args.target_saved),
                   f"ea_{head}": {"rule": f"largest grid delta with validation return within {args.tolerance} of DD's"}}
    rows = []
    for method, i in picks.items():
        rows.append({**common, "method": method, "delta": None if method == "static" else float(deltas[i]), **rep[i],
                     "validation": val[i], "calibration": calibration.get(method)})
    grid_rows = [{"delta": None if not np.isfinite(d) else float(d), "validation": val[i], "reported": rep[i]}
                 for i, d in enumerate(deltas)]
    os.makedirs(folder, exist_ok=True)
    meta = run_meta(args={**vars(args), "target_return": target}, model_sha256=shas,
                    ensemble_head=head, denoiser_rows=out["denoiser_rows"], sampler_calls=out["sampler_calls"], batch=batch, **extra)
    meta["args"][f"ensemble_{head}"] = args.ensemble  # make_table1.py reads the ensemble's manifest from here
    with open(os.path.join(folder, "evaluate.json"), "w") as f:
        json.dump({"meta": meta, "rows": rows, "grid": grid_rows}, f, indent=1)
    title = f"{args.env} {args.dataset_name} ({head.upper()} ensemble, target return {target:g}): {v} validation + {r} reported episodes"
    plot(deltas, val, rep, {k: i for k, i in picks.items() if k not in ("dd", "static")}, os.path.join(folder, "grid.png"), title)
    print(f"target return {target:g}:")
    print("| method | delta | return (reported) | saved NFE | validation return | validation saved |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        d = "inf" if row["delta"] is None else f"{row['delta']:g}"
        print(f"| {row['method']} | {d} | {row['return_mean']:.1f} +- {row['return_se']:.1f} | {row['saved_nfe']:.1%} | "
              f"{row['validation']['return_mean']:.1f} | {row['validation']['saved_nfe']:.1%} |")


def main(argv=None) -> int:
    """Runs the grid, chooses on validation, writes evaluate.json / grid.png and prints the rows."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="hopper", choices=envs.names())
    ap.add_argument("--dataset-name", default="", help="label of the training dataset, for the results")
    ap.add_argument("--diffuser", required=True)
    ap.add_argument("--ensemble", required=True, help="MSE or NLL ensemble (its head names the EA row)")
    ap.add_argument("--grid", type=float, nargs="+", required=True, help="EA thresholds (> 0) to choose from")
    ap.add_argument("--validation-episodes", type=positive_int, default=30,
                    help="episodes delta is chosen on (default 30, fixed in session 70 before the next grids: 10 misjudged the knee on hopper medium-expert in session 69); the reported episodes follow them")
    ap.add_argument("--episodes", type=positive_int, default=50, help="reported episodes")
    ap.add_argument("--steps", type=positive_int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tolerance", type=float, default=5.0, help="normalized points below DD's validation return EA may fall")
    ap.add_argument("--target-saved", type=float, default=0.9, help="ea_calibrated's saved-NFE target (on validation)")
    ap.add_argument("--chunk-steps", type=positive_int, default=100,
                    help="env steps per jitted piece: the progress bar's resolution; the rollout stops once every episode ended")
    ap.add_argument("--chunk-fractions", type=float, nargs="+", default=None,
                    help="sub-batch sizes of the sampler as fractions of the batch, one compiled sampler each "
                         "(default: the planner's 1/16 1/8 1/4 1/2 1); fewer sizes compile faster, more pad fewer rows")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar (logs)")
    ap.add_argument("--out", default="out/evaluate_grid")
    add_denoiser_flags(ap)
    add_target_return_flag(ap)
    ap.add_argument("--target-returns", type=float, nargs="+", default=None,
                    help="several return conditions in the same batch (every target x every delta, the same episodes): "
                         "one result folder each (OUT/target<T>/), and, with 0.9 among them, the target chosen with delta "
                         "on validation (choose_target_return.py's rule, into OUT); --target-return is then ignored")
    args = ap.parse_args(argv)
    grid = np.unique(np.asarray(args.grid, np.float64))
    if (grid <= 0).any() or not np.isfinite(grid).all():
        ap.error(f"argument --grid: thresholds must be finite and > 0, got {args.grid}")
    if not 0 <= args.target_saved <= 1:
        ap.error(f"argument --target-saved: must be in [0, 1], got {args.target_saved}")
    if args.chunk_fractions and not all(0 < f <= 1 for f in args.chunk_fractions):
        ap.error(f"argument --chunk-fractions: fractions must be in (0, 1], got {args.chunk_fractions}")
    targets = None
    if args.target_returns:
        targets = sorted(set(args.target_returns), reverse=True)
        if len(targets) != len(args.target_returns):
            ap.error(f"argument --target-returns: each target once, got {args.target_returns}")
    models = load_models(args.diffuser, args.ensemble, args.env)
    head = models.ensemble_config.ensemble_config.head
    deltas = np.concatenate([[0.0], grid, [np.inf]])
    v, r = args.validation_episodes, args.episodes
    what = f"{len(deltas)} thresholds" + (f" x {len(targets)} target returns" if targets else "")
    print(f"{args.env} {args.dataset_name}: {what} x ({v} validation + {r} reported) episodes, "
          f"{args.steps} steps, as one batch in jitted pieces of {args.chunk_steps} steps (the first compiles)", flush=True)
    t0 = time.perf_counter()
    out = run_grid(args.env, models, deltas, v + r, args.steps, args.seed, args.chunk_steps, not args.no_progress,
                   tuple(args.chunk_fractions) if args.chunk_fractions else None, target_returns=targets,
                   target_return=args.target_return, **denoiser_options(args))
    wall = time.perf_counter() - t0
    batch = int(len(deltas) * (v + r) * (len(targets) if targets else 1))
    print(f"{what} x {v + r} episodes in one batch: {wall:.0f} s incl. compile")
    shas = model_sha256(diffuser=args.diffuser, ensemble=args.ensemble)  # once, whatever the number of targets
    if targets is None:
        write_grid(out, deltas, args, head, wall, batch, args.out, args.target_return, shas)
        return 0
    files = []
    for target, part in zip(targets, out):
        folder = os.path.join(args.out, f"target{target:g}")
        write_grid(part, deltas, args, head, wall, batch, folder, target, shas, target_returns=targets)
        files.append(os.path.join(folder, "evaluate.json"))
    if 0.9 in targets:  # the paper's target is the reference: choose the target with delta on validation
        import choose_target_return

        choose_target_return.main(files + ["--tolerance", str(args.tolerance), "--out", args.out])
    else:
        print("no target 0.9 (the paper's) among --target-returns: the target is not chosen (choose_target_return.py needs a reference)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
