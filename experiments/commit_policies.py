"""Pick the medium and expert policies of a `train_behavior.py` run (PPO or SAC), measure them, commit them.

  python experiments/commit_policies.py --env hopper --run /tmp/bh_hopper [--levels medium expert]

For each level it measures candidate snapshots over 50 episodes (stochastic actions, as the
datasets use), copies the chosen one to jaxplan/assets/policies/<env>_<level>.{msgpack,json}
and updates manifest.json. medium: among snapshots whose training eval is within the band, the
one measuring nearest --medium-target inside [30, 70]; its earlier snapshots are copied to
replay/<env>/ for the medium-replay set. expert: the best of the --expert-candidates snapshots
with the highest training evals (flagged "below_target" when under 90).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import jax

from jaxplan.data.generate import POLICY_DIR
from jaxplan.policies import behavior


def measure(env: str, run: Path, step: int, episodes: int, seed: int) -> dict:
    """50-episode stochastic score of the run's snapshot at `step`."""
    pol = behavior.load_policy(run / "snapshots" / f"step_{step:010d}")
    m = behavior.evaluate(env, pol.act, pol.params, episodes=episodes, seed=seed)
    print(f"  step {step}: score {m['score_mean']:.1f} +- {m['score_std']:.1f}", flush=True)
    return {**m, "step": step}


def copy_policy(src: Path, dst: Path) -> None:
    """Copies a policy's .msgpack/.json pair."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    for ext in (".msgpack", ".json"):
        shutil.copyfile(src.with_suffix(ext), dst.with_suffix(ext))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True)
    p.add_argument("--run", required=True, type=Path)
    p.add_argument("--levels", nargs="+", default=["medium", "expert"], choices=["medium", "expert"])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--medium-target", type=float, default=50.0)
    p.add_argument("--expert-candidates", type=int, default=3)
    p.add_argument("--policy-dir", type=Path, default=POLICY_DIR)
    args = p.parse_args(argv)

    log = json.loads((args.run / "log.json").read_text())
    evals = {e["step"]: e["eval_score"] for e in log["evals"]}
    snap_steps = [s["step"] for s in log["snapshots"]]
    device = str(jax.devices()[0].device_kind)
    manifest_path = args.policy_dir / "manifest.json"
    # Start from the policy dir's manifest, else the committed one (so --policy-dir $OUT merges).
    source = manifest_path if manifest_path.exists() else POLICY_DIR / "manifest.json"
    manifest = json.loads(source.read_text()) if source.exists() else {"policies": []}
    entries = [e for e in manifest["policies"] if not (e["env"] == args.env and e["level"] in args.levels)]

    for level in args.levels:
        if level == "medium":
            cands = [s for s in snap_steps if 25 <= evals.get(s, -1) <= 75]
            measured = [measure(args.env, args.run, s, args.episodes, args.seed) for s in cands]
            chosen = behavior.pick_medium(measured, target=args.medium_target)
            if chosen is None:
                print(f"no {args.env} snapshot measured in [30, 70]; medium not committed", file=sys.stderr)
                continue
            status = "ready"
        else:
            cands = sorted(snap_steps, key=lambda s: evals.get(s, -1e9))[-args.expert_candidates:]
            measured = [measure(args.env, args.run, s, args.episodes, args.seed) for s in cands]
            chosen = max(measured, key=lambda m: m["score_mean"])
            status = "ready" if chosen["score_mean"] >= 90 else "below_target"
        name = f"{args.env}_{level}"
        copy_policy(args.run / "snapshots" / f"step_{chosen['step']:010d}", args.policy_dir / name)
        entry = {
            "env": args.env, "level": level, "file": name, "status": status, "algorithm": f"{log.get('algorithm', 'ppo')} (brax.training)",
            "env_steps": chosen["step"], "seed": log["config"]["seed"], "train_config": log["config"],
            "score_mean": chosen["score_mean"], "score_std": chosen["score_std"], "return_mean": chosen["return_mean"],
            "episodes": chosen["episodes"], "actions": "stochastic (tanh-Gaussian sample)",
            "eval_seed": args.seed, "device": device, "trained_on": log["device"],
        }
        if level == "medium":
            sched = behavior.replay_schedule(snap_steps, chosen["step"])
            for s in sched:
                s["file"] = f"replay/{args.env}/step_{s['step']:010d}"
                copy_policy(args.run / "snapshots" / f"step_{s['step']:010d}", args.policy_dir / s["file"])
            entry["replay_snapshots"] = sched
        entries.append(entry)
        print(f"{name}: step {chosen['step']}, score {chosen['score_mean']:.1f} +- {chosen['score_std']:.1f} [{status}]")
    manifest["policies"] = sorted(entries, key=lambda e: (e["env"], e["level"]))
    args.policy_dir.mkdir(parents=True, exist_ok=True)
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
