"""How good are a trained diffuser's plans, one step ahead, before any episode is run?

  python experiments/plan_quality.py --env hopper \\
      --diffuser jaxplan/assets/models/hopper-medium/diffuser_dim32.msgpack \\
      --ensemble jaxplan/assets/models/hopper-medium/ensemble_nll.msgpack \\
      --dataset .data/hopper-medium.hdf5 --out out/plan_quality

From dataset states s_t (never an episode's last), the diffuser plans H states conditioned on
`--target-return`, as the planner does; the ensemble turns (s_t, plan[1]) into the action the
planner would take. Reported against the dataset's own step (s_t, s_{t+1}, a_t): the planned
next state's error in units of the dataset's per-dimension std, beside the size of the data's own
step (the error of planning "stay where you are"); the action error of the plan's action and of
the ensemble on the true next state (the ensemble's own share); and the ensemble's uncertainty u
on plan steps against data steps (what Ensemble Action compares with delta). A return-conditioned
plan need not follow the data, so these are diagnostics, not scores: a diffuser whose planned
next state misses by more than the data moves in a step, and whose actions miss by several times
the ensemble's own error, has not learnt the dynamics yet. Jitter: the mean |second difference|
over the mean |first difference| along each plan, per dimension, beside the same ratio on the
dataset's own three-step stretches from the sampled states (below 1 for a smooth path, about 1.7
for white noise; with --env, split into the observation's position and velocity dimensions).
With --from-starts the states are episodes' first ones, where every evaluated episode begins (errors
then in the dataset's per-dimension std, as start states differ only by the reset noise).
Writes plan_quality.json and .png; with --save-pairs also the plans' (s_t, plan[1], a_t) as an .npz, the
held-out pairs `train_ensemble.py --holdout-pairs` checks an ensemble on while it trains (on hopper
medium-expert, the ensembles' action error on such pairs orders how well DD plans through them: session 62).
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
from jaxplan.planners.build import LoadedModels, load_models, sampler_from_models
from jaxplan.provenance import run_meta

from ensemble_quality import QUANTILES, sample_rows


def simulate_next(env, qpos: np.ndarray, qvel: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The observation [N, D] each MuJoCo state (qpos, qvel) starts at, and the ones [K, N, D] the env steps
    to from it under each of K [N, A] action arrays (one jitted call)."""
    def run(q, v, acts):
        s0 = env.reset_to(q, v)
        return s0.obs, jax.vmap(lambda a: env.step(s0, a).obs)(acts)
    obs0, nxt = jax.jit(jax.vmap(run, in_axes=(0, 0, 1), out_axes=(0, 1)))(
        jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32), jnp.asarray(actions, jnp.float32))
    return np.asarray(obs0), np.asarray(nxt)


def jitter(x: np.ndarray) -> np.ndarray:
    """Per dimension, mean |second difference| / mean |first difference| along axis 1 of x [N, T >= 3, D]."""
    d1 = np.abs(np.diff(x, axis=1)).mean(axis=(0, 1))
    d2 = np.abs(np.diff(x, n=2, axis=1)).mean(axis=(0, 1))
    return d2 / np.maximum(d1, 1e-12)


def data_stretches(dataset, rows: np.ndarray) -> np.ndarray:
    """The dataset's states t, t+1, t+2 [M, 3, D] at those rows whose two next steps stay in t's episode."""
    ends = dataset.episode_starts + dataset.episode_lengths  # one past each episode's last row
    episode = np.searchsorted(dataset.episode_starts, rows, side="right") - 1
    keep = rows[rows + 2 < ends[episode]]
    return np.stack([dataset.observations[keep + k] for k in range(3)], axis=1)


def start_rows(dataset, n: int, seed: int) -> np.ndarray:
    """Rows t of up to n episodes' first transitions, drawn without replacement (one-step episodes have none)."""
    rows = np.asarray(dataset.episode_starts)[np.asarray(dataset.episode_lengths) > 1]
    if rows.size == 0:
        raise SystemExit("the dataset has no episode of two steps or more")
    return np.sort(rows[np.random.default_rng(seed).choice(rows.size, size=min(n, rows.size), replace=False)])


