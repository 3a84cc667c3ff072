"""A deep ensemble (Lakshminarayanan et al. 2017): M networks of one architecture trained from different seeds.

Pass t of the tile statistics runs member t mod M (riskflow.mc_dropout), so
ensembling combines with MC dropout and test-time augmentation. Members stay
whole networks: each keeps its own prefix/suffix split, and the checkpoint
holds them side by side ("members.i.…" keys, fp16 storage keeps M = 2 at
≈ 14 MB for the EfficientNet-Lite0 U-Net).
"""

from __future__ import annotations

import copy
import math

from torch import nn

from riskflow.networks import NETWORKS, build_from, registered_name

ARCH_NAME = "deep_ensemble"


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
            if name == ARCH_NAME:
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
