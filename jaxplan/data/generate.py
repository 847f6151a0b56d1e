"""D4RL-protocol dataset generation: batched MJX rollouts of a behaviour policy, flattened D4RL-style.

B episodes of up to 1000 steps run in parallel in one jitted `lax.scan` (a chunk); chunks are
drawn with keys folded from the seed until the step budget is met, so the same seed gives the
same data. Each step records the observation, the action, the reward, the next observation,
and the physics state (`infos/qpos`, `infos/qvel`) the observation was computed from. A step
is `terminals` when the task terminated there (never at the time limit) and `timeouts` when
the 1000-step limit ended the episode, or when the step budget cut the last episode short.

Dataset recipes (`DATASETS`): `random` uniform actions in [-1, 1]; `medium` / `expert` the
committed policy of that level, sampling from its Gaussian (as D4RL's behaviour policies did);
`medium-expert` the two concatenated; `medium-replay` the committed training snapshots up to
the medium one, in training order, snapshot k running for the env steps training spent between
it and snapshot k+1 (an approximation of the replay buffer: see docs/datasets.md).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Callable, Iterable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.data.dataset import Dataset, concatenate

__all__ = [
    "DATASETS",
    "POLICY_DIR",
    "GenerateConfig",
    "collect",
    "flatten_chunk",
    "cached_chunk_fn",
    "make_chunk_fn",
    "make_dataset",
    "random_act",
]

DATASETS = ("random", "medium", "medium-replay", "medium-expert", "expert")
POLICY_DIR = Path(__file__).resolve().parent.parent / "assets" / "policies"
EPISODE_LENGTH = 1000


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
    """How many steps to collect and how: D4RL's 1M steps, episodes 1000 steps long."""

    steps: int = 1_000_000
    batch_episodes: int = 256  # episodes per chunk (one jitted scan)
    episode_length: int = EPISODE_LENGTH
    seed: int = 0


class Chunk(NamedTuple):
    """One chunk's time-major record, [T, B, ...]."""

    observations: jax.Array
    actions: jax.Array
    rewards: jax.Array
    next_observations: jax.Array
    qpos: jax.Array
    qvel: jax.Array
    active: jax.Array  # the step happened (the episode had not ended before it)
    terminated: jax.Array  # the task terminated at this step
    truncated: jax.Array  # the time limit ended the episode at this step


def random_act(action_size: int) -> Callable[..., jax.Array]:
    """`act(params, obs, rng, deterministic)` of D4RL's random policy: uniform in [-1, 1]."""

    def act(params, obs, rng, deterministic=False):
        return jax.random.uniform(rng, (action_size,), minval=-1.0, maxval=1.0)

    return act


def make_chunk_fn(env, act: Callable[..., jax.Array], num_steps: int, deterministic: bool = False):
    """Jitted `chunk(params, keys [B]) -> Chunk`: B episodes from reset for up to `num_steps` steps.

    A `lax.while_loop` writes into [T, B] buffers and stops as soon as every episode has ended
    (random hoppers fall within ~20 steps); the rows after that stay inactive.
    """
    vreset, vstep = jax.vmap(env.reset), jax.vmap(env.step)
    vact = jax.vmap(lambda p, o, k: act(p, o, k, deterministic), in_axes=(None, 0, 0))

    # Jitted so that the loop body reuses the trace `eval_shape` makes below: traced twice, MJX's
    # vmapped step made lowering take 35 s instead of 21 s (hopper, 2-core AMD EPYC; same output bits).
    @jax.jit
    def record(params, state, keys, active):
        """One step of every episode: (next state, next keys, the step's record)."""
        pair = jax.vmap(jax.random.split)(keys)
        action = vact(params, state.obs, pair[:, 1])
        nstate = vstep(state, action)
        rec = Chunk(
            state.obs, action, nstate.reward, nstate.obs,
            state.pipeline_state.qpos, state.pipeline_state.qvel, active,
            active & (nstate.info["terminated"] > 0), active & (nstate.info["truncated"] > 0),
        )
        # An ended episode stays frozen at its last state; its later steps are inactive.
        keep = lambda a, b: jnp.where(active.reshape(active.shape + (1,) * (a.ndim - 1)), a, b)
        return jax.tree.map(keep, nstate, state), pair[:, 0], rec

    def chunk(params, keys):
        pair = jax.vmap(jax.random.split)(keys)
        state, keys = vreset(pair[:, 0]), pair[:, 1]
        b = keys.shape[0]
        active = jnp.ones((b,), bool)
        _, _, proto = jax.eval_shape(record, params, state, keys, active)
        buf = jax.tree.map(lambda x: jnp.zeros((num_steps,) + x.shape, x.dtype), proto)

        def cond(carry):
            t, _, _, active, _ = carry
            return (t < num_steps) & active.any()

        def body(carry):
            t, state, keys, active, buf = carry
            nstate, keys, rec = record(params, state, keys, active)
            buf = jax.tree.map(lambda bx, r: jax.lax.dynamic_update_index_in_dim(bx, r, t, 0), buf, rec)
            return t + 1, nstate, keys, active & (nstate.done == 0), buf

        return jax.lax.while_loop(cond, body, (jnp.int32(0), state, keys, active, buf))[4]

    return jax.jit(chunk)


