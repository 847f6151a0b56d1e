"""jaxplan.diffusion: cosine DDPM schedule, epsilon-prediction loss and the guided sampler."""

from jaxplan.diffusion.loss import diffusion_loss as diffusion_loss
from jaxplan.diffusion.loss import inpaint as inpaint
from jaxplan.diffusion.loss import loss_weights as loss_weights
from jaxplan.diffusion.loss import make_diffusion_loss as make_diffusion_loss
from jaxplan.diffusion.loss import noisy_inputs as noisy_inputs
from jaxplan.diffusion.sampler import SamplerConfig as SamplerConfig
from jaxplan.diffusion.sampler import make_sampler as make_sampler
from jaxplan.diffusion.sampler import nfe_per_plan as nfe_per_plan
from jaxplan.diffusion.schedule import Schedule as Schedule
from jaxplan.diffusion.schedule import cosine_beta_schedule as cosine_beta_schedule
from jaxplan.diffusion.schedule import make_schedule as make_schedule
from jaxplan.diffusion.schedule import predict_start_from_noise as predict_start_from_noise
from jaxplan.diffusion.schedule import q_posterior as q_posterior
from jaxplan.diffusion.schedule import q_sample as q_sample

__all__ = [
    "Schedule",
    "SamplerConfig",
    "cosine_beta_schedule",
    "diffusion_loss",
    "inpaint",
    "loss_weights",
    "make_diffusion_loss",
    "make_sampler",
    "make_schedule",
    "nfe_per_plan",
    "noisy_inputs",
    "predict_start_from_noise",
    "q_posterior",
    "q_sample",
]
