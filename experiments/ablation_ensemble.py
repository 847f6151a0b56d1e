"""Ensemble-size ablation (the paper's M = 1..5 table): return and saved NFE per ensemble size.

Members of a deep ensemble are trained independently (different initialisations, same data),
so the M = m ensemble is the first m members of the trained M = 5 one.

Usage: python experiments/ablation_ensemble.py --env hopper --diffuser DD --ensemble E --delta 0.1 --episodes 50 --out DIR
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

import jax
import numpy as np

import jaxplan.envs as envs
from jaxplan.cli import add_denoiser_flags, denoiser_options
from jaxplan.planners.build import LoadedModels, load_models, planner_from_models
from jaxplan.provenance import run_meta


def first_members(models: LoadedModels, m: int) -> LoadedModels:
    """The ensemble made of the first m members."""
    total = models.ensemble_config.members
    if not 1 <= m <= total:
        raise ValueError(f"ensemble has {total} members; asked for {m}")
    cfg = dataclasses.replace(models.ensemble_config, members=m)
    params = models.params._replace(ensemble=jax.tree.map(lambda x: x[:m], models.params.ensemble))
    return LoadedModels(models.diffuser_config, cfg, params)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="hopper", choices=envs.names())
    ap.add_argument("--diffuser", required=True)
    ap.add_argument("--ensemble", required=True)
    ap.add_argument("--delta", type=float, required=True)
    ap.add_argument("--members", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--out", default="out/ablation_ensemble")
    add_denoiser_flags(ap)
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    models = load_models(args.diffuser, args.ensemble, args.env)
    env = envs.make(args.env)
    rows = []
    for m in args.members:
        policy, params = planner_from_models(first_members(models, m), "ensemble_action", delta=args.delta,
                                             **denoiser_options(args))
        res = envs.make_rollout(env, policy, args.steps)(jax.random.PRNGKey(0), args.episodes, params)
        score = envs.normalized_score(args.env, np.asarray(res.returns))
        ps = res.policy_state
        rows.append({
            "env": args.env, "members": m, "delta": args.delta, "episodes": args.episodes,
            "return_mean": float(score.mean()), "return_se": float(score.std(ddof=1) / np.sqrt(args.episodes)) if args.episodes > 1 else 0.0,
            "saved_nfe": float(1 - np.sum(np.asarray(ps.replans)) / max(int(np.sum(np.asarray(ps.steps))), 1)),
        })
        print(json.dumps(rows[-1]), flush=True)
    with open(os.path.join(args.out, "ablation_ensemble.json"), "w") as f:
        json.dump({**run_meta(args=vars(args)), "rows": rows}, f, indent=1)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.errorbar([r["members"] for r in rows], [r["return_mean"] for r in rows], yerr=[r["return_se"] for r in rows], marker="o", capsize=3)
    for r in rows:
        ax.annotate(f"{r['saved_nfe']:.0%}", (r["members"], r["return_mean"]), textcoords="offset points", xytext=(4, 6))
    ax.set_xlabel("ensemble members M (labels: saved NFE)")
    ax.set_ylabel("normalized return")
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "ablation_ensemble.png"), dpi=120)
    print(f"{'M':>2s} {'return':>14s} {'saved NFE':>9s}")
    for r in rows:
        print(f"{r['members']:2d} {r['return_mean']:6.1f} ± {r['return_se']:5.1f} {r['saved_nfe']:9.1%}")


if __name__ == "__main__":
    main()
