"""Benchmark: wall-clock per env step of DD, Static and Ensemble Action on MJX Hopper.

Times batched episodes (B = 1, 50, 1000 by default) with the paper-size U-Net (or --dim) and
an M = 5 ensemble. With --random-weights (the default until trained checkpoints exist) the
networks are untrained: the timings are real, the returns are not meaningful, and EA's delta
is calibrated with a short rollout over a grid of thresholds to reach --target-saved.

Usage: python experiments/bench_planners.py --out DIR [--batch 1 50 1000] [--dim 128]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

import jaxplan.envs as envs
from jaxplan.cli import positive_int
from jaxplan.data import fit_normalizer
from jaxplan.diffusion import SamplerConfig, make_sampler, make_schedule, nfe_per_plan
from jaxplan.nets import EnsembleConfig, UnetConfig, count_params, make_ensemble, make_unet, predict
from jaxplan.planners import PlannerConfig, PlannerParams, make_planner, saved_nfe
from jaxplan.planners.calibration import calibrate_by_rollout, delta_grid
from jaxplan.provenance import device_name


def build(args, env):
    """Networks (random init), normalisers fitted on a random-action rollout, the sampler."""
    d, a = env.observation_size, env.action_size
    ucfg = UnetConfig(horizon=args.horizon, obs_dim=d, dim=args.dim)
    unet = make_unet(ucfg)
    scfg = SamplerConfig(horizon=args.horizon, obs_dim=d, steps=args.K)
    sample = make_sampler(unet.apply, make_schedule(args.K), scfg)
    ecfg = EnsembleConfig(obs_dim=d, action_dim=a, members=5, head="nll")
    pol = envs.per_episode_policy(lambda p, o, k: jax.random.uniform(k, (a,), minval=-1, maxval=1))
    traj = envs.make_rollout(env, pol, 50, keep_trajectory=True)(jax.random.PRNGKey(0), 64).trajectory
    obs = np.asarray(traj["observations"]).reshape(-1, d)
    norm = fit_normalizer("cdf", obs)
    params = PlannerParams(unet.init(jax.random.PRNGKey(1)), make_ensemble(ecfg).init(jax.random.PRNGKey(2)), norm, norm)
    o = np.asarray(traj["observations"])
    _, u = predict(ecfg, params.ensemble, norm.normalize(o[:-1].reshape(-1, d)), norm.normalize(o[1:].reshape(-1, d)))
    return ucfg, scfg, sample, ecfg, params, np.asarray(u), count_params(params.unet)


def time_rollout(env, policy, params, batch, steps, reps=1):
    """(compile seconds, best run seconds, result) of a `steps`-step rollout, compiled ahead of time."""
    run = envs.make_rollout(env, policy, steps)
    compile_s, seconds, res = envs.time_rollout(run, batch, [jax.random.PRNGKey(11 + r) for r in range(reps)], params)
    return compile_s, min(seconds), res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="hopper", choices=envs.names())
    ap.add_argument("--batch", type=positive_int, nargs="+", default=[1, 50, 1000])
    ap.add_argument("--dim", type=positive_int, default=128)
    ap.add_argument("--horizon", type=positive_int, default=100)
    ap.add_argument("--K", type=positive_int, default=100)
    ap.add_argument("--target-saved", type=float, default=0.9)
    ap.add_argument("--dd-steps", type=positive_int, nargs="+", default=[100, 10, 3], help="DD steps timed per batch size")
    ap.add_argument("--ea-steps", type=positive_int, nargs="+", default=[1000, 200, 100], help="EA steps timed per batch size")
    ap.add_argument("--fractions", type=float, nargs="+", default=[1 / 16, 1 / 8, 1 / 4, 1.0])
    ap.add_argument("--delta", type=float, default=None, help="skip calibration and use this threshold")
    ap.add_argument("--out", default="out/bench_planners")
    args = ap.parse_args()
    if min(len(args.dd_steps), len(args.ea_steps)) < len(args.batch):
        ap.error(f"--dd-steps and --ea-steps need a value for each of the {len(args.batch)} --batch sizes")
    os.makedirs(args.out, exist_ok=True)
    # Untrained networks make the robot fall: keep episodes running so every step is timed.
    env = envs.make(args.env, terminate_when_unhealthy=False, episode_length=None)
    dev = device_name()
    ucfg, scfg, sample, ecfg, params, u_samples, n_params = build(args, env)
    nfe = nfe_per_plan(scfg)
    print(f"device {dev}; U-Net params {n_params:,}; NFE per plan {nfe}", flush=True)
    pcfg = PlannerConfig(horizon=args.horizon, nfe_per_plan=nfe, chunk_fractions=tuple(args.fractions))

    ap_delta = args.delta
    if ap_delta is not None:
        delta = ap_delta
        print(f"delta given: {delta}", flush=True)
    else:
        delta = calibrate(env, sample, ecfg, pcfg, params, u_samples, args.target_saved)
    rows = run_grid(args, env, sample, ecfg, pcfg, params, scfg, delta, n_params, dev)
    write_table(args, rows)


def calibrate(env, sample, ecfg, pcfg, params, u_samples, target_saved):
    """Pick delta for a target saved NFE with one rollout over a grid of thresholds."""
    grid = delta_grid(u_samples, 12)
    t0 = time.perf_counter()
    policy = make_planner(sample, ecfg, pcfg.replace(chunk_fractions=(1.0,)))
    delta, saved = calibrate_by_rollout(env, policy, params, grid, target_saved, seed=5)
    print(f"calibration ({time.perf_counter() - t0:.1f}s): deltas {np.round(grid, 5).tolist()} saved {np.round(saved, 3).tolist()} -> delta {delta:.5f}", flush=True)
    return delta


def run_grid(args, env, sample, ecfg, pcfg, params, scfg, delta, n_params, dev):
    """Time DD and EA at every batch size; rows written to --out as they come."""
    rows = []
    for i, b in enumerate(args.batch):
        for method, steps in (("dd", args.dd_steps[i]), ("ensemble_action", args.ea_steps[i])):
            pol = make_planner(sample, ecfg, pcfg.replace(method=method, chunk_fractions=(1.0,) if method == "dd" else pcfg.chunk_fractions), delta=delta)
            comp, sec, res = time_rollout(env, pol, params, b, steps)
            ps = res.policy_state
            row = {
                "env": args.env, "B": b, "method": method, "steps": steps,
                "seconds_per_step": sec / steps, "compile_seconds": comp,
                "saved_nfe": float(np.mean(np.asarray(saved_nfe(ps)))),
                "replans": int(np.sum(np.asarray(ps.replans))),
                "denoiser_calls": int(ps.sampler_calls) * args.K,
                "denoiser_rows": int(ps.sampler_rows) * args.K * (2 if scfg.guidance_w is not None else 1),
                "episode_steps": int(np.sum(np.asarray(ps.steps))),
                "delta": delta if method == "ensemble_action" else 0.0,
                "unet_params": n_params, "device": dev, "weights": "random (untrained)",
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
            with open(os.path.join(args.out, "bench_planners.json"), "w") as f:
                json.dump(rows, f, indent=1)
    return rows


def write_table(args, rows):
    """The markdown summary: EA/DD ratio against the 1.5 (1 - saved) + 0.02 target."""
    lines = ["| B | method | s / env step | EA/DD | 1.5(1-saved)+0.02 | saved NFE | compile s | device |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        dd = next(x for x in rows if x["B"] == r["B"] and x["method"] == "dd")
        ratio = r["seconds_per_step"] / dd["seconds_per_step"]
        lines.append(f"| {r['B']} | {r['method']} | {r['seconds_per_step']:.4g} | {ratio:.3f} | {1.5 * (1 - r['saved_nfe']) + 0.02:.3f} | {r['saved_nfe']:.3f} | {r['compile_seconds']:.1f} | {r['device']} |")
    table = "\n".join(lines)
    open(os.path.join(args.out, "bench_planners.md"), "w").write(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
