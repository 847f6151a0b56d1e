"""Behaviour policies for D4RL-protocol datasets: brax PPO or SAC training, snapshots, save/load.

A policy file is a pair, the brax way: `NAME.msgpack` holds the parameters (observation
normalizer statistics and policy network, via `flax.serialization`) and `NAME.json` holds the
network factory's arguments (plus free-form metadata) so the loader can rebuild the network;
its "algorithm" ("ppo" or "sac") names the brax factory. Both policies are MLPs with a
tanh-Gaussian head (brax's `NormalTanhDistribution`). `load_policy` returns the inference
function `act(params, obs, rng, deterministic) -> action`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterator, NamedTuple

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
from brax.training import types
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.sac import networks as sac_networks

from jaxplan.training import brax_compat

__all__ = [
    "NETWORK_FORMAT",
    "LoadedPolicy",
    "PPOConfig",
    "SACConfig",
    "Snapshot",
    "cpu_config",
    "gpu_config",
    "sac_cpu_config",
    "sac_gpu_config",
    "highest_matmul_precision",
    "load_policy",
    "make_act",
    "network_spec",
    "pick_medium",
    "replay_schedule",
    "save_policy",
    "config_to_json",
    "evaluate",
    "train_ppo",
    "train_sac",
]

NETWORK_FORMAT = "jaxplan-brax-policy-v1"


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """brax PPO settings; defaults are a GPU-scale run (see `cpu_config` for the CPU)."""

    num_timesteps: int = 50_000_000
    num_envs: int = 2048
    batch_size: int = 1024
    num_minibatches: int = 32
    num_updates_per_batch: int = 8
    unroll_length: int = 20
    discounting: float = 0.99
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-3
    reward_scaling: float = 1.0
    clipping_epsilon: float = 0.3
    gae_lambda: float = 0.95
    max_grad_norm: float | None = 1.0
    normalize_observations: bool = True
    episode_length: int = 1000
    num_evals: int = 26
    num_eval_envs: int = 128
    policy_hidden_layer_sizes: tuple[int, ...] = (64, 64, 64)
    value_hidden_layer_sizes: tuple[int, ...] = (256, 256, 256)
    seed: int = 0

    def env_steps_per_update(self) -> int:
        """Env steps one PPO training step consumes."""
        return self.batch_size * self.num_minibatches * self.unroll_length


def gpu_config(**overrides) -> PPOConfig:
    """A GPU run: 2048 envs, batch 1024 (brax's published PPO locomotion scale)."""
    return dataclasses.replace(PPOConfig(), **overrides)


def cpu_config(**overrides) -> PPOConfig:
    """A CPU run on a few cores: a small env batch, frequent evals for snapshots."""
    # Sample-efficient rather than parallel (MJX on a loaded 2-core CPU steps a few hundred
    # hoppers a second): 4096 steps per update from 16 envs, 10 epochs over them, as SB3's PPO.
    base = PPOConfig(
        num_timesteps=1_500_000,
        num_envs=16,
        batch_size=32,
        num_minibatches=4,
        num_updates_per_batch=10,
        unroll_length=32,
        entropy_cost=0.0,
        num_evals=31,
        num_eval_envs=16,
    )
    return dataclasses.replace(base, **overrides)


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """brax SAC settings; defaults are SAC's usual hyperparameters (Haarnoja et al. 2018) at GPU scale.

    Each training step brax steps `num_envs` envs once and then makes `grad_updates_per_step`
    gradient updates on batches of `batch_size`; `grad_updates_per_step == num_envs` is
    standard SAC's one update per env step. `num_timesteps` includes the `min_replay_size`
    prefill steps; `max_replay_size=None` keeps every transition (a buffer of `num_timesteps`).
    """

    num_timesteps: int = 5_000_000
    num_envs: int = 128
    batch_size: int = 256
    learning_rate: float = 3e-4
    discounting: float = 0.99
    reward_scaling: float = 1.0
    tau: float = 0.005
    min_replay_size: int = 10_000
    max_replay_size: int | None = None
    grad_updates_per_step: int = 128
    normalize_observations: bool = True
    episode_length: int = 1000
    num_evals: int = 26
    num_eval_envs: int = 128
    hidden_layer_sizes: tuple[int, ...] = (256, 256)  # policy and both Q networks
    seed: int = 0

    def updates_per_env_step(self) -> float:
        """Gradient updates per env step (1 in standard SAC)."""
        return self.grad_updates_per_step / self.num_envs


def sac_gpu_config(**overrides) -> SACConfig:
    """A GPU SAC run: 128 envs x 128 updates per step (one per env step); not measured on a GPU."""
    return dataclasses.replace(SACConfig(), **overrides)


def sac_cpu_config(**overrides) -> SACConfig:
    """A CPU SAC run: 16 envs x 16 updates per step (one update per env step), 1M steps, 26 evals."""
    # Measured for walker2d on a 2-core Intel Xeon (brax SAC, batch 256, 256x256 nets; env
    # steps/s of training epochs, evals excluded): 4 envs x 4 updates 79-85 (a second job
    # sharing the CPU), 16 x 16 99-106, 64 x 64 99, 16 x 16 over 2 XLA host devices 107; at
    # one update per env step the updates (about 8 ms each) bound it, not MJX (16 x 4: 270).
    # So 1M steps take about 2.8 h there; 16 envs keep the policy lag per step small.
    # Evals step every eval env for all 1000 steps (fallen walkers included): 10-65 s for 8.
    base = SACConfig(
        num_timesteps=1_000_000,
        num_envs=16,
        grad_updates_per_step=16,
        num_evals=26,
        num_eval_envs=8,
    )
    return dataclasses.replace(base, **overrides)


class Snapshot(NamedTuple):
    """Policy parameters at one point of training, with its env-step count."""

    step: int
    params: tuple[Any, Any]  # (normalizer state, policy params), host numpy
    walltime: float  # seconds since training started


@contextlib.contextmanager
def highest_matmul_precision() -> Iterator[None]:
    """Run with `jax_default_matmul_precision="highest"` (TF32 breaks RL on H100: playground #86)."""
    with jax.default_matmul_precision("highest"):
        yield


def network_spec(observation_size: int, action_size: int, config: PPOConfig | SACConfig) -> dict[str, Any]:
    """The JSON-able description `load_policy` rebuilds the policy network from."""
    if isinstance(config, SACConfig):
        algorithm, kwargs = "sac", {"hidden_layer_sizes": list(config.hidden_layer_sizes)}
    else:
        algorithm, kwargs = "ppo", {
            "policy_hidden_layer_sizes": list(config.policy_hidden_layer_sizes),
            "value_hidden_layer_sizes": list(config.value_hidden_layer_sizes),
        }
    return {
        "format": NETWORK_FORMAT,
        "algorithm": algorithm,
        "observation_size": int(observation_size),
        "action_size": int(action_size),
        "normalize_observations": bool(config.normalize_observations),
        "factory_kwargs": kwargs,
    }


_FACTORIES = {"ppo": ppo_networks.make_ppo_networks, "sac": sac_networks.make_sac_networks}


def _make_networks(spec: dict[str, Any]) -> ppo_networks.PPONetworks | sac_networks.SACNetworks:
    """Rebuilds brax's PPO or SAC networks from a `network_spec`."""
    if spec.get("format") != NETWORK_FORMAT or spec.get("algorithm") not in _FACTORIES:
        raise ValueError(f"unsupported policy spec (format {spec.get('format')!r}, algorithm {spec.get('algorithm')!r})")
    kw = {k: tuple(v) for k, v in spec["factory_kwargs"].items()}
    preprocess = running_statistics.normalize if spec["normalize_observations"] else (lambda x, y: x)
    return _FACTORIES[spec["algorithm"]](
        spec["observation_size"], spec["action_size"], preprocess_observations_fn=preprocess, **kw
    )


def _make_act(networks: ppo_networks.PPONetworks | sac_networks.SACNetworks) -> Callable[..., jax.Array]:
    """`act(params, obs, rng, deterministic)`: tanh(mean) or a sample of the policy's tanh-Gaussian.

    PPO and SAC policies alike: brax gives both a `NormalTanhDistribution` head, whose mode is
    tanh(mean) and whose sample is tanh of a Gaussian sample (as brax's inference functions).
    """
    dist = networks.parametric_action_distribution

    def act(params, obs: jax.Array, rng: jax.Array, deterministic: bool = False) -> jax.Array:
        logits = networks.policy_network.apply(params[0], params[1], obs)
        if deterministic:
            return dist.mode(logits)
        return dist.postprocess(dist.sample_no_postprocessing(logits, rng))

    return act


def _param_template(networks: ppo_networks.PPONetworks | sac_networks.SACNetworks, observation_size: int) -> tuple[Any, Any]:
    """Freshly initialised (normalizer, policy) params: the structure files are restored into."""
    norm = running_statistics.init_state(specs.Array((observation_size,), jnp.dtype("float32")))
    return norm, networks.policy_network.init(jax.random.PRNGKey(0))


def make_act(spec: dict[str, Any]) -> Callable[..., jax.Array]:
    """The inference function `act(params, obs, rng, deterministic)` of the network `spec` describes."""
    return _make_act(_make_networks(spec))


class LoadedPolicy(NamedTuple):
    """A policy read from disk: `act(params, obs, rng, deterministic)` and its params."""

    act: Callable[..., jax.Array]
    params: tuple[Any, Any]
    spec: dict[str, Any]
    metadata: dict[str, Any]


def _paths(path: str | os.PathLike) -> tuple[Path, Path]:
    """The (.msgpack, .json) pair of a policy path given with or without a suffix."""
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".msgpack", ".json") else p
    return stem.with_suffix(".msgpack"), stem.with_suffix(".json")