def measure(models: LoadedModels, s: np.ndarray, s_next: np.ndarray, a: np.ndarray, target_return: float,
            seed: int, env=None, qpos: np.ndarray | None = None, qvel: np.ndarray | None = None,
            stretches: np.ndarray | None = None, std: np.ndarray | None = None) -> tuple[dict, np.ndarray]:
    """Plan one window from each s, and compare its first step and action with the data's: (row, plan[1] [N, D]).

    With ``env`` and the states' ``qpos``/``qvel`` (the dataset's infos) it also steps the simulator from
    each s with the plan's action: how far plan[1] is from where that action really leads (is the plan
    dynamically feasible?), and, as a check of the replay, how far the data's own action lands from s_{t+1}.
    With the data's three-step ``stretches`` [M, 3, D] it also reports their jitter beside the plans'.
    Errors are in units of ``std`` per dimension (default: the std of the given s and s_next).
    """
    dcfg, ecfg = models.diffuser_config, models.ensemble_config.ensemble_config
    if dcfg.obs_dim != s.shape[-1] or ecfg.action_dim != a.shape[-1]:
        raise SystemExit(f"the models are for obs {dcfg.obs_dim} / action {ecfg.action_dim}, "
                         f"the dataset has {s.shape[-1]} / {a.shape[-1]}")
    p = models.params
    dn, en = p.diffuser_normalizer, p.ensemble_normalizer
    sample, unet, _ = sampler_from_models(models)

    @jax.jit
    def plan_and_act(unet, ensemble, keys, s, s_next):
        plan = dn.unnormalize(sample(unet, keys, dn.normalize(s), target_return))
        a_plan, u_plan = predict(ecfg, ensemble, en.normalize(s), en.normalize(plan[:, 1]))
        a_data, u_data = predict(ecfg, ensemble, en.normalize(s), en.normalize(s_next))
        return plan, a_plan, u_plan, a_data, u_data

    keys = jax.random.split(jax.random.key(seed), s.shape[0])
    plan, a_plan, u_plan, a_data, u_data = (np.asarray(v) for v in plan_and_act(
        unet, p.ensemble, keys, jnp.asarray(s), jnp.asarray(s_next)))
    std = np.maximum(np.concatenate([s, s_next]).std(axis=0) if std is None else np.asarray(std), 1e-6)
    next_err = np.abs(plan[:, 1] - s_next) / std  # [N, D]
    data_step = np.abs(s_next - s) / std
    plan_step = np.abs(np.diff(plan, axis=1)) / std  # [N, H-1, D]
    jitters = {"plan": jitter(plan)}  # per dimension, so the std units cancel
    if stretches is not None and len(stretches):
        jitters["data"] = jitter(stretches)
    row = {f"{k}_jitter_per_dim": v.tolist() for k, v in jitters.items()}
    if env is not None:  # observations are qpos[1:] then qvel
        npos = env.observation_size - env.mj_model.nv
        for name, sl in (("positions", slice(0, npos)), ("velocities", slice(npos, None))):
            row.update({f"{k}_jitter_{name}": float(v[sl].mean()) for k, v in jitters.items()})
    if env is not None and qpos is not None and qvel is not None:
        obs0, (sim_plan, sim_data) = simulate_next(env, qpos, qvel, np.stack([a_plan, a]))
        feasibility = np.abs(plan[:, 1] - sim_plan) / std  # [N, D]
        row.update({
            "replay_start_max_abs_diff": float(np.abs(obs0 - s).max()),  # reset_to(qpos, qvel) gives back s_t
            "replay_data_action_error_std": float((np.abs(sim_data - s_next) / std).mean()),
            "feasibility_error_std": float(feasibility.mean()),
            "feasibility_error_std_per_dim": feasibility.mean(axis=0).tolist(),
            "plan_action_outcome_error_std": float((np.abs(sim_plan - s_next) / std).mean()),
        })
    return {
        **row,
        "first_state_max_abs_diff": float(np.abs(plan[:, 0] - s).max()),  # the plan starts at s_t
        "next_state_error_std": float(next_err.mean()),
        "data_step_std": float(data_step.mean()),
        "next_state_error_over_data_step": float(next_err.mean() / max(data_step.mean(), 1e-12)),
        "next_state_error_std_per_dim": next_err.mean(axis=0).tolist(),
        "data_step_std_per_dim": data_step.mean(axis=0).tolist(),
        "plan_step_std": float(plan_step.mean()),
        # |plan[h+1] - plan[h]| by h: a plan that does not join its inpainted start jumps at h = 0
        "plan_step_std_per_position": plan_step.mean(axis=(0, 2)).tolist(),
        "action_error_plan": float(np.abs(a_plan - a).mean()),
        "action_error_ensemble_on_data": float(np.abs(a_data - a).mean()),
        "u_plan_quantiles": {str(q): float(np.quantile(u_plan, q)) for q in QUANTILES},
        "u_data_quantiles": {str(q): float(np.quantile(u_data, q)) for q in QUANTILES},
    }, plan[:, 1]


