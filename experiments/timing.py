"""Wall-clock of DT, DD and Ensemble Action on MJX: the paper's Table II, Figure 3, and batched runs.

  python experiments/timing.py --env hopper --out DIR                       # paper-size nets, random weights
  python experiments/timing.py --env hopper --diffuser DD --ensemble E --dt DT --delta 0.1 --out DIR

- Table II: seconds to generate the first 100 env steps of one episode (B = 1) for DT, DD and EA
  (DD's and EA's read off their Figure 3 episodes).
- Figure 3: env steps against wall-clock for one 1000-step episode of DD and EA, run in pieces
  of --chunk steps (the time of each piece is measured; chaining pieces gives the same episode as
  one call). EA's episode is also timed as one call (--episode-timing whole: only that, for both). Compile time is measured apart.
- Batched: seconds per env step of DD and EA at each --batch (compute follows the replanning:
  EA runs the denoiser only for the episodes that need a plan).
- Host env (--parts ea_host,dd_host,dt_host): the same B = 1 episodes (DT: Table II's first 100 steps) with the physics on the host's
  MuJoCo C (Gymnasium's Hopper-v4 / Walker2d-v4, the paper's setting) and one jitted policy call
  per step on the device (`jaxplan.envs.host`); rows in episode_timing.json with
  "env_backend": "mujoco-c (host)". --parts ea_split: EA's host episode with its decision and
  ensemble on the host CPU and only the sampler on the device (`jaxplan.planners.split`), method
  "ensemble_action_split".
Untrained networks make the robot fall, so episodes keep running past unhealthy states
(`terminate_when_unhealthy=False`) and every step is timed; with checkpoints the real task's
termination is kept unless --no-termination is given. Without --delta, EA's threshold is
calibrated on a short rollout (seeds apart from the timed ones) to --target-saved.

Writes DIR/episode_timing.json, DIR/batched_timing.json, DIR/table2.json, DIR/figure3.png and
DIR/timing.md; every file is rewritten after each measurement.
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
from jaxplan.cli import add_denoiser_flags, non_negative_int, positive_int
from jaxplan.data import fit_normalizer
from jaxplan.diffusion import SamplerConfig, make_sampler, make_schedule, nfe_per_plan
from jaxplan.nets import EnsembleConfig, UnetConfig, count_params, make_ensemble, make_unet, predict
from jaxplan.planners import PlannerConfig, PlannerParams, make_planner, saved_nfe
from jaxplan.planners.build import denoiser
from jaxplan.planners.calibration import calibrate_by_rollout, delta_grid
from jaxplan.planners.dt import DTParams, RewardInObs, TARGET_RETURNS, make_dt_policy
from jaxplan.provenance import command_line, cpu_name, device_name, git_commit


def random_obs(env, episodes: int = 32, steps: int = 50) -> np.ndarray:
    """Observations of a uniform-random-action rollout: to fit normalisers for untrained nets."""
    a = env.action_size
    pol = envs.per_episode_policy(lambda p, o, k: jax.random.uniform(k, (a,), minval=-1, maxval=1))
    traj = envs.make_rollout(env, pol, steps, keep_trajectory=True)(jax.random.PRNGKey(0), episodes).trajectory
    return np.asarray(traj["observations"])


def normalizer_obs(args, env) -> np.ndarray:
    """[T, B, D] observations for random-weight normalisers: --random-obs's file (no MJX compile) or a fresh rollout."""
    o = np.load(args.random_obs) if args.random_obs else random_obs(env)
    if o.ndim != 3 or o.shape[-1] != env.observation_size:
        raise SystemExit(f"--random-obs {args.random_obs}: expected [T, B, {env.observation_size}] observations, got {o.shape}")
    return o


