"""Ensemble-size ablation (the paper's M = 1..5 table): return and saved NFE per ensemble size.

Members of a deep ensemble are trained independently (different initialisations, same data),
so the M = m ensemble is the first m members of the trained M = 5 one; `--skip K` takes members
K..K+m-1 instead. Which members a subset holds can move the return as much as how many (session 51),
so `--subsets K` averages each M over K subsets of its size (all of them where there are fewer).
Every subset of every M runs in ONE batched rollout on the same episodes: each row acts and decides
with its own sub-ensemble through a member mask (`PlannerParams.members`), so the whole table is one
compile and one batch, as `evaluate_grid.py`'s thresholds are.

Usage: python experiments/ablation_ensemble.py --env hopper --diffuser DD --ensemble E --delta 0.1 --episodes 50 --out DIR
Several runs in one figure: python experiments/ablation_ensemble.py --plot-from A.json B.json --out fig.png
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

import jaxplan.envs as envs
from jaxplan.cli import add_denoiser_flags, add_target_return_flag, denoiser_options, run_with_bar
from jaxplan.planners.build import LoadedModels, load_models, planner_from_models
from jaxplan.provenance import model_sha256, run_meta


def pick_members(models: LoadedModels, ids: Sequence[int]) -> LoadedModels:
    """The ensemble made of the trained one's members `ids` (distinct, in range)."""
    total = models.ensemble_config.members
    ids = [int(i) for i in ids]
    if not ids or len(set(ids)) != len(ids) or min(ids) < 0 or max(ids) >= total:
        raise ValueError(f"ensemble has {total} members (0..{total - 1}); asked for members {ids}")
    cfg = dataclasses.replace(models.ensemble_config, members=len(ids))
    take = np.asarray(ids)
    params = models.params._replace(ensemble=jax.tree.map(lambda x: x[take], models.params.ensemble))
    return LoadedModels(models.diffuser_config, cfg, params)


def member_subsets(total: int, m: int, k: int, seed: int = 0) -> list[tuple[int, ...]]:
    """k distinct m-member subsets of range(total): all of them if there are at most k, else the first m
    members and k - 1 others drawn without replacement (seeded per m)."""
    if not 1 <= m <= total or k < 1:
        raise ValueError(f"ensemble has {total} members; asked for {k} subsets of {m}")
    combos = list(itertools.combinations(range(total), m))
    if k >= len(combos):
        return combos
    first, others = combos[0], combos[1:]
    drawn = np.random.default_rng([seed, m]).choice(len(others), size=k - 1, replace=False)
    return [first] + [others[i] for i in sorted(drawn)]


def summarize(m: int, runs: list[dict], returns: list[np.ndarray]) -> dict:
    """One M's row over its subsets: return mean over every episode; SE over the subsets' means when
    there are several (how much the choice of members moves it), else over the episodes."""
    means = np.array([r.mean() for r in returns])
    every = np.concatenate(returns)
    se = means.std(ddof=1) / np.sqrt(len(means)) if len(means) > 1 else (every.std(ddof=1) / np.sqrt(every.size) if every.size > 1 else 0.0)
    replans, steps = sum(r["replans"] for r in runs), sum(r["steps"] for r in runs)
    return {"members": m, "subsets": len(runs), "return_mean": float(every.mean()), "return_se": float(se),
            "saved_nfe": float(1 - replans / max(steps, 1))}


def series_label(rows: list[dict]) -> str:
    """A run's legend entry: its delta, the first member when it skipped some, the subsets when it averaged."""
    r, k = rows[0], max(x.get("subsets", 1) for x in rows)
    return (f"delta {r['delta']:g}" + (f", members from {r['first_member']}" if r.get("first_member") else "")
            + (f", up to {k} subsets per M" if k > 1 else ""))