def flatten_chunk(chunk: Chunk) -> dict[str, np.ndarray]:
    """Time-major [T, B] record -> flat arrays, episode after episode, active steps only."""
    host = jax.tree.map(lambda x: np.swapaxes(np.asarray(x), 0, 1), chunk)  # [B, T, ...]
    mask = host.active.reshape(-1)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])[mask]
    return {
        "observations": flat(host.observations),
        "actions": flat(host.actions),
        "rewards": flat(host.rewards),
        "next_observations": flat(host.next_observations),
        "qpos": flat(host.qpos),
        "qvel": flat(host.qvel),
        "terminals": flat(host.terminated),
        "timeouts": flat(host.truncated),
    }


def collect(
    env,
    act: Callable[..., jax.Array],
    params: Any,
    steps: int,
    *,
    key: jax.Array,
    batch_episodes: int = 256,
    episode_length: int = EPISODE_LENGTH,
    deterministic: bool = False,
    chunk_fn=None,
    progress: Callable[[int], None] = lambda n: None,
) -> Dataset:
    """Runs `act` for exactly `steps` env steps (whole episodes, the last one cut) into a Dataset.

    Chunk i uses `fold_in(key, i)`; `progress(n)` is called with the steps each chunk adds.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    chunk_fn = chunk_fn or make_chunk_fn(env, act, episode_length, deterministic)
    parts, total, i = [], 0, 0
    while total < steps:
        keys = jax.random.split(jax.random.fold_in(key, i), batch_episodes)
        part = flatten_chunk(chunk_fn(params, keys))
        take = min(len(part["rewards"]), steps - total)
        part = {k: v[:take] for k, v in part.items()}
        parts.append(part)
        total += take
        i += 1
        progress(take)
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    # The budget may cut the last episode mid-way: mark its end as a time-limit cut.
    if not data["terminals"][-1]:
        data["timeouts"][-1] = True
    return Dataset(
        observations=data["observations"], actions=data["actions"], rewards=data["rewards"],
        terminals=data["terminals"], timeouts=data["timeouts"], next_observations=data["next_observations"],
        infos={"qpos": data["qpos"], "qvel": data["qvel"]},
    )


def episode_stats(dataset: Dataset, env_name: str) -> dict[str, float]:
    """Transitions, episodes, episode return mean/min/max and normalized score of a dataset."""
    from jaxplan.envs import normalized_score

    returns = np.asarray(dataset.episode_returns, np.float64)
    return {
        "transitions": int(len(dataset)),
        "episodes": int(dataset.num_episodes),
        "return_mean": float(returns.mean()),
        "return_min": float(returns.min()),
        "return_max": float(returns.max()),
        "normalized_score": float(np.mean(normalized_score(env_name, returns))),
    }


def load_manifest(policy_dir: Path = POLICY_DIR) -> dict[str, Any]:
    """The committed policies' manifest.json."""
    path = Path(policy_dir) / "manifest.json"
    if not path.exists():
        raise FileNotFoundError(f"no policy manifest at {path}")
    return json.loads(path.read_text())


def _manifest_entry(manifest: dict[str, Any], env_name: str, level: str) -> dict[str, Any]:
    """The manifest's entry for (env, level), or a clear error."""
    for entry in manifest.get("policies", []):
        if entry["env"] == env_name and entry["level"] == level:
            if entry.get("status", "ready") not in ("ready", "below_target"):
                raise FileNotFoundError(f"the {env_name} {level} policy is {entry['status']}: {entry.get('note', '')}")
            return entry
    raise FileNotFoundError(f"no committed {env_name} {level} policy in the manifest")


def cached_chunk_fn(cache: dict | None, env, env_name: str, policy, episode_length: int):
    """`make_chunk_fn` for a loaded behaviour policy, shared through `cache` by every policy of the
    same network spec (its `act` depends on the spec alone; the params are an argument): one
    compile for medium and expert, or for all replay snapshots. One cache serves one env
    configuration per (env_name, episode_length), as `make_dataset` builds them."""
    if cache is None:
        return make_chunk_fn(env, policy.act, episode_length)
    key = (env_name, episode_length, json.dumps(policy.spec, sort_keys=True))
    if key not in cache:
        cache[key] = make_chunk_fn(env, policy.act, episode_length)
    return cache[key]