def build_planner_parts(args, env, o: np.ndarray | None = None):
    """(sample_fn, sampler config, ensemble config, PlannerConfig, PlannerParams, u samples, U-Net params, weights)."""
    d, a = env.observation_size, env.action_size
    # [T, B, d]: the normaliser's data (random weights) and the uncertainty samples; --random-obs
    # loads the same rollout saved by --save-random-obs (it skips the MJX rollout's compile).
    o = normalizer_obs(args, env) if o is None else o
    if args.diffuser:
        from jaxplan.planners.build import load_models

        models = load_models(args.diffuser, args.ensemble, args.env)
        dcfg = models.diffuser_config
        ucfg, ecfg, params = dcfg.unet_config, models.ensemble_config.ensemble_config, models.params
        steps_k, weights = dcfg.diffusion_steps, "trained"
    else:
        ucfg = UnetConfig(horizon=args.horizon, obs_dim=d, dim=args.dim)
        ecfg = EnsembleConfig(obs_dim=d, action_dim=a, members=5, head="nll")
        norm = fit_normalizer("cdf", o.reshape(-1, d))
        params = PlannerParams(make_unet(ucfg).init(jax.random.PRNGKey(1)), make_ensemble(ecfg).init(jax.random.PRNGKey(2)), norm, norm)
        steps_k, weights = args.K, "random (untrained)"
    scfg = SamplerConfig(horizon=ucfg.horizon, obs_dim=d, steps=steps_k)
    denoise, unet_params = denoiser(ucfg, params.unet, args.conv_impl, args.sample_dtype)  # same params under every conv_impl
    params = params._replace(unet=unet_params)  # cast once, here, when sampling in bfloat16
    sample = make_sampler(denoise, make_schedule(scfg.steps), scfg)
    pcfg = PlannerConfig(horizon=ucfg.horizon, nfe_per_plan=nfe_per_plan(scfg), chunk_fractions=tuple(args.fractions))
    norm = params.ensemble_normalizer
    _, u = predict(ecfg, params.ensemble, norm.normalize(o[:-1].reshape(-1, d)), norm.normalize(o[1:].reshape(-1, d)))
    return sample, scfg, ecfg, pcfg, params, np.asarray(u), count_params(params.unet), weights


def build_dt(args, env, o: np.ndarray):
    """(DT policy, DTParams, weights label) from --dt or a random-weight DT of the default size (normaliser fit on `o`)."""
    from jaxplan.training.dt import DTTrainConfig, init_dt_state, load_dt

    if args.dt:
        cfg, model, norm = load_dt(args.dt)
        weights = "trained"
    else:
        cfg = DTTrainConfig(env=args.env)
        model = init_dt_state(cfg).params
        norm = fit_normalizer("gaussian", o.reshape(-1, env.observation_size))
        weights = "random (untrained)"
    return make_dt_policy(cfg, TARGET_RETURNS[args.env][0]), DTParams(model, norm), weights


