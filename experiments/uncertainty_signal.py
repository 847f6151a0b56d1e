"""Does the ensemble's uncertainty flag a stale plan? Ensemble Action's premise, tested open loop.

  python experiments/uncertainty_signal.py --env hopper --dataset .data/hopper-medium-expert.hdf5 \\
      --diffuser jaxplan/assets/models/hopper-medium-expert/diffuser_dim32.msgpack \\
      --ensemble jaxplan/assets/models/hopper-medium-expert/ensemble_nll.msgpack --out out/uncertainty_signal

From dataset states (the simulator put at each one's infos/qpos and infos/qvel), the diffuser plans
once, as plan_quality.py does (same rows, same keys), and the plan is then executed open loop for
--steps steps, as Static would: at step k the ensemble turns (s_k, plan[k+1]) into the action and
the uncertainty u_k that Ensemble Action compares with delta. Beside u_k stands the step's miss, how
far the simulator's s_{k+1} lands from plan[k+1] (mean |.| over dimensions, in the sampled
transitions' stds). If u is the signal EA needs, steps with a high u should be the steps that miss.
Reported over every step of every episode still alive: Spearman's rank correlation of u with the
miss and with k, the mean miss in each fifth of u, the per-step means of u and the miss, the
fraction alive, and for each --deltas threshold the fraction of steps over it and the mean miss
of the steps at or under it (those EA would keep executing; compare the first step's miss, a fresh
plan's, which DD executes every step). --uncertainty std measures the reference code's u (the mean
over action dims of the members' standard deviation) instead of the paper's variance. Writes
uncertainty_signal.json and .png.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

import jaxplan.envs as envs
from jaxplan.cli import add_target_return_flag, positive_int
from jaxplan.data import load_d4rl
from jaxplan.data.windows import transitions_at
from jaxplan.nets import predict
from jaxplan.nets.ensemble import UNCERTAINTIES
from jaxplan.planners.build import LoadedModels, load_models, sampler_from_models
from jaxplan.provenance import model_sha256, run_meta

from ensemble_quality import sample_rows


def rank_correlation(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation of two 1-D arrays (ties get their mean rank); nan if either is constant."""
    from scipy.stats import spearmanr

    if x.size < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(spearmanr(x, y).statistic)


def open_loop(models: LoadedModels, env, qpos: np.ndarray, qvel: np.ndarray, s: np.ndarray, target_return: float,
              seed: int, steps: int, uncertainty: str | None = None) -> dict[str, np.ndarray]:
    """Plan once from each state and execute the plan for `steps` steps: per step k, [steps, N] arrays of
    u_k, the live mask (not terminated before k) and the states s_k, s_(k+1) [steps, N, D], and the plan.
    `uncertainty` ("variance" or "std") overrides the ensemble's own kind of u; the actions do not change."""
    dcfg, ecfg = models.diffuser_config, models.ensemble_config.ensemble_config
    if uncertainty is not None:
        ecfg = ecfg.replace(uncertainty=uncertainty)
    if not 1 <= steps < dcfg.horizon:
        raise ValueError(f"--steps must be in [1, {dcfg.horizon - 1}] (the plan has {dcfg.horizon} states), got {steps}")
    p = models.params
    dn, en = p.diffuser_normalizer, p.ensemble_normalizer
    sample, unet, _ = sampler_from_models(models)

    @jax.jit
    def run(unet, ensemble, keys, q, v, s):
        plan = dn.unnormalize(sample(unet, keys, dn.normalize(s), target_return))  # [N, H, D]
        start = jax.vmap(env.reset_to)(q, v)

        def step(state, k):
            target = jax.lax.dynamic_index_in_dim(plan, k + 1, axis=1, keepdims=False)
            a, u = predict(ecfg, ensemble, en.normalize(state.obs), en.normalize(target))
            nxt = jax.vmap(env.step)(state, a)
            return nxt, (state.obs, nxt.obs, u, state.done)

        _, (obs, nobs, u, done) = jax.lax.scan(step, start, jnp.arange(steps))
        return plan, obs, nobs, u, done

    keys = jax.random.split(jax.random.key(seed), s.shape[0])  # plan_quality.py's keys: the same plans
    plan, obs, nobs, u, done = (np.asarray(x) for x in run(unet, p.ensemble, keys, jnp.asarray(qpos, jnp.float32),
                                                            jnp.asarray(qvel, jnp.float32), jnp.asarray(s)))
    live = np.cumsum(done > 0, axis=0) == 0  # alive when step k begins
    return {"plan": plan, "obs": obs, "next_obs": nobs, "u": u, "live": live}


