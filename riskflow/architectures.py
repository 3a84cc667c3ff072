"""The segmentation networks a checkpoint may hold, by the name its `arch` records.

`bayesian_segnet` is the paper's network (trained from scratch, fast);
`efficientnet_lite0_unet` a U-Net on an ImageNet-pretrained encoder. Both
split at their first dropout into `prefix` and `suffix`, which is all the MC
statistics need; `deep_ensemble` holds several of them, one per pass. A checkpoint without a name is a Bayesian SegNet (the first
format had only that one).
"""

from __future__ import annotations

from torch import nn

from riskflow.efficient_unet import ARCH_NAME as EFFICIENT_UNET
from riskflow.efficient_unet import EfficientUNet
from riskflow.ensemble import ARCH_NAME as ENSEMBLE
from riskflow.ensemble import DeepEnsemble
from riskflow.model import BayesianSegNet

ARCHITECTURES: dict[str, type[nn.Module]] = {
    "bayesian_segnet": BayesianSegNet,
    EFFICIENT_UNET: EfficientUNet,
    ENSEMBLE: DeepEnsemble,
}
DEFAULT_ARCH = "bayesian_segnet"


def arch_name(model: nn.Module) -> str:
    """The registered name of `model`'s class."""
    for name, cls in ARCHITECTURES.items():
        if type(model) is cls:
            return name
    raise ValueError(f"{type(model).__name__} is not a registered architecture ({sorted(ARCHITECTURES)})")


def build_model(name: str, num_classes: int, **arch) -> nn.Module:
    """A fresh network of architecture `name` (one of ARCHITECTURES) with the constructor keywords `arch`."""
    if name not in ARCHITECTURES:
        raise ValueError(f"unknown architecture {name!r} (one of {sorted(ARCHITECTURES)})")
    return ARCHITECTURES[name](num_classes, **arch)
