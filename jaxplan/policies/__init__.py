"""jaxplan.policies: behaviour policies (brax PPO) for D4RL-protocol datasets, and the committed ones."""

from jaxplan.policies.behavior import (
    NETWORK_FORMAT,
    LoadedPolicy,
    PPOConfig,
    Snapshot,
    config_to_json,
    cpu_config,
    evaluate,
    gpu_config,
    highest_matmul_precision,
    load_policy,
    make_act,
    network_spec,
    pick_medium,
    replay_schedule,
    save_policy,
    train_ppo,
)

__all__ = [
    "NETWORK_FORMAT",
    "LoadedPolicy",
    "PPOConfig",
    "Snapshot",
    "config_to_json",
    "cpu_config",
    "evaluate",
    "gpu_config",
    "highest_matmul_precision",
    "load_policy",
    "make_act",
    "network_spec",
    "pick_medium",
    "replay_schedule",
    "save_policy",
    "train_ppo",
]
