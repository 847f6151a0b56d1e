"""Watch Ensemble Action episodes step by step: u, replans and plan age up to where each episode ends.

  python experiments/episode_trace.py --env hopper \\
      --diffuser jaxplan/assets/models/hopper-medium-expert/diffuser_dim32.msgpack \\
      --ensemble jaxplan/assets/models/hopper-medium-expert/ensemble_nll.msgpack --delta 0.01 \\
      --episodes 4 --steps 1000 --out out/episode_trace

The rollout is make_rollout's own (`make_stepper` advanced one step at a time, the same keys and
initial states as `make_rollout(...)(PRNGKey(seed), episodes)`), so a traced episode is an
evaluated one. After every step it records each episode's uncertainty u (of the action just
taken), whether it replanned, and the age of its plan (steps since that plan was sampled).
Reported: each episode's length, return and how it ended, and for the episodes that fell
(terminated before --steps) the last --window steps before the fall: replans, the oldest plan
age and the largest u over delta; beside them the same figures over every --window-step stretch
of the episodes' steps that did not precede a fall. Writes episode_trace.json and .png.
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
from jaxplan.cli import add_target_return_flag, positive_int, run_with_bar
from jaxplan.envs.rollout import make_stepper
from jaxplan.planners.build import load_models, planner_from_models
from jaxplan.provenance import model_sha256, run_meta


def trace(env_name: str, models, delta: float, episodes: int, steps: int, seed: int,
          target_return: float = 0.9, progress=None) -> dict[str, np.ndarray]:
    """[steps, B] arrays u, replanned, age, active (at the step's start) and reward, from one EA rollout
    conditioned on `target_return`; `progress(1)` after every step (`jaxplan.cli.run_with_bar`'s bar)."""
    env = envs.make(env_name)
    policy, params = planner_from_models(models, "ensemble_action", delta=delta, target_return=target_return)
    start, advance = make_stepper(env, policy, 1)
    start, advance = jax.jit(start), jax.jit(advance)
    reset_key, run_key = jax.random.split(jax.random.PRNGKey(seed))  # make_rollout's, without repeats or padding
    carry = start(params, jax.jit(jax.vmap(env.reset))(jax.random.split(reset_key, episodes)),
                  jax.random.split(run_key, episodes))
    out = {k: [] for k in ("u", "replanned", "age", "active", "reward")}
    replans, ret = np.zeros(episodes, np.int64), np.zeros(episodes)
    for t in range(steps):
        active = np.asarray(carry.active)
        if not active.any():
            break
        carry, _ = advance(params, carry)
        ps = carry.policy_state
        now = np.asarray(ps.replans)
        new_ret = np.asarray(carry.returns)
        out["u"].append(np.asarray(ps.last_u))
        out["replanned"].append((now > replans) & active)
        out["age"].append(np.asarray(ps.index) - 2)  # index: the next target's position; 1 + 1 on a fresh plan's first step
        out["active"].append(active)
        out["reward"].append(new_ret - ret)
        replans, ret = now, new_ret
        if progress is not None:
            progress(1)
    result = {k: np.stack(v) for k, v in out.items()}
    result["lengths"] = np.asarray(carry.lengths)
    result["returns"] = np.asarray(carry.returns)
    result["terminated"] = np.asarray(carry.env_state.info["terminated"]) > 0
    return result


def windows(tr: dict[str, np.ndarray], delta: float, window: int) -> dict:
    """The last `window` steps before each fall, beside every other `window`-step stretch of live steps."""
    def stats(ep: int, lo: int, hi: int) -> dict:
        sl = slice(lo, hi)
        return {"replans": int(tr["replanned"][sl, ep].sum()), "max_age": int(tr["age"][sl, ep].max()),
                "max_u_over_delta": float(tr["u"][sl, ep].max() / delta) if delta > 0 else None}

    falls, others = [], []
    for ep in range(tr["u"].shape[1]):
        n = int(tr["lengths"][ep])
        if tr["terminated"][ep] and n >= 1:
            falls.append({"episode": ep, "length": n, **stats(ep, max(0, n - window), n)})
        stop = n - window if tr["terminated"][ep] else n  # stretches that end before the last `window` steps
        others += [stats(ep, lo, lo + window) for lo in range(0, stop - window + 1, window)]
    mean = lambda rows, k: float(np.mean([r[k] for r in rows])) if rows and rows[0][k] is not None else None  # noqa: E731
    return {"falls": falls, "other_stretches": len(others),
            "other_mean": {k: mean(others, k) for k in ("replans", "max_age", "max_u_over_delta")},
            "falls_mean": {k: mean(falls, k) for k in ("replans", "max_age", "max_u_over_delta")}}


def plot(tr: dict[str, np.ndarray], delta: float, title: str, path: str) -> None:
    """One panel per episode: u over time (log), delta, the replans and where it ended."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    b = tr["u"].shape[1]
    fig, axes = plt.subplots(b, 1, figsize=(11, 1.9 * b + 0.6), sharex=True, squeeze=False)
    for ep, ax in enumerate(axes[:, 0]):
        n = int(tr["lengths"][ep])
        t = np.arange(n)
        ax.semilogy(t, np.maximum(tr["u"][:n, ep], 1e-8), lw=0.7, color="C1", label="u")
        ax.axhline(delta, color="k", lw=0.8, ls="--", label="delta")
        r = np.flatnonzero(tr["replanned"][:n, ep])
        ax.plot(r, np.full(r.shape, delta), "|", color="C0", ms=6, label="replan")
        end = "fell" if tr["terminated"][ep] else "ran out of steps"
        ax.set_ylabel(f"ep {ep}", fontsize=8)
        ax.set_title(f"episode {ep}: {n} steps, {end}, {int(tr['replanned'][:n, ep].sum())} replans", fontsize=8, loc="left")
    axes[0, 0].legend(fontsize=7, loc="upper right", ncol=3)
    axes[-1, 0].set_xlabel("env step")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    """Traces --episodes EA episodes and writes what preceded each fall."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, choices=envs.names())
    p.add_argument("--diffuser", required=True, help="exported diffuser (or training workdir)")
    p.add_argument("--ensemble", required=True, help="exported ensemble (or training workdir)")
    p.add_argument("--delta", type=float, required=True, help="EA's threshold")
    p.add_argument("--episodes", type=positive_int, default=4)
    p.add_argument("--steps", type=positive_int, default=1000)
    p.add_argument("--window", type=positive_int, default=20, help="steps before a fall to look at")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--out", default="out/episode_trace")
    add_target_return_flag(p)
    args = p.parse_args(argv)
    if not args.delta >= 0:
        p.error(f"--delta must be >= 0, got {args.delta}")
    models = load_models(args.diffuser, args.ensemble, env=args.env)
    tr = run_with_bar(trace, (args.env, models, args.delta, args.episodes, args.steps, args.seed, args.target_return),
                      args.steps, "EA steps", not args.no_progress)
    score = envs.normalized_score(args.env, tr["returns"])
    summary = windows(tr, args.delta, args.window)
    row = {"lengths": tr["lengths"].tolist(), "normalized_returns": score.tolist(), "terminated": tr["terminated"].tolist(),
           "replans": tr["replanned"].sum(axis=0).tolist(), "window": args.window, **summary}
    os.makedirs(args.out, exist_ok=True)
    plot(tr, args.delta, f"{args.env}, EA at delta {args.delta}", os.path.join(args.out, "episode_trace.png"))
    meta = run_meta(args=vars(args), model_sha256=model_sha256(diffuser=args.diffuser, ensemble=args.ensemble))
    with open(os.path.join(args.out, "episode_trace.json"), "w") as f:
        json.dump({"meta": meta, "rows": [row],
                   "per_step": {k: tr[k].tolist() for k in ("u", "replanned", "age", "active")}}, f)
    for ep in range(args.episodes):
        print(f"episode {ep}: {tr['lengths'][ep]} steps, normalized {score[ep]:.1f}, "
              f"{'fell' if tr['terminated'][ep] else 'not terminated'}, {row['replans'][ep]} replans")
    fm, om = summary["falls_mean"], summary["other_mean"]
    print(f"last {args.window} steps before the {len(summary['falls'])} falls: replans {fm['replans']}, oldest plan "
          f"{fm['max_age']}, max u / delta {fm['max_u_over_delta']}")
    print(f"the {summary['other_stretches']} other {args.window}-step stretches: replans {om['replans']}, oldest plan "
          f"{om['max_age']}, max u / delta {om['max_u_over_delta']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
