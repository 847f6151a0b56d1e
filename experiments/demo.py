"""End-to-end demo on the CPU in minutes: batched MJX episodes, then DD vs Ensemble Action.

1. Runs B hopper and walker2d episodes in parallel with a random policy and a PD controller
   and prints return, length and D4RL normalized score.
2. Plans with the committed checkpoints of one dataset (jaxplan/assets/models/<env>-<dataset>/,
   default hopper medium-expert, the best trained: DD 102.4 over 50 full episodes; `--dataset NAME`
   for any of the six, whose manifests all name their thresholds), replanning every step (DD) or
   only when the ensemble is uncertain (Ensemble Action at the manifest's two thresholds, one row when
   they are the same: the one chosen by return on validation seeds and the one calibrated for 90% saved NFE), and prints
   return, replans, saved NFE and wall-clock side by side, then that dataset's Table I rows (full
   1000-step episodes) from docs/results/table1.json when the checkout has it. `--untrained` shows
   the same accounting with tiny random-weight planners and a delta sweep in one batch instead.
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
from jaxplan.data import fit_normalizer
from jaxplan.diffusion import SamplerConfig, make_sampler, make_schedule, nfe_per_plan
from jaxplan.nets import EnsembleConfig, UnetConfig, make_ensemble, make_unet
from jaxplan.planners import PlannerConfig, PlannerParams, make_planner, saved_nfe


def pd_policy(nu: int):
    """Hold the joints at zero and the torso upright: a hand-written baseline."""
    return envs.per_episode_policy(
        lambda p, o, k: jnp.clip(-o[2 : 2 + nu] - 0.1 * o[-nu:] - o[1], -1.0, 1.0)
    )


def scripted_policy(nu: int):
    """Uniform random actions (params False) or the PD controller (params True): one compiled
    rollout serves both, since the choice is a traced argument."""

    def act(use_pd, o, k):
        pd = jnp.clip(-o[2 : 2 + nu] - 0.1 * o[-nu:] - o[1], -1.0, 1.0)
        return jnp.where(use_pd, pd, jax.random.uniform(k, (nu,), minval=-1.0, maxval=1.0))

    return envs.per_episode_policy(act)


def rollout_table(batch: int, steps: int) -> None:
    """Part 1: batched rollouts of two simple policies on both environments."""
    print(f"\n== {batch} episodes x {steps} steps per row, one jitted lax.scan each (one compile per env) ==")
    print(f"{'env':9s} {'policy':7s} {'return':>16s} {'length':>7s} {'score':>7s} {'env-steps/s':>12s}  (masked steps included)")
    for name in envs.names():
        env = envs.make(name, episode_length=steps)
        run = envs.make_rollout(env, scripted_policy(env.action_size), steps)
        run.compile(jax.random.PRNGKey(0), batch, jnp.bool_(False))  # ahead of time, once for both rows
        for label, use_pd in (("random", False), ("PD", True)):
            t0 = time.perf_counter()
            res = jax.block_until_ready(run(jax.random.PRNGKey(1), batch, jnp.bool_(use_pd)))
            dt = time.perf_counter() - t0
            ret = np.asarray(res.returns)
            score = envs.normalized_score(name, ret)
            print(
                f"{name:9s} {label:7s} {ret.mean():8.1f} ± {ret.std():5.1f} {np.asarray(res.lengths).mean():7.1f} "
                f"{score.mean():7.1f} {batch * steps / dt:12,.0f}"
            )


def planner_table(batch: int, steps: int) -> None:
    """Part 2: DD vs Ensemble Action with tiny untrained networks on hopper."""
    # Untrained planners make the hopper fall at once: keep episodes running for the accounting.
    env = envs.make("hopper", episode_length=steps, terminate_when_unhealthy=False)
    d, a, h, k = env.observation_size, env.action_size, 16, 5
    unet = make_unet(UnetConfig(horizon=h, obs_dim=d, dim=16, dim_mults=(1, 2)))
    scfg = SamplerConfig(horizon=h, obs_dim=d, steps=k)
    sample = make_sampler(unet.apply, make_schedule(k), scfg)
    ecfg = EnsembleConfig(obs_dim=d, action_dim=a, members=5, hidden=(64, 64), head="nll")
    traj = envs.make_rollout(env, pd_policy(a), 50, keep_trajectory=True)(jax.random.PRNGKey(0), 16).trajectory
    obs = np.asarray(traj["observations"])
    norm = fit_normalizer("cdf", obs.reshape(-1, d))  # bounded inputs: bounded uncertainty
    params = PlannerParams(unet.init(jax.random.PRNGKey(1)), make_ensemble(ecfg).init(jax.random.PRNGKey(2)), norm, norm)
    print(f"\n== hopper, {batch} episodes x {steps} steps: tiny UNTRAINED planners (H={h}, K={k}, M=5) ==")
    print("   (returns are meaningless until trained checkpoints land; the replanning and compute accounting are real)")
    cfg = PlannerConfig(horizon=h, nfe_per_plan=nfe_per_plan(scfg), chunk_fractions=(0.25, 1.0))
    ea = envs.make_rollout(env, make_planner(sample, ecfg, cfg), steps)
    # One batch, one threshold per episode: a delta sweep is a single jitted call.
    # Untrained NLL members on CDF-normalised inputs give u in about [0.7, 1.0] (measured).
    grid = np.linspace(0.75, 1.05, batch).astype(np.float32)
    res = jax.block_until_ready(ea(jax.random.PRNGKey(3), batch, params._replace(delta=jnp.asarray(grid))))
    sv = np.asarray(saved_nfe(res.policy_state))
    print("delta sweep in one batch:", "  ".join(f"{d:.2f}->{x:.0%}" for d, x in zip(grid, sv)))
    delta = float(grid[int(np.argmin(np.abs(sv - 0.85)))])
    print(f"{'planner':18s} {'return':>8s} {'replans/ep':>10s} {'saved NFE':>9s} {'denoiser rows':>13s} {'s/step':>8s}")
    for label, method, dl in (("DD", "dd", 0.0), (f"EA (delta={delta:.3g})", "ensemble_action", delta), ("Static", "static", 0.0)):
        run = ea if method == "ensemble_action" else envs.make_rollout(env, make_planner(sample, ecfg, cfg.replace(method=method)), steps)
        p = params._replace(delta=jnp.float32(dl))
        run.compile(jax.random.PRNGKey(3), batch, p)  # ahead of time, no episode run (EA's is already compiled)
        t0 = time.perf_counter()
        res = jax.block_until_ready(run(jax.random.PRNGKey(4), batch, p))
        dt = time.perf_counter() - t0
        ps = res.policy_state
        print(
            f"{label:18s} {float(np.mean(res.returns)):8.1f} {float(np.mean(ps.replans)):10.1f} "
            f"{float(np.mean(saved_nfe(ps))):9.1%} {int(ps.sampler_rows):13d} {dt / steps:8.4f}"
        )


MODELS = os.path.join(os.path.dirname(envs.__file__), "..", "assets", "models")
TABLE1 = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "docs", "results", "table1.json")


def demo_datasets() -> list[str]:
    """The committed datasets whose manifest names EA thresholds (the ones the demo can run)."""
    names = []
    for name in sorted(os.listdir(MODELS)) if os.path.isdir(MODELS) else []:
        path = os.path.join(MODELS, name, "manifest.json")
        if os.path.exists(path):
            with open(path) as f:
                if "ea_nll_delta" in json.load(f):
                    names.append(name)
    return names


def table1_rows(env: str, dataset: str) -> list[dict]:
    """The dataset's Table I rows from docs/results/table1.json ([] outside a checkout)."""
    if not os.path.exists(TABLE1):
        return []
    with open(TABLE1) as f:
        return [r for r in json.load(f) if r["env"] == env and r["dataset"] == dataset]


