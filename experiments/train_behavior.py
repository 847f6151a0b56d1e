"""Train a brax PPO or SAC behaviour policy on jaxplan's Hopper or Walker2d, keeping snapshots.

  python experiments/train_behavior.py --env hopper --steps 6000000 --out /tmp/bh_hopper
  python experiments/train_behavior.py --env walker2d --algo sac --out /tmp/bh_walker2d

Writes, as training goes (so an interrupted run keeps what it reached):
  OUT/snapshots/step_<env steps>.{msgpack,json}   one per eval, loadable by `load_policy`
  OUT/log.json                                    config, evals (step, return, walltime)
and at the end OUT/final.{msgpack,json} with a 50-episode evaluation (stochastic and
deterministic actions) measured by `make_rollout`. Defaults follow the backend: a GPU gets
2048 envs / batch 1024 (`gpu_config`), a CPU a small batch (`cpu_config`); with `--algo sac`
`sac_gpu_config` / `sac_cpu_config`. Flags of the other algorithm are refused.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax
import tqdm

import jaxplan.envs as envs
from jaxplan.policies import behavior


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, choices=envs.names())
    p.add_argument("--algo", choices=("ppo", "sac"), default="ppo", help="brax trainer (default ppo)")
    p.add_argument("--steps", type=int, default=None, help="env steps to train (default: the preset's)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--num-evals", type=int, default=None)
    p.add_argument("--num-eval-envs", type=int, default=None)
    p.add_argument("--discounting", type=float, default=None)
    p.add_argument("--learning-rate", type=float, default=None)
    p.add_argument("--reward-scaling", type=float, default=None)
    ppo = p.add_argument_group("PPO only")
    ppo.add_argument("--num-minibatches", type=int, default=None)
    ppo.add_argument("--unroll-length", type=int, default=None)
    ppo.add_argument("--num-updates-per-batch", type=int, default=None)
    ppo.add_argument("--entropy-cost", type=float, default=None)
    sac = p.add_argument_group("SAC only")
    sac.add_argument("--grad-updates-per-step", type=int, default=None,
                     help="gradient updates per training step of --num-envs env steps")
    sac.add_argument("--tau", type=float, default=None, help="target-network averaging rate")
    sac.add_argument("--min-replay-size", type=int, default=None, help="prefill env steps before updates")
    sac.add_argument("--max-replay-size", type=int, default=None, help="replay capacity (default: all steps)")
    sac.add_argument("--hidden-layer-sizes", type=int, nargs="+", default=None, help="policy and Q MLP widths")
    p.add_argument("--preset", choices=("auto", "cpu", "gpu"), default="auto")
    p.add_argument("--eval-episodes", type=int, default=50)
    args = p.parse_args(argv)
    other = SAC_FLAGS if args.algo == "ppo" else PPO_FLAGS
    given = [f"--{k.replace('_', '-')}" for k in other if getattr(args, k) is not None]
    if given:
        p.error(f"{', '.join(given)} not used by --algo {args.algo}")
    return args


PPO_FLAGS = ("num_minibatches", "unroll_length", "num_updates_per_batch", "entropy_cost")
SAC_FLAGS = ("grad_updates_per_step", "tau", "min_replay_size", "max_replay_size", "hidden_layer_sizes")
SHARED_FLAGS = ("num_envs", "batch_size", "num_evals", "num_eval_envs", "discounting", "learning_rate", "reward_scaling")


def make_config(args: argparse.Namespace) -> behavior.PPOConfig | behavior.SACConfig:
    """The algorithm's preset for the backend, with the command line's overrides."""
    preset = args.preset if args.preset != "auto" else ("cpu" if jax.default_backend() == "cpu" else "gpu")
    if args.algo == "sac":
        base = behavior.sac_cpu_config() if preset == "cpu" else behavior.sac_gpu_config()
        names = SHARED_FLAGS + SAC_FLAGS
    else:
        base = behavior.cpu_config() if preset == "cpu" else behavior.gpu_config()
        names = SHARED_FLAGS + PPO_FLAGS
    overrides = {k: getattr(args, k) for k in names}
    overrides["num_timesteps"] = args.steps
    overrides["seed"] = args.seed
    if overrides.get("hidden_layer_sizes") is not None:
        overrides["hidden_layer_sizes"] = tuple(overrides["hidden_layer_sizes"])
    return dataclasses.replace(base, **{k: v for k, v in overrides.items() if v is not None})


def main(argv=None) -> int:
    args = parse_args(argv)
    config = make_config(args)
    os.makedirs(os.path.join(args.out, "snapshots"), exist_ok=True)
    device = str(jax.devices()[0].device_kind)
    log = {"env": args.env, "algorithm": args.algo, "device": device, "config": behavior.config_to_json(config), "evals": [], "snapshots": []}
    log_path = os.path.join(args.out, "log.json")

    def write_log():
        with open(log_path + ".tmp", "w") as f:
            json.dump(log, f, indent=2)
        os.replace(log_path + ".tmp", log_path)

    env = envs.make(args.env, episode_length=None)
    spec = behavior.network_spec(env.observation_size, env.action_size, config)
    bar = tqdm.tqdm(total=config.num_timesteps, unit="step", unit_scale=True, desc=f"{args.algo} {args.env}", file=sys.stdout, mininterval=5)
    start = time.time()

    def on_snapshot(snap: behavior.Snapshot):
        name = f"step_{snap.step:010d}"
        behavior.save_policy(os.path.join(args.out, "snapshots", name), snap.params, spec,
                             {"env": args.env, "env_steps": snap.step, "seed": config.seed, "walltime_s": snap.walltime})
        log["snapshots"].append({"step": snap.step, "file": f"snapshots/{name}", "walltime_s": snap.walltime})
        write_log()

    def on_eval(step: int, metrics: dict):
        ret = metrics.get("eval/episode_reward", float("nan"))
        entry = {"step": step, "walltime_s": time.time() - start, "eval_return": ret,
                 "eval_return_std": metrics.get("eval/episode_reward_std", float("nan")),
                 "eval_score": float(envs.normalized_score(args.env, ret))}
        log["evals"].append(entry)
        write_log()
        bar.update(step - bar.n)
        bar.set_postfix(ret=f"{ret:.0f}", score=f"{entry['eval_score']:.1f}")

    train = behavior.train_sac if args.algo == "sac" else behavior.train_ppo
    snapshots, spec = train(env, config, on_snapshot=on_snapshot, on_eval=on_eval)
    bar.close()
    final = snapshots[-1]
    act, act_params = behavior.make_act(spec), jax.tree.map(jax.numpy.asarray, final.params)
    evaluation = {}
    for deterministic in (False, True):
        evaluation["deterministic" if deterministic else "stochastic"] = behavior.evaluate(
            args.env, act, act_params, episodes=args.eval_episodes, seed=config.seed + 1, deterministic=deterministic)
    meta = {"env": args.env, "env_steps": final.step, "seed": config.seed, "device": device, "evaluation": evaluation}
    behavior.save_policy(os.path.join(args.out, "final"), final.params, spec, meta)
    log["final"] = meta
    log["train_walltime_s"] = final.walltime
    write_log()
    s = evaluation["stochastic"]
    print(f"final policy after {final.step} env steps ({final.walltime:.0f}s): normalized score "
          f"{s['score_mean']:.1f} +- {s['score_std']:.1f} over {s['episodes']} episodes (stochastic); "
          f"deterministic {evaluation['deterministic']['score_mean']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