def save_policy(path: str | os.PathLike, params: tuple[Any, Any], spec: dict[str, Any], metadata: dict[str, Any] | None = None) -> Path:
    """Writes PATH.msgpack (normalizer + policy params) and PATH.json (spec + metadata)."""
    blob_path, json_path = _paths(path)
    blob_path.parent.mkdir(parents=True, exist_ok=True)
    norm, policy = jax.device_get((params[0], params[1]))
    state = {"normalizer": flax.serialization.to_state_dict(norm), "policy": flax.serialization.to_state_dict(policy)}
    blob_path.write_bytes(flax.serialization.msgpack_serialize(state))
    json_path.write_text(json.dumps({"network": spec, "metadata": metadata or {}}, indent=2, sort_keys=True) + "\n")
    return blob_path


def load_policy(path: str | os.PathLike) -> LoadedPolicy:
    """Reads a policy written by `save_policy` and rebuilds its inference function."""
    blob_path, json_path = _paths(path)
    for p in (blob_path, json_path):
        if not p.exists():
            raise FileNotFoundError(f"policy file {p} not found")
    meta = json.loads(json_path.read_text())
    spec = meta["network"]
    networks = _make_networks(spec)
    norm_t, policy_t = _param_template(networks, spec["observation_size"])
    state = flax.serialization.msgpack_restore(blob_path.read_bytes())
    try:
        norm = flax.serialization.from_state_dict(norm_t, state["normalizer"])
        policy = flax.serialization.from_state_dict(policy_t, state["policy"])
    except (KeyError, ValueError) as e:
        raise ValueError(f"{blob_path}: parameters do not match the network in {json_path}: {e}") from e
    shapes = lambda t: [np.shape(x) for x in jax.tree.leaves(t)]
    if shapes((norm, policy)) != shapes((norm_t, policy_t)):
        raise ValueError(f"{blob_path}: parameter shapes do not match the network in {json_path}")
    params = jax.tree.map(jnp.asarray, (norm, policy))
    return LoadedPolicy(_make_act(networks), params, spec, meta.get("metadata", {}))