def plot(series: list[list[dict]], path: str, title: str) -> None:
    """Return against M, one line per run's rows (labelled by delta), each point labelled with its saved NFE."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ms = set()
    for rows in series:
        rows = sorted(rows, key=lambda r: r["members"])
        x = [r["members"] for r in rows]
        ms.update(x)
        ax.errorbar(x, [r["return_mean"] for r in rows], yerr=[r["return_se"] for r in rows], marker="o", capsize=3,
                    ls="-" if len(rows) > 1 else "none", label=series_label(rows))
        for r in rows:
            ax.annotate(f"{r['saved_nfe']:.0%}", (r["members"], r["return_mean"]), textcoords="offset points", xytext=(4, 6), fontsize=7)
    ax.set_xticks(sorted(ms))
    ax.set_xlabel("ensemble members M (labels: saved NFE)")
    ax.set_ylabel("normalized return (mean +- SE)")
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def read_rows(paths: list[str]) -> list[list[dict]]:
    """The rows of several ablation_ensemble.json files, one list per file."""
    out = []
    for p in paths:
        with open(p) as f:
            data = json.load(f)
        if not data.get("rows") or "members" not in data["rows"][0]:
            raise ValueError(f"{p}: not an ablation_ensemble.json file (no rows with 'members')")
        out.append(data["rows"])
    return out


def member_masks(total: int, subsets: Sequence[Sequence[int]]) -> np.ndarray:
    """0/1 member masks [S, total], one row per subset of member ids."""
    masks = np.zeros((len(subsets), total), np.float32)
    for k, ids in enumerate(subsets):
        masks[k, list(ids)] = 1.0
    return masks


def run_subsets(env, policy, params, masks: np.ndarray, episodes: int, steps: int, seed: int = 0,
                chunk_steps: int | None = None, progress: bool = False) -> dict[str, np.ndarray]:
    """The same `episodes` episodes under every member mask of `masks` [S, M], one batch (subset-major; each row
    acts and decides with its own sub-ensemble, `PlannerParams.members`): raw returns, replans and steps [S, episodes]."""
    masks = np.asarray(masks, np.float32)
    if masks.ndim != 2 or masks.shape[0] < 1 or np.any((masks != 0).sum(axis=1) < 1):
        raise ValueError(f"masks must be [subsets, members] with at least one member per row, got shape {masks.shape}")
    s = masks.shape[0]
    run = envs.make_rollout(env, policy, steps, chunk_steps=chunk_steps)
    p = params._replace(members=jnp.repeat(jnp.asarray(masks), episodes, axis=0))
    res = run_with_bar(lambda progress: run(jax.random.PRNGKey(seed), s * episodes, p, repeats=s, progress=progress),
                       (), steps, "rollout", progress, log_lines=True)
    ps = res.policy_state
    return {k: np.asarray(v).reshape(s, episodes) for k, v in
            (("returns", res.returns), ("replans", ps.replans), ("steps", ps.steps))}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="hopper", choices=envs.names())
    ap.add_argument("--diffuser")
    ap.add_argument("--ensemble")
    ap.add_argument("--delta", type=float)
    ap.add_argument("--plot-from", nargs="+", metavar="JSON", help="no run: draw these ablation_ensemble.json files into one --out PNG")
    ap.add_argument("--members", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--skip", type=int, default=0,
                    help="leave out the first SKIP members: M = m takes members SKIP..SKIP+m-1 (which members, not how many)")
    ap.add_argument("--subsets", type=int, default=1,
                    help="member subsets per M (all of them if there are fewer; default 1: the first M): "
                         "M's row averages over them, its SE over their means")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--out", default="out/ablation_ensemble", help="a folder (a PNG file with --plot-from)")
    ap.add_argument("--chunk-steps", type=int, default=100, help="env steps per jitted piece (the progress bar's resolution)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar: one plain line per piece instead")
    add_denoiser_flags(ap)
    add_target_return_flag(ap)
    ap.add_argument("--title", help="the figure's title (default: env, episodes)")
    args = ap.parse_args(argv)
    if args.plot_from:
        try:
            series = read_rows(args.plot_from)
        except (OSError, ValueError) as e:
            ap.error(str(e))
        r = series[0][0]
        plot(series, args.out, args.title or f"{r['env']}: ensemble size, {r['episodes']} episodes per point")
        print(f"drew {len(series)} runs into {args.out}")
        return
    if args.diffuser is None or args.ensemble is None or args.delta is None:
        ap.error("--diffuser, --ensemble and --delta are needed (unless --plot-from)")
    os.makedirs(args.out, exist_ok=True)
    models = load_models(args.diffuser, args.ensemble, args.env)
    total = models.ensemble_config.members
    try:
        if args.subsets < 1 or (args.subsets > 1 and args.skip):
            raise ValueError(f"--subsets {args.subsets}: must be >= 1, and 1 with --skip")
        plan = {m: ([tuple(range(args.skip, args.skip + m))] if args.subsets == 1 else member_subsets(total, m, args.subsets))
                for m in args.members}
        for ids in (ids for subsets in plan.values() for ids in subsets):  # every subset checked before the first rollout
            pick_members(models, ids)
    except ValueError as e:
        ap.error(str(e))
    subsets = [(m, ids) for m in args.members for ids in plan[m]]
    print(f"{len(subsets)} member subsets x {args.episodes} episodes, {args.steps} steps, in one batch", flush=True)
    policy, params = planner_from_models(models, "ensemble_action", delta=args.delta, target_return=args.target_return,
                                          **denoiser_options(args))
    masks = member_masks(total, [ids for _, ids in subsets])
    res = run_subsets(envs.make(args.env), policy, params, masks, args.episodes, args.steps,
                      chunk_steps=args.chunk_steps, progress=not args.no_progress)
    res["score"] = np.asarray(envs.normalized_score(args.env, res["returns"]))
    rows, subset_rows = [], []
    for m in args.members:
        runs, returns = [], []
        for k, (mk, ids) in enumerate(subsets):
            if mk != m:
                continue
            run = {"members": m, "member_ids": list(ids), "return_mean": float(res["score"][k].mean()),
                   "replans": int(res["replans"][k].sum()), "steps": int(res["steps"][k].sum())}
            subset_rows.append(run)
            runs.append(run)
            returns.append(res["score"][k])
            if len(plan[m]) > 1:
                print(json.dumps(run), flush=True)
        rows.append({"env": args.env, "first_member": args.skip, "delta": args.delta, "episodes": args.episodes,
                     **summarize(m, runs, returns)})
        print(json.dumps(rows[-1]), flush=True)
    with open(os.path.join(args.out, "ablation_ensemble.json"), "w") as f:
        json.dump({**run_meta(args=vars(args), model_sha256=model_sha256(diffuser=args.diffuser, ensemble=args.ensemble)), "rows": rows, "subset_rows": subset_rows}, f, indent=1)
    plot([rows], os.path.join(args.out, "ablation_ensemble.png"),
         args.title or f"{args.env}, {args.episodes} episodes per M")
    print(f"{'M':>2s} {'return':>14s} {'saved NFE':>9s} {'subsets':>7s}")
    for r in rows:
        print(f"{r['members']:2d} {r['return_mean']:6.1f} ± {r['return_se']:5.1f} {r['saved_nfe']:9.1%} {r['subsets']:7d}")


if __name__ == "__main__":
    main()