def table1_lines(env: str, dataset: str) -> list[str]:
    """One printed line per Table I row of the dataset: method, delta, return, saved NFE, episodes, device, commit."""
    lines = []
    for r in table1_rows(env, dataset):
        delta = "" if r["delta"] is None else f"delta={r['delta']:.3g}"
        src = r.get("source", {})
        lines.append(f"   {r['method']:14s} {delta:12s} {r['return_mean']:6.1f} +- {r['return_se']:4.1f} "
                     f"at {r['saved_nfe']:6.1%} saved NFE over {r['episodes']} episodes "
                     f"({src.get('device', 'device not recorded')}, git {str(src.get('commit', '?'))[:7]})")
    return lines


def planner_rows(calibrated: float, selected: float | None) -> list[tuple[str, str, float]]:
    """The demo's planner rows (name, note, delta): EA-NLL at each manifest threshold, one row if they agree, then DD."""
    if selected is None:
        rows = [("EA-NLL", f"delta={calibrated:.3g}, 90% calibrated", calibrated)]
    elif float(selected) == calibrated:
        rows = [("EA-NLL", f"delta={calibrated:.3g}, both rules", calibrated)]
    else:
        rows = [("EA-NLL", f"delta={float(selected):.3g}, by return", float(selected)),
                ("EA-NLL", f"delta={calibrated:.3g}, 90% calibrated", calibrated)]
    return rows + [("DD", "", 0.0)]