def train_ppo(
    env,
    config: PPOConfig,
    on_snapshot: Callable[[Snapshot], None] = lambda s: None,
    on_eval: Callable[[int, dict[str, float]], None] = lambda step, metrics: None,
) -> tuple[list[Snapshot], dict[str, Any]]:
    """Trains brax PPO on `env` (a brax Env without its own time limit) at highest matmul precision.

    Args:
      env: e.g. `jaxplan.envs.make("hopper", episode_length=None)`; brax adds the time limit.
      config: PPO settings.
      on_snapshot: called with every parameter snapshot (one per eval, plus the initial one).
      on_eval: called with (env steps, eval metrics as floats) after every eval.

    Returns:
      (snapshots in training order, network spec for `save_policy`).
    """
    from brax.training.agents.ppo import train as ppo

    brax_compat.install()
    spec = network_spec(env.observation_size, env.action_size, config)
    snapshots: list[Snapshot] = []
    start = time.time()

    def policy_params_fn(step, make_policy, params):
        snap = Snapshot(int(step), jax.device_get((params[0], params[1])), time.time() - start)
        snapshots.append(snap)
        on_snapshot(snap)

    def progress_fn(step, metrics):
        on_eval(int(step), {k: float(np.asarray(v)) for k, v in metrics.items() if np.ndim(v) == 0})

    factory = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=config.policy_hidden_layer_sizes,
        value_hidden_layer_sizes=config.value_hidden_layer_sizes,
    )
    with highest_matmul_precision():
        ppo.train(
            environment=env,
            num_timesteps=config.num_timesteps,
            episode_length=config.episode_length,
            num_envs=config.num_envs,
            batch_size=config.batch_size,
            num_minibatches=config.num_minibatches,
            num_updates_per_batch=config.num_updates_per_batch,
            unroll_length=config.unroll_length,
            discounting=config.discounting,
            learning_rate=config.learning_rate,
            entropy_cost=config.entropy_cost,
            reward_scaling=config.reward_scaling,
            clipping_epsilon=config.clipping_epsilon,
            gae_lambda=config.gae_lambda,
            max_grad_norm=config.max_grad_norm,
            normalize_observations=config.normalize_observations,
            num_evals=config.num_evals,
            num_eval_envs=config.num_eval_envs,
            network_factory=factory,
            seed=config.seed,
            max_devices_per_host=1,
            progress_fn=progress_fn,
            policy_params_fn=policy_params_fn,
        )
    return snapshots, spec


