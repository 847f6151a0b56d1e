"""Regenerate a D4RL-protocol dataset from jaxplan's committed behaviour policies.

  python experiments/make_datasets.py --env hopper --dataset medium --out hopper-medium.hdf5

--steps sets the size (default 1M; each half of medium-expert; for medium-replay, whose default
is what training spent until the medium snapshot, a smaller size shrinks every snapshot's slice in
proportion); --episodes N instead asks
for N whole 1000-step episodes' worth of steps (N x 1000). The same --seed gives the same file on
the same machine and package versions; other CPUs or versions round differently (docs/datasets.md).
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import tqdm

import jaxplan.envs as envs
from jaxplan.data import generate, save_d4rl


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, choices=envs.names())
    p.add_argument("--dataset", required=True, choices=generate.DATASETS)
    p.add_argument("--out", required=True, help="output .hdf5 file")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--steps", type=int, default=None)
    size.add_argument("--episodes", type=int, default=None, help="N episodes' worth of steps (N x 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch-episodes", type=int, default=None, help="episodes per jitted chunk (default: 256, fewer for small sets)")
    p.add_argument("--episode-length", type=int, default=generate.EPISODE_LENGTH)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.episodes is not None:
        steps = args.episodes * args.episode_length
    elif args.steps is not None:
        steps = args.steps
    elif args.dataset == "medium-replay":
        steps = generate.replay_steps(args.env)
    else:
        steps = 1_000_000
    batch = args.batch_episodes or max(1, min(256, -(-steps // args.episode_length)))
    config = generate.GenerateConfig(steps=steps, batch_episodes=batch, episode_length=args.episode_length, seed=args.seed)
    total = steps * (2 if args.dataset == "medium-expert" else 1)
    start = time.time()
    with tqdm.tqdm(total=total, unit="step", unit_scale=True, desc=f"{args.env}-{args.dataset}", file=sys.stdout) as bar:
        data = generate.make_dataset(args.env, args.dataset, config, progress=bar.update)
    save_d4rl(data, args.out)
    m = data.metadata
    print(f"wrote {args.out}: {m['steps']} transitions, {m['episodes']} episodes, mean return {m['mean_return']:.1f}, "
          f"normalized score {m['normalized_score']:.1f} ({time.time() - start:.0f}s on {jax.devices()[0].device_kind})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