def summarize(run: dict[str, np.ndarray], std: np.ndarray, deltas: list[float]) -> dict:
    """The numbers the docstring names, from `open_loop`'s arrays and the per-dimension stds."""
    plan, live, u = run["plan"], run["live"], run["u"]
    steps = u.shape[0]
    target = np.moveaxis(plan[:, 1 : steps + 1], 1, 0)  # [steps, N, D]: plan[k+1]
    miss = (np.abs(run["next_obs"] - target) / std).mean(axis=-1)  # [steps, N]
    k = np.broadcast_to(np.arange(steps)[:, None], u.shape)
    uu, mm, kk = u[live], miss[live], k[live]
    edges = np.quantile(uu, np.linspace(0, 1, 6))
    fifth = np.clip(np.searchsorted(edges, uu, side="right") - 1, 0, 4)
    per_step = lambda x: [float(x[j][live[j]].mean()) if live[j].any() else None for j in range(steps)]  # noqa: E731
    return {
        "live_steps": int(live.sum()),
        "rank_correlation_u_miss": rank_correlation(uu, mm),
        "rank_correlation_u_step": rank_correlation(uu, kk.astype(np.float64)),
        "rank_correlation_miss_step": rank_correlation(mm, kk.astype(np.float64)),
        "u_fifths_edges": edges.tolist(),
        "miss_by_u_fifth": [float(mm[fifth == i].mean()) if (fifth == i).any() else None for i in range(5)],
        "u_by_step": per_step(u),
        "miss_by_step": per_step(miss),
        "live_fraction_by_step": live.mean(axis=1).tolist(),
        "fraction_over_delta": {str(d): float((uu > d).mean()) for d in deltas},
        # what EA at delta would keep executing: the steps whose u stays at or under it, and how far they miss
        "miss_at_or_under_delta": {str(d): float(mm[uu <= d].mean()) if (uu <= d).any() else None for d in deltas},
        "first_step_miss_std": float(miss[0].mean()),  # plan_quality.py's feasibility error, from the same plans
    }


