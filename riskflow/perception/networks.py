"""Every segmentation network a checkpoint may hold, by the name its `arch` records: the one registry.

The single networks: `bayesian_segnet`, the paper's network (trained from
scratch, fast), and `efficientnet_lite0_unet` / `efficientnet_lite2_unet`, a
U-Net on an ImageNet-pretrained encoder. Both split at their first dropout into `prefix` and `suffix`, which is
all the MC statistics need. `deep_ensemble` (Lakshminarayanan et al. 2017)
holds M of them trained from different seeds: pass t of the tile statistics
runs member t mod M (riskflow.perception.mc_dropout), so ensembling combines
with MC dropout and test-time augmentation. Members stay whole networks, each
with its own prefix/suffix split, side by side in the checkpoint
("members.i.…" keys). A checkpoint without a name is a Bayesian SegNet (the
first format had only that one).
"""

from __future__ import annotations

import copy
import math

from torch import nn

from riskflow.perception.efficient_unet import ARCH_NAME as EFFICIENT_UNET
from riskflow.perception.efficient_unet import LITE2_ARCH_NAME, EfficientLite2UNet, EfficientUNet
from riskflow.perception.segnet import BayesianSegNet

NETWORKS: dict[str, type[nn.Module]] = {
    "bayesian_segnet": BayesianSegNet,
    EFFICIENT_UNET: EfficientUNet,
    LITE2_ARCH_NAME: EfficientLite2UNet,
}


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


ENSEMBLE = "deep_ensemble"


class DeepEnsemble(nn.Module):
    """M member networks; `arch` = {num_classes, in_channels, members: [member arch with its name]}."""

    def __init__(self, num_classes: int, members: list[dict], in_channels: int = 3):
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
        nets = []
        for spec in members:
            spec = dict(spec)
            name = spec.pop("name")
            if name == ENSEMBLE:
                raise ValueError("an ensemble member cannot be an ensemble")
            nets.append(build_from(NETWORKS, name, num_classes, **{**spec, "in_channels": in_channels}))
        self.members = nn.ModuleList(nets)
        self.arch = {"num_classes": int(num_classes), "in_channels": int(in_channels), "members": [dict(m) for m in members]}
        self.classifier = nets[0].classifier  # the weights' dtype, as the members' prefix reads it

    @property
    def multiple(self) -> int:
        """Input sizes must be multiples of every member's multiple."""
        return math.lcm(*(m.multiple for m in self.members))

    def forward(self, x, generators=None):
        """Member 0's logits (the ensemble is used pass by pass; see mc_dropout.pass_logits)."""
        return self.members[0](x, generators)

    @property
    def feature_stride(self) -> int:
        """Member 0's: novelty is measured on the first member's features."""
        return self.members[0].feature_stride

    def classifier_input(self, x):
        """Member 0's classifier input (riskflow.perception.novelty fits and scores those)."""
        return self.members[0].classifier_input(x)

    def fused(self) -> DeepEnsemble:
        """An eval-mode copy with every member fused for inference."""
        m = copy.deepcopy(self).eval()
        m.members = nn.ModuleList([net.fused() for net in self.members])
        m.classifier = m.members[0].classifier
        return m


def ensemble_of(models: list[nn.Module]) -> DeepEnsemble:
    """The ensemble of trained `models` (same classes and input bands), their weights copied in."""
    first = models[0].arch
    specs = []
    for m in models:
        if (m.arch["num_classes"], m.arch["in_channels"]) != (first["num_classes"], first["in_channels"]):
            raise ValueError("ensemble members must share the class table and the input bands")
        spec = {k: v for k, v in m.arch.items() if k not in ("num_classes", "in_channels")}
        specs.append({"name": registered_name(m, NETWORKS), **spec})
    ens = DeepEnsemble(first["num_classes"], specs, first["in_channels"])
    for target, source in zip(ens.members, models):
        target.load_state_dict(source.state_dict(), strict=True)
    return ens.eval()


ARCHITECTURES: dict[str, type[nn.Module]] = {**NETWORKS, ENSEMBLE: DeepEnsemble}
DEFAULT_ARCH = "bayesian_segnet"


def arch_name(model: nn.Module) -> str:
    """The registered name of `model`'s class."""
    return registered_name(model, ARCHITECTURES)


def build_model(name: str, num_classes: int, **arch) -> nn.Module:
    """A fresh network of architecture `name` (one of ARCHITECTURES) with the constructor keywords `arch`."""
    return build_from(ARCHITECTURES, name, num_classes, **arch)