def run_in_pieces(env, policy, params, steps: int, chunk: int, seed: int):
    """(compile s, [(env steps, cumulative s)], final carry) of one B = 1 episode run `chunk` steps at a time."""
    start, advance = envs.make_stepper(env, policy, chunk)
    start, advance = jax.jit(start), jax.jit(advance)
    reset = jax.jit(jax.vmap(env.reset))

    def fresh(s):
        k1, k2 = jax.random.split(jax.random.PRNGKey(s))
        return start(params, reset(jax.random.split(k1, 1)), jax.random.split(k2, 1))

    t0 = time.perf_counter()
    jax.block_until_ready(advance(params, fresh(seed + 1000))[0])  # compile (another seed)
    compile_s = time.perf_counter() - t0
    carry = jax.block_until_ready(fresh(seed))
    curve, t0 = [(0, 0.0)], time.perf_counter()
    for i in range(steps // chunk):
        carry = jax.block_until_ready(advance(params, carry)[0])
        curve.append(((i + 1) * chunk, time.perf_counter() - t0))
    return compile_s, curve, carry


def run_whole(env, policy, params, batch: int, steps: int, seed: int, runs: int = 1):
    """(compile s, seconds of each timed run, result) of a `steps`-step rollout of `batch` episodes.

    Compiled ahead of time, so the first timed run is the program's first execution; `runs` > 1 times the
    same rollout again, which shows what that first execution costs beyond the later ones."""
    return envs.time_rollout(envs.make_rollout(env, policy, steps), batch, [jax.random.PRNGKey(seed)] * runs, params)


def plot_figure3(curves: dict, path: str, title: str) -> None:
    """Env steps against wall-clock seconds, one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for name, curve in curves.items():
        s, t = zip(*curve)
        ax.plot(t, s, label=name)
    ax.set_xlabel("wall-clock (s)")
    ax.set_ylabel("env steps")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="hopper", choices=envs.names())
    ap.add_argument("--diffuser", help="trained diffuser (workdir or export); random weights without it")
    ap.add_argument("--ensemble", help="trained ensemble; needed with --diffuser")
    ap.add_argument("--dt", help="trained Decision Transformer; random weights without it")
    ap.add_argument("--dim", type=positive_int, default=128, help="U-Net width for random weights (paper: 128)")
    ap.add_argument("--horizon", type=positive_int, default=100)
    ap.add_argument("--K", type=positive_int, default=100, help="diffusion steps for random weights")
    ap.add_argument("--delta", type=float, default=None, help="EA threshold; calibrated when absent")
    ap.add_argument("--target-saved", type=float, default=0.9)
    ap.add_argument("--fractions", type=float, nargs="+", default=[1 / 16, 1 / 8, 1 / 4, 1.0])
    ap.add_argument("--table-steps", type=positive_int, default=100, help="Table II: steps timed per method")
    ap.add_argument("--episode-steps", type=positive_int, default=1000)
    ap.add_argument("--dd-episode-steps", type=positive_int, default=None, help="DD's episode length (default --episode-steps)")
    ap.add_argument("--chunk", type=positive_int, default=20, help="steps per timed piece (Figure 3)")
    ap.add_argument("--episode-timing", default="both", choices=("both", "pieces", "whole"),
                    help="episodes run in --chunk pieces (Figure 3, Table II), as one call, or both (one call for EA only); "
                         "each way is one more compile")
    ap.add_argument("--batch", type=positive_int, nargs="*", default=[50, 1000])
    ap.add_argument("--timed-runs", type=positive_int, default=1,
                    help="timed runs of each batched and one-call episode rollout after its compile; the first is reported, "
                         "the rest show what its first execution cost")
    ap.add_argument("--batched-steps", type=positive_int, nargs="*", default=None, help="steps timed per --batch (default 20)")
    ap.add_argument("--parts", default="ea_episode,dd_episode,batched,dt",
                    help="what to measure, in this order: comma list of ea_episode, dd_episode, batched, dt, ea_host, dd_host, "
                         "ea_split (EA host episode, decision on the host CPU: jaxplan.planners.split)")
    ap.add_argument("--no-termination", action="store_true")
    ap.add_argument("--unroll-ls", action="store_true", help="env with LocomotionConfig.unroll_line_search=True")
    ap.add_argument("--fixed-newton", type=non_negative_int, default=0, help="env with LocomotionConfig.fixed_newton_iterations (0: MJX's while_loop)")
    ap.add_argument("--random-obs", help=".npy of random-action observations [T, B, obs_dim] for the random-weight normalisers "
                                         "(default: a 50-step MJX rollout of 32 episodes, compiled here)")
    ap.add_argument("--save-random-obs", help="write that rollout's observations to this .npy and exit")
    add_denoiser_flags(ap)  # --conv-impl, --sample-dtype
    ap.add_argument("--cpu-inline", action="store_true",
                    help="run XLA:CPU computations inline in the calling thread (jax_cpu_enable_async_dispatch=False): "
                         "the split episode's decision then needs no thread hand-off per step")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/timing")
    args = ap.parse_args(argv)
    if args.cpu_inline:  # before the CPU client exists
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    if bool(args.diffuser) != bool(args.ensemble):
        ap.error("--diffuser and --ensemble go together")
    parts = args.parts.split(",")
    known = ("ea_episode", "dd_episode", "batched", "dt", "dt_host", "ea_host", "dd_host", "ea_split")
    if set(parts) - set(known):
        ap.error(f"unknown --parts {sorted(set(parts) - set(known))}; valid: {list(known)}")
    if any(n % args.chunk for n in (args.episode_steps, args.table_steps, args.dd_episode_steps or args.chunk)):
        ap.error("--episode-steps, --dd-episode-steps and --table-steps must be multiples of --chunk")
    batched_steps = args.batched_steps or [20] * len(args.batch)
    if len(batched_steps) != len(args.batch):
        ap.error("--batched-steps needs one value per --batch")
    if args.save_random_obs:
        np.save(args.save_random_obs, random_obs(envs.make(args.env, terminate_when_unhealthy=False, episode_length=None)))
        print(f"wrote {args.save_random_obs}")
        return 0
    os.makedirs(args.out, exist_ok=True)

    terminate = bool(args.diffuser) and not args.no_termination
    env = envs.make(args.env, terminate_when_unhealthy=terminate, episode_length=None, unroll_line_search=args.unroll_ls,
                     fixed_newton_iterations=args.fixed_newton or None)
    dev = device_name()
    o = normalizer_obs(args, env)  # once: the planners' and DT's random-weight normalisers (and u) share it
    sample, scfg, ecfg, pcfg, params, u, n_params, weights = build_planner_parts(args, env, o)
    dt_parts = functools.cache(lambda: build_dt(args, env, o))  # built once for the dt and dt_host parts
    if args.delta is None and not set(parts) <= {"dt", "dt_host"}:  # DT alone needs no threshold (session 50 lost 57 s to this)
        ea_pol = make_planner(sample, ecfg, pcfg.replace(chunk_fractions=(1.0,)))
        t0 = time.perf_counter()
        delta, saved = calibrate_by_rollout(env, ea_pol, params, delta_grid(u, 12), args.target_saved, seed=args.seed + 7)
        print(f"calibrated delta {delta:.5g} for {args.target_saved:.0%} saved NFE ({time.perf_counter() - t0:.0f} s)", flush=True)
    else:
        delta = args.delta  # None with --parts dt: no EA runs
    dd = make_planner(sample, ecfg, pcfg.replace(method="dd", chunk_fractions=(1.0,)))
    ea = make_planner(sample, ecfg, pcfg, delta=delta) if delta is not None else None
    variant = {"sample_dtype": args.sample_dtype, "conv_impl": args.conv_impl}  # how the denoiser ran, in every row
    meta = {"env": args.env, "device": dev, "weights": weights, "unet_params": n_params, "delta": delta,
            "git_commit": git_commit(), "command": command_line(), "jax": jax.__version__,
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "cpu_async_dispatch": bool(jax.config.values["jax_cpu_enable_async_dispatch"]), **variant}
    out = {"table2": [], "episode": [], "batched": []}
    curves: dict = {}
    host_steps: dict = {}  # per-step wall-clock of each host episode (ms): whole step and its policy call

    def save() -> None:
        for key, name in (("episode", "episode_timing"), ("batched", "batched_timing"), ("table2", "table2")):
            with open(os.path.join(args.out, name + ".json"), "w") as f:
                json.dump(out[key], f, indent=1)
        with open(os.path.join(args.out, "timing_meta.json"), "w") as f:
            json.dump({**meta, "figure3_curves": curves, "host_step_ms": host_steps}, f, indent=1)
        with open(os.path.join(args.out, "timing.md"), "w") as f:
            f.write(markdown(out, meta))
        if curves:
            plot_figure3(curves, os.path.join(args.out, "figure3.png"), f"{args.env}, one episode, {dev}, {weights} weights")

    def part_dt() -> None:  # Table II's DT row (DD's and EA's come from their episodes)
        dt_pol, dt_params, dt_weights = dt_parts()
        comp, curve, _ = run_in_pieces(RewardInObs(env), dt_pol, dt_params, args.table_steps, args.chunk, args.seed)
        out["table2"].append({"env": args.env, "method": "dt", "steps": args.table_steps, "seconds": curve[-1][1],
                              "compile_seconds": comp, "weights": dt_weights, "device": dev})
        print(json.dumps(out["table2"][-1]), flush=True)

    def part_dt_host() -> None:  # Table II's DT row in the paper's setting: MuJoCo C on the host, DT jitted on the device
        from jaxplan.envs.host import make_gym_env, run_host_episode

        dt_pol, dt_params, dt_weights = dt_parts()
        r = run_host_episode(make_gym_env(args.env, terminate_when_unhealthy=terminate), dt_pol, dt_params,
                             args.table_steps, args.seed, reward_in_obs=True)
        out["table2"].append({"env": args.env, "method": "dt", "steps": r.length, "seconds": r.seconds,
                              "compile_seconds": r.compile_seconds, "weights": dt_weights, "device": dev,
                              "env_backend": "mujoco-c (host)", "host_cpu": cpu_name(),
                              "median_step_seconds": float(np.median(r.step_seconds)),
                              "median_act_seconds": float(np.median(r.act_seconds))})
        print(json.dumps(out["table2"][-1]), flush=True)

    def episode(name: str, pol, steps: int) -> None:
        row = {"env": args.env, "method": name, "steps": steps, "unet_params": n_params, "device": dev, **variant}
        if args.episode_timing in ("pieces", "both"):
            comp, curve, carry = run_in_pieces(env, pol, params, steps, args.chunk, args.seed)
            curves[name] = curve
            ps = carry.policy_state
            row = dict(row, seconds=curve[-1][1], compile_seconds=comp, replans=int(ps.replans[0]),
                       timed_as=f"pieces of {args.chunk} steps", saved_nfe=float(saved_nfe(ps)[0]),
                       episode_length=int(carry.lengths[0]))
            out["episode"].append(row)
            t100 = dict(curve).get(args.table_steps)
            if t100 is not None:  # Table II: the first table_steps steps of this episode
                out["table2"].append({"env": args.env, "method": name, "steps": args.table_steps, "seconds": t100,
                                      "compile_seconds": comp, "weights": weights, "device": dev, "saved_nfe": row["saved_nfe"]})
            print(json.dumps(row), flush=True)
            save()
        if args.episode_timing == "whole" or (args.episode_timing == "both" and name == "ensemble_action"):
            comp, secs, res = run_whole(env, pol, params, 1, steps, args.seed, args.timed_runs)
            row = dict(row, seconds=secs[0], run_seconds=secs, compile_seconds=comp, replans=int(res.policy_state.replans[0]), timed_as="one call",
                       saved_nfe=float(saved_nfe(res.policy_state)[0]), episode_length=int(res.lengths[0]))
            out["episode"].append(row)
            print(json.dumps(row), flush=True)

    def part_batched() -> None:
        for b, steps in zip(args.batch, batched_steps):
            for name, pol in (("dd", dd), ("ensemble_action", ea)):
                comp, secs, res = run_whole(env, pol, params, b, steps, args.seed, args.timed_runs)
                ps = res.policy_state
                row = {"env": args.env, "B": b, "method": name, "seconds_per_step": secs[0] / steps, "run_seconds": secs, "saved_nfe": float(np.mean(np.asarray(saved_nfe(ps)))),
                       # one call = one batched denoiser evaluation (both guidance passes); rows count examples
                       "denoiser_calls": int(ps.sampler_calls) * scfg.steps,
                       "denoiser_rows": int(ps.sampler_rows) * pcfg.nfe_per_plan,
                       "steps": steps, "compile_seconds": comp, "device": dev, **variant}
                out["batched"].append(row)
                print(json.dumps(row), flush=True)
                save()

    def host_episode(name: str, pol, steps: int) -> None:  # B = 1 with MuJoCo C on the host
        from jaxplan.envs.host import make_gym_env, run_host_episode

        gym_env = make_gym_env(args.env, terminate_when_unhealthy=terminate)
        if pol is None:  # EA split: decision on the host CPU, sampler on the device
            from jaxplan.planners.split import make_split_planner, run_split_episode

            r = run_split_episode(gym_env, make_split_planner(sample, ecfg, pcfg), params, delta, steps, args.seed)
            timed_as = "host env, decision on the host CPU, sampler on the device"
        else:
            r = run_host_episode(gym_env, pol, params, steps, args.seed)
            timed_as = "host env, one jitted policy call per step"
        ps = r.policy_state
        row = {"env": args.env, "method": name, "steps": steps, "seconds": r.seconds, "compile_seconds": r.compile_seconds,
               "replans": int(ps.replans[0]), "unet_params": n_params, "device": dev, "env_backend": "mujoco-c (host)",
               **variant,
               "host_cpu": cpu_name(), "timed_as": timed_as,
               "saved_nfe": float(saved_nfe(ps)[0]), "episode_length": r.length, "episode_return": r.returns,
               "normalized_return": float(envs.normalized_score(args.env, r.returns)),
               "median_step_seconds": float(np.median(r.step_seconds)),
               "median_act_seconds": float(np.median(r.act_seconds))}
        out["episode"].append(row)
        cum = np.cumsum(r.step_seconds)
        curves[f"{name} (host env)"] = [(0, 0.0)] + [(i, float(cum[i - 1])) for i in range(args.chunk, r.length + 1, args.chunk)]
        host_steps[name] = {"step": np.round(r.step_seconds * 1e3, 4).tolist(), "policy_call": np.round(r.act_seconds * 1e3, 4).tolist()}
        print(json.dumps(row), flush=True)

    run_part = {
        "ea_episode": lambda: episode("ensemble_action", ea, args.episode_steps),
        "dd_episode": lambda: episode("dd", dd, args.dd_episode_steps or args.episode_steps),
        "batched": part_batched,
        "dt": part_dt,
        "dt_host": part_dt_host,
        "ea_host": lambda: host_episode("ensemble_action", ea, args.episode_steps),
        "dd_host": lambda: host_episode("dd", dd, args.dd_episode_steps or args.episode_steps),
        "ea_split": lambda: host_episode("ensemble_action_split", None, args.episode_steps),
    }
    for part in parts:
        run_part[part]()
        save()
    save()
    print(markdown(out, meta))
    return 0


def markdown(out: dict, meta: dict) -> str:
    """Tables of the three measurements."""
    lines = [f"{meta['env']} on {meta['device']}, {meta['weights']} weights, U-Net {meta['unet_params']:,} params "
             f"(sampled in {meta.get('sample_dtype', 'float32')}, {meta.get('conv_impl', 'xla')} convolutions), "
             + (f"EA delta {meta['delta']:.5g}." if meta["delta"] is not None else "no EA run."), ""]
    if out["table2"]:
        lines += [f"| Table II: {out['table2'][0]['steps']} steps, B = 1 | env | seconds | compile s | saved NFE |", "|---|---|---|---|---|"]
        lines += [f"| {r['method']} | {r.get('env_backend', 'mjx')} | {r['seconds']:.3f} | {r['compile_seconds']:.1f} | "
                  f"{r.get('saved_nfe', float('nan')):.3f} |" for r in out["table2"]]
        lines.append("")
    if out["episode"]:
        lines += ["| episode, B = 1 | steps | seconds | timed as | replans | saved NFE | compile s | median step ms (policy call) |",
                  "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r['method']} | {r['steps']} | {r['seconds']:.2f} | {r['timed_as']} | {r['replans']} | {r['saved_nfe']:.3f} | {r['compile_seconds']:.1f} | "
                  + (f"{r['median_step_seconds'] * 1e3:.3f} ({r['median_act_seconds'] * 1e3:.3f})" if "median_act_seconds" in r else "-") + " |"
                  for r in out["episode"]]
        later = [r for r in out["episode"] if len(r.get("run_seconds", ())) > 1]
        if later:
            lines += ["", "| episode, B = 1 | seconds of the later timed runs of the one call (the first is above) |", "|---|---|"]
            lines += [f"| {r['method']} | {', '.join(f'{t:.3f}' for t in r['run_seconds'][1:])} |" for r in later]
        lines.append("")
    if out["batched"]:
        lines += ["| B | method | s / env step | EA/DD | 1.5(1-saved)+0.02 | saved NFE | denoiser calls | compile s |", "|---|---|---|---|---|---|---|---|"]
        for r in out["batched"]:
            dd = next((x for x in out["batched"] if x["B"] == r["B"] and x["method"] == "dd"), None)
            ratio = f"{r['seconds_per_step'] / dd['seconds_per_step']:.3f}" if dd else "-"
            lines.append(f"| {r['B']} | {r['method']} | {r['seconds_per_step']:.4g} | {ratio} | {1.5 * (1 - r['saved_nfe']) + 0.02:.3f} | "
                         f"{r['saved_nfe']:.3f} | {r['denoiser_calls']:,} | {r['compile_seconds']:.1f} |")
        later = [(r["B"], r["method"], [t / r["steps"] for t in r["run_seconds"][1:]]) for r in out["batched"] if len(r.get("run_seconds", ())) > 1]
        if later:
            lines += ["", "| B | method | s / env step of the later timed runs (the first is above) |", "|---|---|---|"]
            lines += [f"| {b} | {m} | {', '.join(f'{t:.4g}' for t in ts)} |" for b, m, ts in later]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
