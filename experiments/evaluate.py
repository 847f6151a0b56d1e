"""Evaluate DD, Static, EA-MSE and EA-NLL with trained models: return, saved NFE, wall-clock.

Usage:
  python experiments/evaluate.py --env hopper --diffuser DD --ensemble-mse E1 --ensemble-nll E2 \
      --delta-mse select --delta-nll select --methods dd static ea_mse ea_nll ea_calibrated --episodes 50 --out DIR
  a threshold is a number, 'select' (the largest delta whose return on validation seeds is within
  --select-tolerance of DD's there) or 'auto' (calibrated on validation seeds to --target-saved);
  ea_calibrated is EA with the NLL ensemble (else the MSE one) at the 'auto' threshold.
  add `--dt DT --methods dd ea_nll dt` for the Decision Transformer baseline (a return reference)
DD/E1/E2/DT are training workdirs or exported files (experiments/train_*.py --export). Writes
DIR/evaluate.json and DIR/evaluate.png and prints a table. Episodes are split over all devices;
several hosts: add --coordinator-address HOST:PORT --num-processes N --process-id I on each
(process 0 writes the files).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

import jaxplan.envs as envs
from jaxplan.cli import add_denoiser_flags, add_target_return_flag, denoiser_options, non_negative_int, run_with_bar
from jaxplan.distributed import add_distributed_flags, initialize_from_args, is_main_process
from jaxplan.planners import saved_nfe
from jaxplan.planners.build import load_models, planner_from_models
from jaxplan.provenance import model_sha256, run_meta


def evaluate(env_name: str, models, method: str, delta: float, episodes: int, steps: int, seed: int,
             chunk_steps: int | None = None, progress: bool = False, **denoiser) -> dict:
    """One method over `episodes` parallel episodes: normalized return mean/SE, saved NFE, time.

    `denoiser`: `conv_impl` / `sample_dtype` for `planner_from_models`."""
    env = envs.make(env_name)
    policy, params = planner_from_models(models, method, delta=delta, **denoiser)
    run = envs.make_rollout(env, policy, steps, chunk_steps=chunk_steps)
    t0 = time.perf_counter()
    res = run_with_bar(run, (jax.random.PRNGKey(seed), episodes, params), steps, method, progress)
    wall = time.perf_counter() - t0
    score = envs.normalized_score(env_name, np.asarray(res.returns))
    ps = res.policy_state
    total_steps = int(np.sum(np.asarray(ps.steps)))
    return {
        "env": env_name, "method": method, "delta": float(delta), "episodes": episodes, "seed": seed,
        "return_mean": float(score.mean()), "return_se": float(score.std(ddof=1) / np.sqrt(episodes)) if episodes > 1 else 0.0,
        "saved_nfe": float(1.0 - np.sum(np.asarray(ps.replans)) / max(total_steps, 1)),
        "saved_nfe_per_episode_mean": float(np.mean(np.asarray(saved_nfe(ps)))),
        "denoiser_rows": int(ps.sampler_rows), "sampler_calls": int(ps.sampler_calls),
        "env_steps": total_steps, "wall_seconds_incl_compile": wall,
        "seconds_per_100_steps_incl_compile": 100 * wall / max(int(np.max(np.asarray(ps.steps))), 1),
    }


def evaluate_dt(env_name: str, dt_path: str, target_return: float, episodes: int, steps: int, seed: int,
                chunk_steps: int | None = None, progress: bool = False) -> dict:
    """The Decision Transformer over `episodes` parallel episodes: normalized return mean/SE and time."""
    from jaxplan.planners.dt import DTParams, RewardInObs, make_dt_policy
    from jaxplan.training.dt import load_dt

    cfg, model, norm = load_dt(dt_path)
    if cfg.env != env_name:
        raise SystemExit(f"--dt {dt_path} was trained for {cfg.env}, not {env_name}")
    env = RewardInObs(envs.make(env_name))
    run = envs.make_rollout(env, make_dt_policy(cfg, target_return), steps, chunk_steps=chunk_steps)
    t0 = time.perf_counter()
    res = run_with_bar(run, (jax.random.PRNGKey(seed), episodes, DTParams(model, norm)), steps, "dt", progress)
    wall = time.perf_counter() - t0
    score = envs.normalized_score(env_name, np.asarray(res.returns))
    lengths = np.asarray(res.lengths)
    return {
        "env": env_name, "method": "dt", "target_return": float(target_return), "episodes": episodes, "seed": seed,
        "return_mean": float(score.mean()), "return_se": float(score.std(ddof=1) / np.sqrt(episodes)) if episodes > 1 else 0.0,
        "saved_nfe": None, "env_steps": int(lengths.sum()), "wall_seconds_incl_compile": wall,
        "seconds_per_100_steps_incl_compile": 100 * wall / max(int(lengths.max()), 1),
    }


def calibrate(env_name: str, models, target_saved: float, seed: int, **denoiser) -> tuple[float, dict]:
    """EA's delta for a target saved NFE: a 100-step rollout over a grid of thresholds (4 episodes
    each, on `seed`, apart from the reported seeds), the grid from the ensemble's uncertainty on
    a random-action rollout."""
    from jaxplan.nets import predict
    from jaxplan.planners.calibration import calibrate_by_rollout, delta_grid

    env = envs.make(env_name)
    a = env.action_size
    pol = envs.per_episode_policy(lambda p, o, k: jax.random.uniform(k, (a,), minval=-1, maxval=1))
    o = np.asarray(envs.make_rollout(env, pol, 50, keep_trajectory=True)(jax.random.PRNGKey(seed), 8).trajectory["observations"])
    n = models.params.ensemble_normalizer
    d = o.shape[-1]
    _, u = predict(models.ensemble_config.ensemble_config, models.params.ensemble,
                   n.normalize(o[:-1].reshape(-1, d)), n.normalize(o[1:].reshape(-1, d)))
    grid = delta_grid(np.asarray(u), 12)
    policy, params = planner_from_models(models, "ensemble_action", delta=0.0, chunk_fractions=(1.0,), **denoiser)
    delta, saved = calibrate_by_rollout(env, policy, params, grid, target_saved, seed=seed)
    return delta, {"grid": grid.tolist(), "saved": saved.tolist(), "target_saved": target_saved, "seed": seed}


def select(env_name: str, models, grid, tolerance: float, episodes: int, steps: int, seed: int, **denoiser) -> tuple[float, dict]:
    """EA's delta chosen by return on validation seeds (`seed`, apart from the reported ones): the
    largest grid value whose mean normalized return is within `tolerance` of DD's (delta 0)."""
    from jaxplan.planners.calibration import select_by_rollout

    env = envs.make(env_name)
    policy, params = planner_from_models(models, "ensemble_action", delta=0.0, **denoiser)
    return select_by_rollout(env, policy, params, np.asarray(grid), lambda r: envs.normalized_score(env_name, r),
                             tolerance=tolerance, episodes_per_delta=episodes, steps=steps, seed=seed)