def trained_table(batch: int, steps: int, dataset_name: str) -> None:
    """Part 2: DD vs Ensemble Action with one dataset's committed checkpoints, then its Table I rows."""
    from jaxplan.planners.build import load_models, planner_from_models

    folder = os.path.join(MODELS, dataset_name)
    with open(os.path.join(folder, "manifest.json")) as f:
        manifest = json.load(f)
    models = load_models(os.path.join(folder, "diffuser_dim32.msgpack"), os.path.join(folder, "ensemble_nll.msgpack"))
    calibrated = float(manifest["ea_nll_delta"]["value"])
    selected = manifest.get("ea_nll_delta_selected", {}).get("value")
    env_name, dataset = dataset_name.split("-", 1)
    env = envs.make(env_name)
    dd_steps = manifest["files"]["diffuser_dim32.msgpack"]["steps"]
    print(f"\n== {env_name} {dataset}, {batch} episodes x {steps} steps: committed checkpoints ==")
    print(f"   (DD U-Net dim 32 after {dd_steps:,} training steps, far below the paper's budget: see docs/results.md)")
    print(f"{'planner':36s} {'score':>7s} {'length':>7s} {'replans/ep':>10s} {'saved NFE':>9s} {'s/step':>8s} {'compile s':>9s}")
    rows = planner_rows(calibrated, selected)
    both = any("both rules" in note for _, note, _ in rows)  # one EA row for the two rules
    runs = {}
    for name, note, dl in rows:
        method = "dd" if name == "DD" else "ensemble_action"
        policy, params = planner_from_models(models, method, delta=dl)  # delta goes in params: both EA rows share one program
        comp = "shared"  # the row reuses the program compiled for the row above
        if method not in runs:  # one compiled program per method: delta is a traced param
            runs[method] = envs.make_rollout(env, policy, steps)
            t0 = time.perf_counter()
            runs[method].compile(jax.random.PRNGKey(3), batch, params)  # ahead of time: no warm-up episode
            comp = f"{time.perf_counter() - t0:.1f}"
        t0 = time.perf_counter()
        res = jax.block_until_ready(runs[method](jax.random.PRNGKey(4), batch, params))
        dt = time.perf_counter() - t0
        ps = res.policy_state
        score = envs.normalized_score(env_name, np.asarray(res.returns))
        label = f"{name} ({note})" if note else name
        print(
            f"{label:36s} {score.mean():7.1f} {float(np.mean(res.lengths)):7.1f} {float(np.mean(ps.replans)):10.1f} "
            f"{float(np.mean(saved_nfe(ps))):9.1%} {dt / steps:8.4f} {comp:>9s}"
        )
    print("   (90% calibrated: the grid's smallest delta that saved at least 90% of NFE over full 1000-step\n"
          "    validation episodes; the demo's short episodes are not what it was calibrated on, so they save less or more"
          + (";\n    both rules: the delta chosen by return on validation is also the calibrated one)" if both else ")"))
    lines = table1_lines(env_name, dataset)
    if lines:
        print(f"\n   Table I for {env_name} {dataset} (docs/results/table1.json, full episodes):")
        print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--planner-steps", type=int, default=40)
    ap.add_argument("--planner-batch", type=int, default=2)
    ap.add_argument("--untrained", action="store_true", help="tiny random-weight planners instead of the checkpoints")
    ap.add_argument("--dataset", default="hopper-medium-expert",
                    help="committed checkpoints to plan with (<env>-<dataset> whose manifest names EA thresholds)")
    args = ap.parse_args()
    choices = demo_datasets()
    if not args.untrained and choices and args.dataset not in choices:
        ap.error(f"--dataset {args.dataset!r}: no committed checkpoints with EA thresholds; valid: {', '.join(choices)}")
    t0 = time.perf_counter()
    print(f"jaxplan demo on {jax.devices()[0].platform.upper()} ({jax.devices()[0].device_kind})")
    rollout_table(args.batch, args.steps)
    if args.untrained or not choices:
        planner_table(8, args.planner_steps)
    else:
        trained_table(args.planner_batch, args.planner_steps, args.dataset)
    print(f"\ndone in {time.perf_counter() - t0:.0f} s (most of it XLA compilation)")


if __name__ == "__main__":
    main()
