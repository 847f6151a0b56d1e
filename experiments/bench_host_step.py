"""Benchmark: what one B = 1 step of the host-env episode costs, piece by piece.

`jaxplan.envs.host.run_host_episode` steps MuJoCo C on the host and calls the jitted planner
once per step. Its per-step time (session 13, H100: 3.0 ms median for EA without a plan, 90 ms
with one) is taken apart here, each piece timed alone as the median of --repeats calls, each
call blocked on its result as the episode loop does:

  - dispatch: a jitted no-op over the step's own arguments (params pytree, planner state, obs,
    key, step index) returning an action: argument flattening, launch, the action's copy back;
  - ensemble: the inverse-dynamics ensemble's forward on one (obs, next obs) pair;
  - ea_no_plan: Ensemble Action's whole step when no episode needs a plan (delta = inf, a
    fresh plan): two ensemble passes, the "any episode needs a plan" conditional, bookkeeping;
  - plan: DD's step, which samples a plan every call (K denoiser calls of 2 rows, guided);
  - split_decide: `jaxplan.planners.split`'s decision with the ensemble on the host CPU (the
    split episode's whole planless step but for the env); split_decide_cold: the same with the
    caches flushed before each call (64 MB read, untimed), the weights read from memory again;
    split_decide_after_gym: the same right after an untimed Gymnasium step, the episode's own
    pattern (session 45, H200 host: the episode's decisions took 0.45-0.53 ms median, this piece
    0.227 ms against 0.217 back to back, so the env step between them does not explain the gap);
    split_replan: its sampler call on the default device with the plan's copy back to the CPU;
  - gym: one Gymnasium Hopper-v4 step (MuJoCo C).
--pieces times a subset (the split ones alone skip compiling the one-jitted EA and DD steps).

Random weights (as experiments/timing.py): the timings are real, the returns are not.
GPU:  python experiments/bench_host_step.py --out DIR
CPU:  python experiments/bench_host_step.py --out DIR --dim 8 --K 3 --horizon 8
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import timing  # noqa: E402  (its network builder: same random-weight setup as the episode timings)

import jaxplan.envs as envs  # noqa: E402
from jaxplan.cli import add_denoiser_flags, denoiser_options, positive_int  # noqa: E402
from jaxplan.envs.host import make_gym_env  # noqa: E402
from jaxplan.nets import predict  # noqa: E402
from jaxplan.planners import make_planner  # noqa: E402
from jaxplan.planners.split import make_split_planner  # noqa: E402
from jaxplan.provenance import command_line, device_name, git_commit  # noqa: E402


PIECES = ("dispatch", "ensemble", "ea_no_plan", "plan", "split_decide", "split_decide_cold", "split_decide_after_gym",
          "split_replan", "gym")


def _piece_list(text: str) -> tuple[str, ...]:
    """--pieces: names from PIECES, comma-separated, in PIECES' order."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = sorted(set(names) - set(PIECES))
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown piece(s) {bad or text!r}; choose from {','.join(PIECES)}")
    return tuple(n for n in PIECES if n in names)


