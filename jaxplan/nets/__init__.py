"""jaxplan.nets: the Decision Diffuser U-Net, MLPs and the inverse-dynamics Deep Ensemble."""

from jaxplan.nets.ensemble import Ensemble as Ensemble
from jaxplan.nets.ensemble import EnsembleConfig as EnsembleConfig
from jaxplan.nets.ensemble import ensemble_loss as ensemble_loss
from jaxplan.nets.ensemble import ensemble_uncertainty as ensemble_uncertainty
from jaxplan.nets.ensemble import make_ensemble as make_ensemble
from jaxplan.nets.ensemble import member_losses as member_losses
from jaxplan.nets.ensemble import predict as predict
from jaxplan.nets.mlp import MLP as MLP
from jaxplan.nets.conv import AUTO_MATMUL_MAX_ROWS as AUTO_MATMUL_MAX_ROWS
from jaxplan.nets.conv import conv1d_as_matmul as conv1d_as_matmul
from jaxplan.nets.conv import resolve_conv_impl as resolve_conv_impl
from jaxplan.nets.unet import CONV_IMPL_NAMES as CONV_IMPL_NAMES
from jaxplan.nets.unet import CONV_IMPLS as CONV_IMPLS
from jaxplan.nets.unet import TemporalUnet as TemporalUnet
from jaxplan.nets.unet import UnetConfig as UnetConfig
from jaxplan.nets.unet import UnetNetwork as UnetNetwork
from jaxplan.nets.unet import count_params as count_params
from jaxplan.nets.unet import dummy_unet_inputs as dummy_unet_inputs
from jaxplan.nets.unet import make_unet as make_unet
from jaxplan.nets.unet import unet_forward_flops as unet_forward_flops
from jaxplan.nets.unet import unet_param_count as unet_param_count

__all__ = [
    "AUTO_MATMUL_MAX_ROWS",
    "CONV_IMPL_NAMES",
    "CONV_IMPLS",
    "Ensemble",
    "EnsembleConfig",
    "MLP",
    "TemporalUnet",
    "UnetConfig",
    "UnetNetwork",
    "conv1d_as_matmul",
    "count_params",
    "dummy_unet_inputs",
    "ensemble_loss",
    "ensemble_uncertainty",
    "make_ensemble",
    "make_unet",
    "member_losses",
    "predict",
    "resolve_conv_impl",
    "unet_forward_flops",
    "unet_param_count",
]
