"""Build a planner from trained checkpoints (Decision Diffuser + inverse-dynamics ensemble)."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp

from jaxplan.diffusion import SamplerConfig, make_sampler, make_schedule, nfe_per_plan
from jaxplan.envs.rollout import Policy
from jaxplan.nets import make_unet
from jaxplan.planners.ensemble_action import PlannerConfig, PlannerParams, make_planner


@dataclasses.dataclass(frozen=True)
class LoadedModels:
    """A diffuser and an ensemble read from disk, with what the planner needs to use them."""

    diffuser_config: Any  # jaxplan.training.DiffuserTrainConfig
    ensemble_config: Any  # jaxplan.training.EnsembleTrainConfig
    params: PlannerParams


def load_models(diffuser_path: str, ensemble_path: str, env: str | None = None) -> LoadedModels:
    """Read a diffuser and an ensemble (workdirs or exported files), check they agree (and fit `env`)."""
    from jaxplan.training import load_diffuser, load_ensemble  # training pulls in orbax

    dcfg, dparams, dnorm = load_diffuser(diffuser_path)
    ecfg, eparams, enorm = load_ensemble(ensemble_path)
    if dcfg.env != ecfg.env:
        raise ValueError(f"diffuser {diffuser_path} is for {dcfg.env!r} but ensemble {ensemble_path} is for {ecfg.env!r}")
    if env is not None and dcfg.env != env:
        raise ValueError(f"the models are for {dcfg.env!r}, not {env!r}: pass --env {dcfg.env} or models trained on {env}")
    return LoadedModels(dcfg, ecfg, PlannerParams(dparams, eparams, dnorm, enorm))


SAMPLE_DTYPES = ("float32", "bfloat16")
"""Dtypes the denoiser's convolutions and matmuls may run in while sampling."""


def denoiser(unet_config: Any, unet_params: Any, conv_impl: str = "auto", sample_dtype: str = "float32") -> tuple[Any, Any]:
    """(apply fn, params) of the U-Net for sampling: convolutions by `conv_impl` ("xla", "matmul" or
    "auto", see `jaxplan.nets.conv`), matmuls and convolutions on `sample_dtype` operands (params cast once
    here; norms and activations stay float32)."""
    if sample_dtype not in SAMPLE_DTYPES:
        raise ValueError(f"sample_dtype must be one of {SAMPLE_DTYPES} (got {sample_dtype!r})")
    apply = make_unet(unet_config, conv_impl).apply  # make_unet checks conv_impl
    if sample_dtype == "float32":
        return apply, unet_params
    from jaxplan.training.train_state import cast_floating, mixed_precision

    return mixed_precision(apply, sample_dtype), cast_floating(unet_params, jnp.dtype(sample_dtype))


def sampler_from_models(
    models: LoadedModels,
    sampler: SamplerConfig | None = None,
    conv_impl: str = "auto",
    sample_dtype: str = "float32",
) -> tuple[Any, Any, SamplerConfig]:
    """The diffuser's plan sampler `sample(unet_params, keys, obs_normalized, target_return)`, the U-Net
    params it takes (cast for `sample_dtype`) and its config (by default the checkpoint's H and K)."""
    dcfg = models.diffuser_config
    scfg = sampler or SamplerConfig(horizon=dcfg.horizon, obs_dim=dcfg.obs_dim, steps=dcfg.diffusion_steps)
    denoise, unet_params = denoiser(dcfg.unet_config, models.params.unet, conv_impl, sample_dtype)
    return make_sampler(denoise, make_schedule(scfg.steps), scfg), unet_params, scfg


def planner_from_models(
    models: LoadedModels,
    method: str,
    *,
    delta: float | Any = 0.0,
    sampler: SamplerConfig | None = None,
    chunk_fractions: tuple[float, ...] | None = None,
    target_return: float = 0.9,
    conv_impl: str = "auto",
    sample_dtype: str = "float32",
) -> tuple[Policy, PlannerParams]:
    """The batch policy for `method` ("dd", "static", "ensemble_action") and its params.

    For "ensemble_action" the threshold travels in the returned params (`params.delta`, a float32
    scalar or [B] array), not in the policy: `params._replace(delta=...)` reuses one compiled
    rollout for any threshold. `conv_impl` and `sample_dtype` choose how the denoiser computes
    (see `denoiser`); the checkpoint is the same under every choice."""
    dcfg = models.diffuser_config
    sample, unet_params, scfg = sampler_from_models(models, sampler, conv_impl, sample_dtype)
    pcfg = PlannerConfig(method=method, horizon=dcfg.horizon, target_return=target_return, nfe_per_plan=nfe_per_plan(scfg))
    if chunk_fractions is not None:
        pcfg = pcfg.replace(chunk_fractions=tuple(chunk_fractions))
    elif method == "dd":
        pcfg = pcfg.replace(chunk_fractions=(1.0,))  # DD samples every episode every step
    policy = make_planner(sample, models.ensemble_config.ensemble_config, pcfg)
    params = models.params._replace(unet=unet_params)
    if method == "ensemble_action":
        params = params._replace(delta=jnp.asarray(delta, jnp.float32))
    return policy, params
