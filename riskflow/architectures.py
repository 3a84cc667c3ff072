"""Every segmentation network a checkpoint may hold, by the name its `arch` records.

The single networks of riskflow.networks plus `deep_ensemble`, which holds
several of them, one per pass. A checkpoint without a name is a Bayesian
SegNet (the first format had only that one).
"""

from __future__ import annotations

from torch import nn

from riskflow.ensemble import ARCH_NAME as ENSEMBLE
from riskflow.ensemble import DeepEnsemble
from riskflow.networks import NETWORKS, build_from, registered_name

ARCHITECTURES: dict[str, type[nn.Module]] = {**NETWORKS, ENSEMBLE: DeepEnsemble}
DEFAULT_ARCH = "bayesian_segnet"


def arch_name(model: nn.Module) -> str:
    """The registered name of `model`'s class."""
    return registered_name(model, ARCHITECTURES)


def build_model(name: str, num_classes: int, **arch) -> nn.Module:
    """A fresh network of architecture `name` (one of ARCHITECTURES) with the constructor keywords `arch`."""
    return build_from(ARCHITECTURES, name, num_classes, **arch)