def _recording_sac_factory(hidden_layer_sizes: tuple[int, ...], record: list):
    """brax's `make_sac_networks`, whose policy `init` appends the params it makes to `record`.

    brax SAC initialises its policy with one eager `policy_network.init` call; recording it
    gives the step-0 snapshot (the parameters training starts from) without a checkpoint.
    """

    def factory(observation_size, action_size, preprocess_observations_fn=types.identity_observation_preprocessor):
        nets = sac_networks.make_sac_networks(
            observation_size, action_size, preprocess_observations_fn=preprocess_observations_fn,
            hidden_layer_sizes=hidden_layer_sizes,
        )

        def init(key):
            params = nets.policy_network.init(key)
            if not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(params)):
                record.append(params)
            return params

        return nets.replace(policy_network=dataclasses.replace(nets.policy_network, init=init))

    return factory


def _read_checkpoint(path: Path, template: tuple[Any, Any]) -> tuple[Any, Any]:
    """(normalizer, policy params) from a brax checkpoint, as host numpy in `template`'s structure."""
    from brax.training import checkpoint

    norm, policy = checkpoint.load(path)
    norm = flax.serialization.from_state_dict(template[0], flax.serialization.to_state_dict(norm))
    policy = flax.serialization.from_state_dict(template[1], flax.serialization.to_state_dict(policy))
    return jax.tree.map(np.asarray, (norm, policy))