def plot(row: dict, title: str, path: str) -> None:
    """Left: u and the miss along the executed plan; right: the miss in each fifth of u."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    k = np.arange(len(row["u_by_step"]))
    ub = np.array([np.nan if v is None else v for v in row["u_by_step"]])
    mb = np.array([np.nan if v is None else v for v in row["miss_by_step"]])
    a.plot(k, mb, color="C0", label="miss |s_(k+1) - plan[k+1]| (stds)")
    a.set_xlabel("step k along the executed plan")
    a.set_ylabel("miss (dataset stds)", color="C0")
    a2 = a.twinx()
    a2.semilogy(k, ub, color="C1", label="u_k")
    a2.set_ylabel("ensemble uncertainty u_k", color="C1")
    a.set_title(f"{title}: mean over live episodes")
    centres = [f"{lo:.2g}-{hi:.2g}" for lo, hi in zip(row["u_fifths_edges"][:-1], row["u_fifths_edges"][1:])]
    b.bar(range(5), [np.nan if v is None else v for v in row["miss_by_u_fifth"]], color="C0")
    b.set_xticks(range(5), centres, rotation=20, fontsize=8)
    b.set_xlabel("fifth of u (range)")
    b.set_ylabel("mean miss (stds)")
    b.set_title(f"Spearman(u, miss) = {row['rank_correlation_u_miss']:.2f} over {row['live_steps']} steps")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    """Executes one plan per sampled dataset state open loop and relates u to how far each step misses."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="D4RL-format .hdf5 file with infos/qpos and infos/qvel")
    p.add_argument("--env", required=True, choices=envs.names())
    p.add_argument("--diffuser", required=True, help="exported diffuser (or training workdir)")
    p.add_argument("--ensemble", required=True, help="exported ensemble (or training workdir)")
    p.add_argument("--transitions", type=positive_int, default=64, help="states planned from (one plan each)")
    p.add_argument("--steps", type=positive_int, default=50, help="steps of each plan executed (< the horizon)")
    add_target_return_flag(p)
    p.add_argument("--deltas", type=float, nargs="*", default=[0.01, 0.02, 0.05, 0.1], help="thresholds to count u over")
    p.add_argument("--uncertainty", choices=UNCERTAINTIES, default=None,
                   help="kind of u: 'variance' (the paper's equation) or 'std' (the reference code's); default the ensemble's own")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/uncertainty_signal")
    args = p.parse_args(argv)
    models = load_models(args.diffuser, args.ensemble, env=args.env)
    kind = args.uncertainty or models.ensemble_config.ensemble_config.uncertainty
    env = envs.make(args.env)
    dataset = load_d4rl(args.dataset, obs_dim=env.observation_size, action_dim=env.action_size)
    qpos, qvel = dataset.infos.get("qpos"), dataset.infos.get("qvel")
    if qpos is None or qvel is None:
        p.error(f"{args.dataset} has no infos/qpos and infos/qvel: the simulator cannot be put at its states")
    rows = sample_rows(dataset, args.transitions, args.seed)
    s, s_next, _ = transitions_at(dataset, rows)
    std = np.maximum(np.concatenate([s, s_next]).std(axis=0), 1e-6)  # plan_quality.py's units
    try:
        run = open_loop(models, env, qpos[rows], qvel[rows], s, args.target_return, args.seed, args.steps, kind)
    except ValueError as e:
        p.error(str(e))
    row = {**summarize(run, std, args.deltas), "diffuser": args.diffuser, "ensemble": args.ensemble, "uncertainty": kind}
    os.makedirs(args.out, exist_ok=True)
    plot(row, f"{args.env}, {s.shape[0]} plans", os.path.join(args.out, "uncertainty_signal.png"))
    meta = run_meta(seed=args.seed, dataset=args.dataset, transitions=int(s.shape[0]), steps=args.steps,
                    target_return=args.target_return, uncertainty=kind,
                    model_sha256=model_sha256(diffuser=args.diffuser, ensemble=args.ensemble))
    with open(os.path.join(args.out, "uncertainty_signal.json"), "w") as f:
        json.dump({"meta": meta, "rows": [row]}, f, indent=1)
    print(f"{s.shape[0]} plans from states of {args.dataset}, each executed open loop for {args.steps} steps; "
          f"{row['live_steps']} live steps; u is the ensemble's {kind}")
    print(f"Spearman: u with the miss {row['rank_correlation_u_miss']:.3f}, u with k {row['rank_correlation_u_step']:.3f}, "
          f"the miss with k {row['rank_correlation_miss_step']:.3f}")
    print("mean miss (stds) by fifth of u: " + ", ".join(
        f"[{lo:.3g}, {hi:.3g}]: {m:.3f}" for lo, hi, m in zip(row["u_fifths_edges"][:-1], row["u_fifths_edges"][1:],
                                                                row["miss_by_u_fifth"]) if m is not None))
    alive = row["live_fraction_by_step"]
    print(f"alive at the last step: {alive[-1]:.2f}; first step's miss {row['first_step_miss_std']:.3f} stds; "
          "u over delta: " + ", ".join(f"{d}: {v:.1%}" for d, v in row["fraction_over_delta"].items()))
    print("mean miss of the steps at or under delta: " + ", ".join(
        f"{d}: {v:.3f}" for d, v in row["miss_at_or_under_delta"].items() if v is not None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
