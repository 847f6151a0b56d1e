"""How good is a trained inverse-dynamics ensemble, and on what scale is its uncertainty?

  python experiments/ensemble_quality.py --dataset .data/hopper-medium.hdf5 --env hopper \\
      --ensemble jaxplan/assets/models/hopper-medium/ensemble_mse.msgpack runs/ens_nll/ensemble_nll.msgpack \\
      --out out/ensemble_quality

On the same held-out sample of dataset transitions (s_t, s_{t+1}) -> a_t, for every ensemble
given: the mean |a_hat - a| (and each member's own), the quantiles of its uncertainty u (the quantity Ensemble Action
compares with delta), and the same quantiles with s_{t+1} perturbed by Gaussian noise (a stand-in
for a diffuser's off-data plan: a good replanning signal rises there). Also the rank correlation
of u with the action error. A threshold for one ensemble means nothing for another: these
quantiles are what a delta grid should span. Writes ensemble_quality.json and .png, prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import numpy as np

import jaxplan.envs as envs
from jaxplan.cli import positive_int
from jaxplan.data import load_d4rl
from jaxplan.data.windows import transition_rows, transitions_at
from jaxplan.nets import make_ensemble, predict
from jaxplan.provenance import run_meta
from jaxplan.training import load_ensemble

QUANTILES = (0.1, 0.5, 0.9, 0.99)


def sample_rows(dataset, n: int, seed: int) -> np.ndarray:
    """Dataset rows t of n transitions (s_t, s_{t+1}, a_t) drawn without replacement, never an episode's last
    step unless the dataset stores next_observations (``jaxplan.data.windows.transition_rows``)."""
    rows = transition_rows(dataset)
    if rows.size == 0:
        raise SystemExit("the dataset has no transitions")
    return rows[np.random.default_rng(seed).choice(rows.size, size=min(n, rows.size), replace=False)]


def sample_pairs(dataset, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n transitions (s, s_next, a) drawn without replacement, never across an episode boundary (at ``sample_rows``)."""
    return transitions_at(dataset, sample_rows(dataset, n, seed))


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation (ties broken by order; no scipy needed for this)."""
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


def measure(path: str, s: np.ndarray, s_next: np.ndarray, a: np.ndarray, noise: float, seed: int) -> dict:
    """One ensemble's error and uncertainty figures on the given transitions."""
    config, params, normalizer = load_ensemble(path)
    cfg = config.ensemble_config
    if cfg.obs_dim != s.shape[-1] or cfg.action_dim != a.shape[-1]:
        raise SystemExit(f"{path}: ensemble is for obs {cfg.obs_dim} / action {cfg.action_dim}, "
                         f"the dataset has {s.shape[-1]} / {a.shape[-1]}")
    run = jax.jit(lambda p, x, y: predict(cfg, p, normalizer.normalize(x), normalizer.normalize(y)))
    # the clean pairs once more in the same program, with each member's action [M, N, A] (XLA computes the
    # members' shared forward pass once)
    with_members = jax.jit(lambda p, x, y: (*predict(cfg, p, normalizer.normalize(x), normalizer.normalize(y)),
                                            make_ensemble(cfg).apply(p, normalizer.normalize(x), normalizer.normalize(y))[0]))
    a_hat, u, mu = (np.asarray(v) for v in with_members(params, s, s_next))
    noisy = s_next + noise * np.random.default_rng(seed + 1).standard_normal(s_next.shape).astype(np.float32)
    _, u_noisy = (np.asarray(v) for v in run(params, s, noisy))
    err = np.abs(a_hat - a).mean(axis=-1)
    return {
        "ensemble": path, "head": cfg.head, "members": cfg.members, "uncertainty_kind": cfg.uncertainty,
        "action_error_mean": float(err.mean()),
        "member_action_errors": [float(e) for e in np.abs(mu - a).mean(axis=(1, 2))],
        "u_quantiles": {str(q): float(np.quantile(u, q)) for q in QUANTILES},
        "u_noisy_quantiles": {str(q): float(np.quantile(u_noisy, q)) for q in QUANTILES},
        "noisy_over_clean_median": float(np.median(u_noisy) / max(np.median(u), 1e-30)),
        "spearman_u_error": spearman(u, err),
        "_u": u, "_u_noisy": u_noisy,
    }


def plot(rows: list[dict], noise: float, path: str) -> None:
    """Histograms of log10 u, clean and perturbed, one panel per ensemble."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(rows), figsize=(5 * len(rows), 3.6), squeeze=False)
    for ax, r in zip(axes[0], rows):
        lo = np.log10(np.maximum(np.concatenate([r["_u"], r["_u_noisy"]]), 1e-12))
        bins = np.linspace(lo.min(), lo.max(), 60)
        ax.hist(np.log10(np.maximum(r["_u"], 1e-12)), bins=bins, alpha=0.6, label="dataset s_{t+1}")
        ax.hist(np.log10(np.maximum(r["_u_noisy"], 1e-12)), bins=bins, alpha=0.6, label=f"s_{{t+1}} + N(0, {noise}^2)")
        ax.set_xlabel("log10 uncertainty u")
        ax.set_title(f"{r['head'].upper()} ensemble, M = {r['members']}: |err| {r['action_error_mean']:.3f}", fontsize=9)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("transitions")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    """Measures each --ensemble on one sample of --dataset's transitions."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="D4RL-format .hdf5 file")
    p.add_argument("--env", default=None, choices=envs.names(), help="check the dataset's sizes against this env")
    p.add_argument("--ensemble", nargs="+", required=True, help="exported ensembles (or training workdirs)")
    p.add_argument("--transitions", type=positive_int, default=5000)
    p.add_argument("--noise", type=float, default=0.05, help="std of the Gaussian added to s_{t+1} (raw units)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/ensemble_quality")
    args = p.parse_args(argv)
    if not args.noise > 0:
        p.error(f"argument --noise: must be > 0, got {args.noise}")
    env = envs.make(args.env) if args.env else None
    dataset = load_d4rl(args.dataset, obs_dim=env and env.observation_size, action_dim=env and env.action_size)
    s, s_next, a = sample_pairs(dataset, args.transitions, args.seed)
    rows = [measure(path, s, s_next, a, args.noise, args.seed) for path in args.ensemble]
    os.makedirs(args.out, exist_ok=True)
    plot(rows, args.noise, os.path.join(args.out, "ensemble_quality.png"))
    public = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
    meta = run_meta(seed=args.seed, dataset=args.dataset, transitions=int(s.shape[0]), noise=args.noise)
    with open(os.path.join(args.out, "ensemble_quality.json"), "w") as f:
        json.dump({"meta": meta, "rows": public}, f, indent=1)
    print(f"{s.shape[0]} transitions of {args.dataset}; noise {args.noise} on s_(t+1)")
    print("| ensemble | head | mean abs error | u median | u p90 | u p99 | noisy u median | noisy/clean | spearman(u, err) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in public:
        q, qn = r["u_quantiles"], r["u_noisy_quantiles"]
        print(f"| {r['ensemble']} | {r['head']} | {r['action_error_mean']:.4f} | {q['0.5']:.3g} | {q['0.9']:.3g} | "
              f"{q['0.99']:.3g} | {qn['0.5']:.3g} | {r['noisy_over_clean_median']:.1f} | {r['spearman_u_error']:.2f} |")
    for r in public:
        print(f"{r['ensemble']}: each member's mean abs error, member 0 first: "
              + ", ".join(f"{e:.4f}" for e in r["member_action_errors"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