def save_pairs(path: str, s: np.ndarray, plan_next: np.ndarray, a: np.ndarray, what: dict) -> None:
    """Writes the plans' (s_t, plan[1]) with the data's a_t as an .npz that ``jaxplan.training`` reads as held-out pairs."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    np.savez(path, observations=np.asarray(s, np.float32), next_observations=np.asarray(plan_next, np.float32),
             actions=np.asarray(a, np.float32), meta=json.dumps(run_meta(**what)))


def plot(row: dict, title: str, path: str) -> None:
    """Left: per-dimension planned next-state error beside the data's own step, in dataset stds. Right: the
    plan's step size by horizon position against the data's (a jump at position 0: the plan does not join s_t)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    err, step = np.array(row["next_state_error_std_per_dim"]), np.array(row["data_step_std_per_dim"])
    x = np.arange(err.size)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(max(5, 0.5 * err.size + 2) + 4, 3.6),
                                  gridspec_kw={"width_ratios": [max(5, 0.5 * err.size + 2), 4]})
    ax.bar(x - 0.2, err, 0.4, label="|plan[1] - s_{t+1}|")
    ax.bar(x + 0.2, step, 0.4, label="|s_{t+1} - s_t| (the data's step)")
    if "feasibility_error_std_per_dim" in row:
        ax.plot(x, row["feasibility_error_std_per_dim"], "k.", label="|plan[1] - env step under the plan's action|")
    ax.set_xticks(x)
    ax.set_xlabel("observation dimension")
    ax.set_ylabel("mean, in dataset stds")
    ax.set_title(f"{title}: action error {row['action_error_plan']:.3f} from plans, "
                 f"{row['action_error_ensemble_on_data']:.3f} on data", fontsize=9)
    ax.legend(fontsize=7)
    by_h = np.array(row["plan_step_std_per_position"])
    ax2.plot(np.arange(by_h.size), by_h, label="|plan[h+1] - plan[h]|")
    ax2.axhline(row["data_step_std"], color="C1", ls="--", label="the data's step")
    ax2.set_xlabel("horizon position h")
    ax2.set_ylabel("mean, in dataset stds")
    ax2.set_title("plan step size", fontsize=9)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    """Measures one diffuser (with its ensemble) on a sample of --dataset's transitions."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="D4RL-format .hdf5 file")
    p.add_argument("--env", default=None, choices=envs.names(), help="check the models and dataset against this env")
    p.add_argument("--diffuser", required=True, help="exported diffuser (or training workdir)")
    p.add_argument("--ensemble", required=True, help="exported ensemble (or training workdir)")
    p.add_argument("--transitions", type=positive_int, default=128, help="states planned from (one plan each)")
    add_target_return_flag(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--from-starts", action="store_true",
                   help="plan from episodes' first states (where an evaluated episode begins) instead of any state; "
                        "errors are then in the std of the dataset's states, as start states barely differ")
    p.add_argument("--out", default="out/plan_quality")
    p.add_argument("--save-pairs", metavar="FILE.npz",
                   help="also write (s_t, plan[1], a_t) of every plan: held-out pairs for train_ensemble.py --holdout-pairs")
    args = p.parse_args(argv)
    models = load_models(args.diffuser, args.ensemble, env=args.env)
    env = envs.make(args.env) if args.env else None
    dataset = load_d4rl(args.dataset, obs_dim=env and env.observation_size, action_dim=env and env.action_size)
    rows = (start_rows if args.from_starts else sample_rows)(dataset, args.transitions, args.seed)
    s, s_next, a = transitions_at(dataset, rows)
    std = np.asarray(dataset.observations).std(axis=0) if args.from_starts else None
    qpos, qvel = dataset.infos.get("qpos"), dataset.infos.get("qvel")
    replay = env is not None and qpos is not None and qvel is not None
    if not replay:
        print("no feasibility check: it needs --env and the dataset's infos/qpos and infos/qvel")
    row, plan_next = measure(models, s, s_next, a, args.target_return, args.seed, env,
                             qpos[rows] if replay else None, qvel[rows] if replay else None, data_stretches(dataset, rows), std)
    row.update(diffuser=args.diffuser, ensemble=args.ensemble)
    os.makedirs(args.out, exist_ok=True)
    if args.save_pairs:
        save_pairs(args.save_pairs, s, plan_next, a, dict(diffuser=args.diffuser, dataset=args.dataset, seed=args.seed,
                                                          target_return=args.target_return, from_starts=args.from_starts))
    plot(row, os.path.basename(os.path.dirname(os.path.abspath(args.diffuser))) or args.diffuser,
         os.path.join(args.out, "plan_quality.png"))
    meta = run_meta(seed=args.seed, dataset=args.dataset, transitions=int(s.shape[0]), target_return=args.target_return,
                    states="episode starts" if args.from_starts else "any")
    with open(os.path.join(args.out, "plan_quality.json"), "w") as f:
        json.dump({"meta": meta, "rows": [row]}, f, indent=1)
    print(f"{s.shape[0]} plans from {'episode-start ' if args.from_starts else ''}states of {args.dataset}, "
          f"target return {args.target_return}")
    print("| diffuser | next-state error (stds) | data step (stds) | ratio | action error, plan | action error, ensemble on data "
          "| u median, plan | u median, data |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| {args.diffuser} | {row['next_state_error_std']:.3f} | {row['data_step_std']:.3f} | "
          f"{row['next_state_error_over_data_step']:.2f} | {row['action_error_plan']:.3f} | "
          f"{row['action_error_ensemble_on_data']:.3f} | {row['u_plan_quantiles']['0.5']:.3g} | "
          f"{row['u_data_quantiles']['0.5']:.3g} |")
    by_h = row["plan_step_std_per_position"]
    print(f"plan steps (stds): s_t -> plan[1] {by_h[0]:.3f}, later steps {np.mean(by_h[1:]):.3f} on average")
    if "plan_jitter_positions" in row and "data_jitter_positions" in row:
        print(f"jitter (mean |2nd difference| / mean |step|; ~1.7 for noise): positions, plan "
              f"{row['plan_jitter_positions']:.2f} against the data's {row['data_jitter_positions']:.2f}; velocities, "
              f"plan {row['plan_jitter_velocities']:.2f} against {row['data_jitter_velocities']:.2f}")
    if replay:
        print(f"feasibility (the plan's action stepped in {args.env} from each state): |plan[1] - env step| "
              f"{row['feasibility_error_std']:.3f} stds; the plan's action lands {row['plan_action_outcome_error_std']:.3f} "
              f"from s_(t+1); the data's action {row['replay_data_action_error_std']:.4f} (the replay's own error; "
              f"start max |diff| {row['replay_start_max_abs_diff']:.2g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