def train_sac(
    env,
    config: SACConfig,
    on_snapshot: Callable[[Snapshot], None] = lambda s: None,
    on_eval: Callable[[int, dict[str, float]], None] = lambda step, metrics: None,
) -> tuple[list[Snapshot], dict[str, Any]]:
    """Trains brax SAC on `env` (a brax Env without its own time limit) at highest matmul precision.

    The contract is `train_ppo`'s: one snapshot per eval plus the initial one, `on_eval` after
    every eval. brax 0.14.2's `sac.train` has no parameter callback, so each eval's parameters
    come back from the checkpoint brax writes just before that eval (`checkpoint_logdir`, a
    temporary directory here, each checkpoint deleted once read); the initial parameters are
    recorded as brax creates them.

    Returns:
      (snapshots in training order, network spec for `save_policy`).
    """
    from brax.training.agents.sac import train as sac

    brax_compat.install()
    spec = network_spec(env.observation_size, env.action_size, config)
    template = _param_template(_make_networks(spec), env.observation_size)
    snapshots: list[Snapshot] = []
    initial: list = []
    start = time.time()

    with tempfile.TemporaryDirectory(prefix="jaxplan_sac_") as ckpt_dir:

        def progress_fn(step, metrics):
            step = int(step)
            if step == 0:
                norm = running_statistics.init_state(specs.Array((env.observation_size,), jnp.dtype("float32")))
                params = jax.device_get((norm, initial[0]))
            else:
                path = Path(ckpt_dir) / f"{step:012d}"
                params = _read_checkpoint(path, template)
                shutil.rmtree(path, ignore_errors=True)
            snap = Snapshot(step, params, time.time() - start)
            snapshots.append(snap)
            on_snapshot(snap)
            on_eval(step, {k: float(np.asarray(v)) for k, v in metrics.items() if np.ndim(v) == 0})

        with highest_matmul_precision():
            sac.train(
                environment=env,
                num_timesteps=config.num_timesteps,
                episode_length=config.episode_length,
                num_envs=config.num_envs,
                num_eval_envs=config.num_eval_envs,
                learning_rate=config.learning_rate,
                discounting=config.discounting,
                seed=config.seed,
                batch_size=config.batch_size,
                num_evals=config.num_evals,
                normalize_observations=config.normalize_observations,
                max_devices_per_host=1,
                reward_scaling=config.reward_scaling,
                tau=config.tau,
                min_replay_size=config.min_replay_size,
                max_replay_size=config.max_replay_size,
                grad_updates_per_step=config.grad_updates_per_step,
                network_factory=_recording_sac_factory(tuple(config.hidden_layer_sizes), initial),
                progress_fn=progress_fn,
                checkpoint_logdir=ckpt_dir,
            )
    return snapshots, spec


def config_to_json(config: PPOConfig | SACConfig) -> dict[str, Any]:
    """A PPOConfig or SACConfig as a JSON-able dict."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(config).items()}


def evaluate(env_name: str, act: Callable[..., jax.Array], params: Any, *, episodes: int = 50, seed: int = 0, deterministic: bool = False) -> dict[str, float]:
    """Return and D4RL normalized score (mean/std) of `act` over `episodes` 1000-step episodes."""
    import jaxplan.envs as envs

    env = envs.make(env_name, episode_length=1000)
    policy = envs.per_episode_policy(lambda p, obs, rng: act(p, obs, rng, deterministic))
    result = envs.make_rollout(env, policy, 1000)(jax.random.PRNGKey(seed), episodes, params)
    returns = np.asarray(result.returns, np.float64)
    scores = np.asarray(envs.normalized_score(env_name, returns), np.float64)
    return {
        "episodes": int(episodes),
        "deterministic": bool(deterministic),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "score_mean": float(scores.mean()),
        "score_std": float(scores.std()),
        "length_mean": float(np.asarray(result.lengths).mean()),
    }


def pick_medium(measured: list[dict[str, Any]], lo: float = 30.0, hi: float = 70.0, target: float = 50.0) -> dict[str, Any] | None:
    """The earliest-trained measured snapshot whose score is in [lo, hi] nearest `target`, or None."""
    band = [m for m in measured if lo <= m["score_mean"] <= hi]
    return min(band, key=lambda m: (abs(m["score_mean"] - target), m["step"])) if band else None


def replay_schedule(steps: list[int], until: int) -> list[dict[str, int]]:
    """Snapshot k of a run runs for the env steps training spent between it and snapshot k+1, up to `until`."""
    steps = sorted(s for s in steps if s <= until)
    return [{"step": a, "steps_until_next": b - a} for a, b in zip(steps, steps[1:])]
