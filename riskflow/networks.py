"""The single segmentation networks, by the name a checkpoint's `arch` records.

`bayesian_segnet` is the paper's network (trained from scratch, fast);
`efficientnet_lite0_unet` a U-Net on an ImageNet-pretrained encoder. Both
split at their first dropout into `prefix` and `suffix`, which is all the MC
statistics need. Ensembles of them are in riskflow.ensemble; every
architecture a checkpoint may hold is in riskflow.architectures.
"""

from __future__ import annotations

from torch import nn

from riskflow.efficient_unet import ARCH_NAME as EFFICIENT_UNET
from riskflow.efficient_unet import EfficientUNet
from riskflow.model import BayesianSegNet

NETWORKS: dict[str, type[nn.Module]] = {"bayesian_segnet": BayesianSegNet, EFFICIENT_UNET: EfficientUNet}


def registered_name(model: nn.Module, registry: dict[str, type[nn.Module]]) -> str:
    """The name under which `model`'s class is in `registry`."""
    for name, cls in registry.items():
        if type(model) is cls:
            return name
    raise ValueError(f"{type(model).__name__} is not a registered architecture ({sorted(registry)})")


def build_from(registry: dict[str, type[nn.Module]], name: str, num_classes: int, **arch) -> nn.Module:
    """A fresh network of architecture `name` (one of `registry`) with the constructor keywords `arch`."""
    if name not in registry:
        raise ValueError(f"unknown architecture {name!r} (one of {sorted(registry)})")
    return registry[name](num_classes, **arch)