def median_ms(fn: Callable[[], Any], repeats: int, before: Callable[[], Any] | None = None) -> float:
    """Median wall-clock milliseconds of `fn()` with its result copied to the host, after a warm-up;
    `before()`, if given, runs untimed ahead of every call."""
    np.asarray(jax.tree.leaves(fn())[0])
    times = []
    for _ in range(repeats):
        if before is not None:
            before()
        t0 = time.perf_counter()
        np.asarray(jax.tree.leaves(fn())[0])
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    """Times each piece and writes bench_host_step.json and .md to --out."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--env", default="hopper", choices=envs.names())
    ap.add_argument("--dim", type=positive_int, default=128, help="U-Net width (paper: 128)")
    ap.add_argument("--horizon", type=positive_int, default=100)
    ap.add_argument("--K", type=positive_int, default=100, help="diffusion steps")
    ap.add_argument("--repeats", type=positive_int, default=200, help="timed calls per piece (the plan piece: a tenth)")
    add_denoiser_flags(ap)  # --conv-impl, --sample-dtype (timing.build_planner_parts reads both)
    ap.add_argument("--random-obs", help="timing.py --save-random-obs file (spares an MJX rollout's compile)")
    ap.add_argument("--pieces", type=_piece_list, default=PIECES, help="comma-separated subset of: " + ",".join(PIECES))
    args = ap.parse_args(argv)
    env = envs.make(args.env, terminate_when_unhealthy=False, episode_length=None)
    parts_args = argparse.Namespace(random_obs=args.random_obs, diffuser=None, horizon=args.horizon, dim=args.dim,
                                    K=args.K, fractions=[1.0], **denoiser_options(args))
    sample, _, ecfg, pcfg, params, _, n_params, _ = timing.build_planner_parts(parts_args, env)
    gym_env = make_gym_env(args.env, terminate_when_unhealthy=False)
    obs0, _ = gym_env.reset(seed=0)
    obs = np.asarray(obs0, np.float32)[None]
    key, live = jax.random.PRNGKey(0), jnp.ones((1,), bool)
    norm = params.ensemble_normalizer
    r, plan_repeats = args.repeats, max(1, args.repeats // 10)

    def one_jitted() -> dict[str, Callable[[], float]]:
        """The one-jitted host episode's pieces: its whole step and what it is made of."""
        ea = make_planner(sample, ecfg, pcfg, delta=float("inf"))
        # A state holding a fresh plan (index 1 of H), so EA's next step needs none.
        st = jax.jit(ea.step)(params, jax.jit(ea.init)(params, obs, key[None]), obs, live, key[None])[1]
        dd = make_planner(sample, ecfg, pcfg.replace(method="dd"))
        noop = jax.jit(lambda p, s, o, k, t: (jnp.zeros((1, env.action_size)), s))
        ens = jax.jit(lambda p, o: predict(ecfg, p, norm.normalize(o), norm.normalize(o)))
        ea_step = jax.jit(lambda p, s, o, k: ea.step(p, s, o, live, k[None]))
        dd_step = jax.jit(lambda p, s, o, k: dd.step(p, s, o, live, k[None]))

        def ea_no_plan() -> float:
            if int(ea_step(params, st, obs, key)[1].replans[0]) != int(st.replans[0]):
                raise SystemExit("the EA step from a fresh plan replanned; the no-plan timing would be wrong")
            return median_ms(lambda: ea_step(params, st, obs, key), r)

        return {
            "dispatch": lambda: median_ms(lambda: noop(params, st, obs, key, np.int32(3)), r),
            "ensemble": lambda: median_ms(lambda: ens(params.ensemble, obs), r),
            "ea_no_plan": ea_no_plan,
            "plan": lambda: median_ms(lambda: dd_step(params, st, obs, key), plan_repeats),
        }

    split = make_split_planner(sample, ecfg, pcfg)
    cpu = split.decide_device
    ens_cpu, norm_cpu = jax.device_put(params.ensemble, cpu), jax.device_put(norm, cpu)
    unet_acc = jax.device_put(params.unet, split.plan_device)
    dnorm_acc = jax.device_put(params.diffuser_normalizer, split.plan_device)
    # The decision's cost does not depend on the plan's values (no data-dependent branch): a plan of
    # the current observation, repeated, spares compiling a sampler for the split pieces.
    plan_cpu = jax.device_put(np.broadcast_to(obs, (1, args.horizon, obs.shape[1])).copy(), cpu)
    index = np.full((1,), 2, np.int32)
    flush = np.ones(16 * 2**20, np.float32)  # 64 MB, past the last-level caches of the CPUs used so far

    def evict():
        return float(flush.sum())

    def gym_step():
        gym_env.step(np.zeros(env.action_size))
        return np.zeros(1)

    def decide():
        return split.decide(ens_cpu, norm_cpu, obs, plan_cpu, index)

    timers = {
        "split_decide": lambda: median_ms(decide, r),
        # the same after reading 64 MB, which evicts the ensemble's weights (5.5 MB) from the caches
        "split_decide_cold": lambda: median_ms(decide, r, evict),
        "split_decide_after_gym": lambda: median_ms(decide, r, gym_step),
        "split_replan": lambda: median_ms(
            lambda: jax.device_put(split.replan(unet_acc, dnorm_acc, key, np.int32(3), obs), cpu), plan_repeats),
        "gym": lambda: median_ms(gym_step, r),
    }
    if set(args.pieces) & {"dispatch", "ensemble", "ea_no_plan", "plan"}:
        timers.update(one_jitted())
    pieces = {name: timers[name]() for name in args.pieces}
    result = {"env": args.env, "device": device_name(), "unet_params": n_params, **denoiser_options(args),
              "K": args.K, "median_ms": pieces, "jax": jax.__version__, "xla_flags": os.environ.get("XLA_FLAGS", ""),
              "git_commit": git_commit(), "command": command_line()}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "bench_host_step.json"), "w") as f:
        json.dump(result, f, indent=1)
    lines = [f"{args.env} B = 1 on {result['device']}, U-Net {n_params:,} params (K = {args.K}, {args.sample_dtype}, {args.conv_impl} convolutions).", "",
             "| piece of one host-env step | median ms |", "|---|---|"]
    lines += [f"| {k} | {v:.3f} |" for k, v in pieces.items()]
    md = "\n".join(lines) + "\n"
    with open(os.path.join(args.out, "bench_host_step.md"), "w") as f:
        f.write(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
