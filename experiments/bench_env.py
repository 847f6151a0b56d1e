"""Benchmark: env-steps/s of the batched MJX env vs Gymnasium's CPU env in a Python loop.

Usage: python experiments/bench_env.py [--env hopper] [--batch 1 64 1024 8192] [--steps 1000]
       [--impl jax warp] [--ls-iterations 8 0] [--unroll-ls] [--fixed-newton 0 8] [--repeats 2] [--no-gym] [--out DIR] [--tag NAME]
Writes a JSON list and a markdown table (with the device each row ran on) to --out.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

import jaxplan.envs as envs
from jaxplan.cli import non_negative_int, positive_int
from jaxplan.provenance import cpu_name, device_name


def bench_mjx(name: str, batch: int, steps: int, repeats: int = 2, **env_overrides) -> dict:
    """Steps/s of `steps` jitted, vmapped env steps with uniform random actions (the best of `repeats` runs).

    The rollout is compiled ahead of time (`run.compile`), so no warm-up rollout is spent and the first
    timed run is the program's first execution; every run's seconds are kept (`run_seconds`)."""
    env = envs.make(name, episode_length=None, **env_overrides)
    pol = envs.per_episode_policy(
        lambda p, o, k: jax.random.uniform(k, (env.action_size,), minval=-1.0, maxval=1.0)
    )
    run = envs.make_rollout(env, pol, steps)
    compile_s, seconds, _ = envs.time_rollout(run, batch, [jax.random.PRNGKey(r + 1) for r in range(repeats)])
    best = min(seconds)
    return {
        "env": name, "impl": "mjx" if env.config.impl == "jax" else "mjx-warp", "B": batch, "steps": steps, "seconds": best, "run_seconds": seconds,
        "steps_per_s": batch * steps / best, "compile_s": compile_s, "device": device_name(),
        "ls_iterations": int(env.mj_model.opt.ls_iterations), "solver_iterations": int(env.mj_model.opt.iterations),
        "xla_flags": os.environ.get("XLA_FLAGS", ""), "unroll_line_search": bool(env.config.unroll_line_search),
        "fixed_newton_iterations": env.config.fixed_newton_iterations,
        "rk4_unroll": env.rk4_unroll if env.config.impl == "jax" else None,
    }


def bench_gymnasium(name: str, steps: int) -> dict:
    """Steps/s of one Gymnasium v4 env stepped in a Python loop (resets on termination)."""
    import gymnasium as gym

    from jaxplan.envs.host import GYMNASIUM_IDS

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = gym.make(GYMNASIUM_IDS[name])  # with its wrappers, as a user steps it
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, g.action_space.shape[0]))
    g.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = g.step(a)
        if term or trunc:
            g.reset()
    sec = time.perf_counter() - t0
    return {"env": name, "impl": "gymnasium-cpu", "B": 1, "steps": steps, "seconds": sec,
            "steps_per_s": steps / sec, "run_seconds": [sec], "compile_s": 0.0, "device": cpu_name()}


def main(argv=None) -> int:
    """Time every configuration asked for; write the JSON and the table after each row."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", nargs="+", default=["hopper"], choices=envs.names())
    ap.add_argument("--batch", type=positive_int, nargs="+", default=[1, 64, 1024, 8192])
    ap.add_argument("--steps", type=positive_int, default=1000, help="env steps per timed rollout")
    ap.add_argument("--repeats", type=positive_int, default=2, help="timed runs per MJX row (the best is reported)")
    ap.add_argument("--gym-steps", type=positive_int, default=20000)
    ap.add_argument("--out", default="out/bench_env")
    ap.add_argument("--ls-iterations", type=non_negative_int, nargs="+", default=[8],
                    help="line-search caps to time (0: the XML's own, 50)")
    ap.add_argument("--unroll-ls", action="store_true", help="LocomotionConfig.unroll_line_search=True")
    ap.add_argument("--fixed-newton", type=non_negative_int, nargs="+", default=[0],
                    help="LocomotionConfig.fixed_newton_iterations values to time (0: MJX's while_loop)")
    ap.add_argument("--rk4-unroll", type=non_negative_int, nargs="+", default=[0],
                    help="LocomotionConfig.rk4_unroll values (0: the default, 1, the rolled loop; 3 is MJX's own)")
    ap.add_argument("--impl", nargs="+", default=["jax"], choices=envs.IMPLS,
                    help="MJX's physics code to time: jax (XLA) and/or warp (MuJoCo Warp's kernels; needs warp-lang)")
    ap.add_argument("--no-gym", action="store_true", help="skip the Gymnasium CPU row")
    ap.add_argument("--tag", default="", help="suffix of the output file names")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    rows = []
    stem = os.path.join(args.out, "bench_env" + (f"_{args.tag}" if args.tag else ""))

    def write():  # after every row, so a run cut short keeps what it measured
        with open(stem + ".json", "w") as f:
            json.dump(rows, f, indent=1)
        lines = ["| env | implementation | ls iters | unrolled ls | fixed Newton | RK4 unroll | B | env-steps/s | first run s | compile s | device |",
                 "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['env']} | {r['impl']} | {r.get('ls_iterations', '-')} | {r.get('unroll_line_search', '-')} | "
                         f"{r.get('fixed_newton_iterations') or '-'} | {r.get('rk4_unroll', '-')} | {r['B']} | "
                         f"{r['steps_per_s']:,.0f} | {r['run_seconds'][0]:.3f} | {r['compile_s']:.1f} | {r['device']} |")
        with open(stem + ".md", "w") as f:
            f.write("\n".join(lines) + "\n")
        return "\n".join(lines)

    for name in args.env:
        if not args.no_gym:
            try:
                rows.append(bench_gymnasium(name, args.gym_steps))
                print(rows[-1], flush=True)
            except ImportError as e:  # e.g. a GPU image without gymnasium's rendering deps
                print(f"skipping the Gymnasium CPU row: {e}", flush=True)
        for impl in args.impl:
            # The XLA-only options are left at their defaults for warp (they patch MJX's XLA code).
            jax_opts = [(f, r) for f in args.fixed_newton for r in args.rk4_unroll] if impl == "jax" else [(0, 0)]
            for ls in args.ls_iterations:
                for fixed, rk4 in jax_opts:
                    for b in args.batch:
                        warp = {"naconmax": 16 * b} if impl == "warp" else {}  # Warp's contact pool: the whole batch's
                        rows.append(bench_mjx(name, b, args.steps, args.repeats, impl=impl, **warp, ls_iterations=ls or None,
                                              unroll_line_search=args.unroll_ls and impl == "jax",
                                              fixed_newton_iterations=fixed or None, rk4_unroll=rk4 or None))
                        print(rows[-1], flush=True)
                        write()
    print(write())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