def _policy_part(env, env_name: str, level: str, steps: int, key, config: GenerateConfig, policy_dir: Path, progress,
                 cache: dict) -> Dataset:
    """`steps` of the committed `level` policy, with metadata."""
    from jaxplan.policies import load_policy

    entry = _manifest_entry(load_manifest(policy_dir), env_name, level)
    policy = load_policy(Path(policy_dir) / entry["file"])
    data = collect(env, policy.act, policy.params, steps, key=key, batch_episodes=config.batch_episodes,
                   episode_length=config.episode_length, progress=progress,
                   chunk_fn=cached_chunk_fn(cache, env, env_name, policy, config.episode_length))
    meta = {"policy": entry["file"], "level": level, "policy_status": entry.get("status", "ready")}
    return dataclasses.replace(data, metadata=meta)


def _replay_part(env, env_name: str, key, config: GenerateConfig, policy_dir: Path, progress, cache: dict) -> Dataset:
    """Rollouts of the medium run's training snapshots, each for the env steps training gave it."""
    from jaxplan.policies import load_policy

    entry = _manifest_entry(load_manifest(policy_dir), env_name, "medium")
    snaps = entry.get("replay_snapshots")
    if not snaps:
        raise FileNotFoundError(f"the {env_name} medium entry lists no replay_snapshots")
    parts = []
    # Fewer steps than the schedule holds shrink every slice in proportion (rounded so the slices
    # sum to config.steps), keeping the replay's mix of early and late policies; a plain cap kept
    # only the earliest snapshots (hopper at 50,000 of 479,232 steps: normalized 1.1).
    sizes = [int(snap["steps_until_next"]) for snap in snaps]
    scale = min(1.0, config.steps / max(1, sum(sizes)))
    ends = [round(c * scale) for c in np.cumsum(sizes)]
    for k, snap in enumerate(snaps):
        steps = ends[k] - (ends[k - 1] if k else 0)
        if steps <= 0:
            continue
        policy = load_policy(Path(policy_dir) / snap["file"])
        chunk_fn = cached_chunk_fn(cache, env, env_name, policy, config.episode_length)
        parts.append(collect(env, policy.act, policy.params, steps, key=jax.random.fold_in(key, k),
                             batch_episodes=config.batch_episodes, episode_length=config.episode_length,
                             chunk_fn=chunk_fn, progress=progress))
    data = concatenate(parts)
    return dataclasses.replace(data, metadata={"policy": f"{len(parts)} snapshots of {entry['file']}'s run", "level": "medium-replay"})


def replay_steps(env_name: str, policy_dir: Path = POLICY_DIR) -> int:
    """Env steps the full medium-replay set holds (what training spent up to the medium snapshot)."""
    entry = _manifest_entry(load_manifest(policy_dir), env_name, "medium")
    return sum(int(s["steps_until_next"]) for s in entry.get("replay_snapshots", []))


def make_dataset(
    env_name: str,
    dataset: str,
    config: GenerateConfig = GenerateConfig(),
    *,
    policy_dir: Path = POLICY_DIR,
    progress: Callable[[int], None] = lambda n: None,
    chunk_cache: dict | None = None,
) -> Dataset:
    """Builds one D4RL-protocol dataset (`DATASETS`) for `env_name`, with a `metadata` record.

    `config.steps` is the size of `random`, `medium`, `expert`, of each half of
    `medium-expert`; for `medium-replay` (whose natural size is `replay_steps`) a smaller size
    is taken from every snapshot's slice in proportion.
    `chunk_cache`: a dict shared across calls reuses compiled chunks (`cached_chunk_fn`).
    """
    import jaxplan.envs as envs

    if dataset not in DATASETS:
        raise ValueError(f"unknown dataset {dataset!r}; valid: {DATASETS}")
    env = envs.make(env_name, episode_length=config.episode_length)
    key = jax.random.PRNGKey(config.seed)
    cache = {} if chunk_cache is None else chunk_cache
    if dataset == "random":
        data = collect(env, random_act(env.action_size), None, config.steps, key=key,
                       batch_episodes=config.batch_episodes, episode_length=config.episode_length, progress=progress)
        data = dataclasses.replace(data, metadata={"policy": "uniform random actions in [-1, 1]", "level": "random"})
    elif dataset in ("medium", "expert"):
        data = _policy_part(env, env_name, dataset, config.steps, key, config, policy_dir, progress, cache)
    elif dataset == "medium-expert":
        parts = [_policy_part(env, env_name, lvl, config.steps, jax.random.fold_in(key, i), config, policy_dir, progress, cache)
                 for i, lvl in enumerate(("medium", "expert"))]
        data = concatenate(parts)
    else:
        data = _replay_part(env, env_name, key, config, policy_dir, progress, cache)
    stats = episode_stats(data, env_name)
    meta = {
        **data.metadata,
        "env": env_name,
        "dataset": dataset,
        "seed": config.seed,
        "steps": stats["transitions"],
        "episodes": stats["episodes"],
        "mean_return": stats["return_mean"],
        "normalized_score": stats["normalized_score"],
        "stochastic_actions": dataset != "random",
        "generator": "jaxplan.data.generate",
    }
    return dataclasses.replace(data, metadata=meta)
