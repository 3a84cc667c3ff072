"""A convolution and its activation as one oneDNN call on the CPU at inference (what torch.compile emits there).

Eager PyTorch runs a conv, then ReLU or ReLU6 (a clamp) as a second pass over
the output; oneDNN applies the activation as a post-op while the output is
still in cache. On the EfficientNet-Lite0 U-Net the separate clamps cost ≈ 13%
of a pass, and eager 1×1 convolutions of batch 1 fall back to PyTorch's own
slow_conv2d; with this module every convolution of the prepared network is
one oneDNN call (benchmarks/README.md, perception: the chosen path). Anywhere
else — training, autograd, CUDA, a build without oneDNN — it is the plain
conv followed by the activation.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# name -> (oneDNN post-op, its scalars, the eager equivalent)
ACTIVATIONS = {
    None: ("none", [], lambda x: x),
    "relu": ("relu", [], F.relu),
    "relu6": ("hardtanh", [0.0, 6.0], F.relu6),
}
POINTWISE = getattr(torch.ops.mkldnn, "_convolution_pointwise", None) if torch.backends.mkldnn.is_available() else None
# oneDNN refuses bf16 convolutions on CPUs without AVX512 (or AVX-NE-CONVERT): there bf16 takes PyTorch's own path
ONEDNN_DTYPES = {torch.float32} | ({torch.bfloat16} if POINTWISE and torch.ops.mkldnn._is_mkldnn_bf16_supported() else set())


class ConvAct(nn.Module):
    """`conv` (with its own padding) then `act` (None, "relu" or "relu6"), fused on the CPU at inference."""

    def __init__(self, conv: nn.Conv2d, act: str | None = None):
        super().__init__()
        if act not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {list(ACTIVATIONS)}, got {act!r}")
        self.conv = conv
        self.act = act

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = self.conv
        attr, scalars, eager = ACTIVATIONS[self.act]
        if POINTWISE is not None and x.device.type == "cpu" and x.dtype in ONEDNN_DTYPES and not torch.is_grad_enabled():
            return POINTWISE(x, c.weight, c.bias, c.padding, c.stride, c.dilation, c.groups, attr, scalars, "")
        return eager(c(x))