def _is_threshold(text: str) -> bool:
    """Whether `text` is a number >= 0."""
    try:
        return float(text) >= 0
    except ValueError:
        return False


def write_rows(args: argparse.Namespace, meta: dict, rows: list[dict], main_process: bool) -> None:
    """evaluate.json with the rows so far (after every method, so a cut run keeps them); process 0 only."""
    if main_process:
        with open(os.path.join(args.out, "evaluate.json"), "w") as f:
            json.dump({"meta": meta, "rows": rows}, f, indent=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="hopper", choices=envs.names())
    ap.add_argument("--diffuser", help="trained Decision Diffuser (needed by dd, static, ea_*)")
    ap.add_argument("--ensemble-mse")
    ap.add_argument("--ensemble-nll")
    ap.add_argument("--delta-mse", default="0.1", help="EA-MSE threshold, 'select' (by validation return) or 'auto' (to --target-saved)")
    ap.add_argument("--delta-nll", default="0.5", help="EA-NLL threshold, 'select' or 'auto'")
    ap.add_argument("--target-saved", type=float, default=0.9, help="saved-NFE target of 'auto' thresholds (and of ea_calibrated)")
    ap.add_argument("--select-grid", type=float, nargs="+", default=[0.01, 0.02, 0.05, 0.1, 0.2, 0.5],
                    help="thresholds tried by 'select' for the NLL ensemble (delta 0, DD, is always added as the reference)")
    ap.add_argument("--select-grid-mse", type=float, nargs="+", default=[0.002, 0.005, 0.01, 0.02, 0.05, 0.1],
                    help="thresholds tried by 'select' for the MSE ensemble, whose uncertainty (the spread of member means, "
                         "no predicted variance) runs 1.5-30x below the NLL one's on hopper-ME states (docs/results.md)")
    ap.add_argument("--select-tolerance", type=float, default=5.0, help="normalized points below DD's validation return that 'select' accepts")
    ap.add_argument("--select-episodes", type=int, default=4, help="validation episodes per threshold for 'select'")
    ap.add_argument("--dataset-name", default="", help="label of the training dataset, for the results")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", nargs="+", default=["dd", "static", "ea_mse", "ea_nll"],
                    choices=["dd", "static", "ea_mse", "ea_nll", "ea_calibrated", "dt"])
    ap.add_argument("--dt", help="trained Decision Transformer (method dt)")
    ap.add_argument("--dt-target", type=float, default=None, help="DT's target return (default: the DT paper's high target)")
    ap.add_argument("--chunk-steps", type=non_negative_int, default=100,
                    help="env steps per jitted piece (the progress bar's resolution; a method stops once all its episodes ended); 0: one call")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars (logs)")
    ap.add_argument("--out", default="out/evaluate")
    add_denoiser_flags(ap)
    add_target_return_flag(ap)
    add_distributed_flags(ap)
    args = ap.parse_args()
    initialize_from_args(args)  # several hosts: before anything touches a device
    main_process = is_main_process()
    chunk, bars = (args.chunk_steps or None), main_process and not args.no_progress
    say = print if main_process else (lambda *a, **k: None)
    os.makedirs(args.out, exist_ok=True)
    base = args.ensemble_mse or args.ensemble_nll
    ens = {"ea_mse": args.ensemble_mse, "ea_nll": args.ensemble_nll, "ea_calibrated": args.ensemble_nll or args.ensemble_mse}
    for flag, v in (("--delta-mse", args.delta_mse), ("--delta-nll", args.delta_nll)):
        if v not in ("auto", "select") and not _is_threshold(v):
            raise SystemExit(f"{flag} must be a threshold >= 0, 'select' or 'auto', got {v!r}")
    planners = [m for m in args.methods if m != "dt"]
    if planners and (base is None or args.diffuser is None):
        raise SystemExit("dd, static and ea_* need --diffuser and --ensemble-mse or --ensemble-nll (DD and Static use an ensemble for actions too)")
    if "dt" in args.methods and args.dt is None:
        raise SystemExit("method dt needs --dt (a train_dt.py workdir or export)")
    dn = {**denoiser_options(args), "target_return": args.target_return}
    meta = run_meta(args=vars(args), model_sha256=model_sha256(diffuser=args.diffuser, ensemble_mse=args.ensemble_mse,
                                                                   ensemble_nll=args.ensemble_nll, dt=args.dt))  # once: the code and machine the run started with
    rows = []
    for m in args.methods:
        if m == "dt":
            from jaxplan.planners.dt import TARGET_RETURNS

            target = TARGET_RETURNS[args.env][0] if args.dt_target is None else args.dt_target
            rows.append(dict(evaluate_dt(args.env, args.dt, target, args.episodes, args.steps, args.seed, chunk, bars), dataset=args.dataset_name))
            say(json.dumps(rows[-1]), flush=True)
            write_rows(args, meta, rows, main_process)
            continue
        path = ens.get(m, base)
        if path is None:
            say(f"skipping {m}: no ensemble given")
            continue
        models = load_models(args.diffuser, path, args.env)
        method = "ensemble_action" if m.startswith("ea") else m
        delta_arg = {"ea_mse": args.delta_mse, "ea_nll": args.delta_nll, "ea_calibrated": "auto"}.get(m, "0")
        calibration = None
        if delta_arg == "auto":
            delta, calibration = calibrate(args.env, models, args.target_saved, args.seed + 10_000, **dn)
            say(f"{m}: delta {delta:.5g} calibrated for {args.target_saved:.0%} saved NFE on seeds apart from the reported ones", flush=True)
        elif delta_arg == "select":
            grid = args.select_grid_mse if path == args.ensemble_mse else args.select_grid
            delta, calibration = select(args.env, models, grid, args.select_tolerance, args.select_episodes,
                                        args.steps, args.seed + 20_000, **dn)
            say(f"{m}: delta {delta:.5g} selected on validation seeds: {json.dumps(calibration)}", flush=True)
        else:
            delta = float(delta_arg)
        row = evaluate(args.env, models, method, delta, args.episodes, args.steps, args.seed, chunk, bars, **dn)
        row.update(method=m, dataset=args.dataset_name, calibration=calibration)
        rows.append(row)
        say(json.dumps(row), flush=True)
        write_rows(args, meta, rows, main_process)
    if not main_process:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for r in rows:
        if r["saved_nfe"] is None:  # DT: no denoiser, a return reference line
            ax.axhline(r["return_mean"], color="gray", ls="--", label=f"{r['method']} (no NFE)")
            continue
        ax.errorbar(100 * r["saved_nfe"], r["return_mean"], yerr=r["return_se"], fmt="o", capsize=3, label=r["method"])
    ax.set_xlabel("saved NFE (%)")
    ax.set_ylabel("normalized return")
    ax.set_title(f"{args.env}: {args.episodes} episodes")
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "evaluate.png"), dpi=120)
    print(f"{'method':8s} {'return':>14s} {'saved NFE':>9s} {'s/100 steps':>11s}")
    for r in rows:
        saved = "-" if r["saved_nfe"] is None else f"{r['saved_nfe']:.1%}"
        print(f"{r['method']:8s} {r['return_mean']:6.1f} ± {r['return_se']:5.1f} {saved:>9s} {r['seconds_per_100_steps_incl_compile']:11.3f}")


if __name__ == "__main__":
    main()
