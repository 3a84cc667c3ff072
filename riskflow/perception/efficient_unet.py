"""A U-Net on an ImageNet-pretrained EfficientNet-Lite0 (or -Lite2) encoder, with MC dropout where the encoder ends.

The encoder gives features at strides 2, 4, 8, 16 and 32; the decoder
upsamples the deepest by 2 (bilinear), concatenates the next skip and applies
conv-BN-ReLU, down to stride 2, then a 1×1 conv gives class logits upsampled
bilinearly to the input. Dropout acts at the named points — by default the
encoder's output ("enc32") and the first two decoder blocks ("dec16",
"dec8"), the deepest part of the network, as Bayesian SegNet puts it in its
centre. "enc16" puts dropout before the last encoder stages instead, so that
they too vary across samples.

The interface is BayesianSegNet's, so the streaming MC statistics work
unchanged: `prefix(x)` runs everything before the first dropout once per
tile, `suffix(features, generators, window)` the rest once per batch of
samples, one torch.Generator per sample (masks from `dropout_mask`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from riskflow.perception.efficientnet import EfficientNetLite, fold_batch_norms, imagenet_encoder_state
from riskflow.perception.onednn import ConvAct
from riskflow.perception.segnet import Span, checked_arch, dropout_mask

ARCH_NAME = "efficientnet_lite0_unet"
LITE2_ARCH_NAME = "efficientnet_lite2_unet"
IMAGENET_MEAN = (127.0, 127.0, 127.0)  # EfficientNet-Lite's input scaling: (x − 127) / 128
IMAGENET_STD = (128.0, 128.0, 128.0)
DROPOUT_POINTS = ("enc16", "enc32", "dec16", "dec8", "dec4", "dec2")
DECODER_STRIDES = (16, 8, 4, 2)


@dataclass
class EncoderFeatures:
    """Skip features by stride, and the deepest computed so far (`h` at stride `at`)."""

    skips: dict[int, torch.Tensor]
    h: torch.Tensor
    at: int

    def shared(self) -> EncoderFeatures:
        """Features are shared by all samples of a tile as they are (broadcast in `suffix`)."""
        return self


def _expand(t: torch.Tensor, n: int) -> torch.Tensor:
    return t if t.shape[0] == n else t.expand(n, *t.shape[1:])


class DecoderBlock(nn.Module):
    """Bilinear ×2, concatenate the skip, 3×3 conv-BN-ReLU."""

    def __init__(self, cin: int, cskip: int, cout: int):
        super().__init__()
        self.conv = nn.Conv2d(cin + cskip, cout, 3, padding=1, bias=False)
        self.bn = nn.BatchNorm2d(cout)
        self.act = True  # False once `EfficientUNet.fused` has moved the ReLU into the conv

    def forward(self, h: torch.Tensor, skip: torch.Tensor, at: tuple[int, int] = (0, 0), region: Span | None = None) -> torch.Tensor:
        """The block's output, or its part over `region` ((r0, r1), (c0, c1)) of the skip's level, the same values.

        `h` covers its level from `at` (all of it without a region); over a region it must cover
        `block_input(region, skip size)`.
        """
        if region is None:
            up = F.interpolate(h, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            return self._conv(up, skip)
        grown = tuple((max(a - 1, 0), min(b + 1, n)) for (a, b), n in zip(region, skip.shape[-2:]))  # the 3×3 conv's input
        (lr, hr), (lc, hc) = (upsampled_from(a, b, n // 2) for (a, b), n in zip(grown, skip.shape[-2:]))
        part = h[..., lr - at[0] : hr - at[0], lc - at[1] : hc - at[1]]
        up = F.interpolate(part, size=(2 * (hr - lr), 2 * (hc - lc)), mode="bilinear", align_corners=False)
        (g0, g1), (k0, k1) = grown
        out = self._conv(up[..., g0 - 2 * lr : g1 - 2 * lr, k0 - 2 * lc : k1 - 2 * lc], skip[..., g0:g1, k0:k1])
        (r0, r1), (c0, c1) = region
        return out[..., r0 - g0 : r1 - g0, c0 - k0 : c1 - k0]  # exact here: a ring of border cells is dropped

    def _conv(self, up: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = torch.cat([up, _expand(skip, up.shape[0]).to(up.dtype)], 1)
        h = self.bn(self.conv(x))
        return F.relu(h) if self.act else h


def upsampled_from(a: int, b: int, n: int) -> tuple[int, int]:
    """The rows of an n-row input that rows [a, b) of its bilinear ×2 upsampling (align_corners False) depend on.

    Upsampled from just these rows, rows a..b-1 come out the same: only the
    first and last upsampled rows, which clamp at the part's edge, differ.
    """
    return max((a - 1) // 2, 0), min(b // 2 + 1, n)


def block_input(region: Span, size: tuple[int, int]) -> Span:
    """What a decoder block's `h` must cover for its output over `region` of a level of `size` (the skip's)."""
    grown = ((max(a - 1, 0), min(b + 1, n)) for (a, b), n in zip(region, size))
    return tuple(upsampled_from(a, b, n // 2) for (a, b), n in zip(grown, size))


class EfficientUNet(nn.Module):
    """EfficientNet-Lite0 encoder + U-Net decoder with MC dropout; `arch` round-trips through the constructor."""

    variant = "lite0"  # the encoder (riskflow.perception.efficientnet.VARIANTS)

    def __init__(
        self,
        num_classes: int,
        in_channels: int = 3,
        decoder: tuple[int, ...] | list[int] = (96, 64, 48, 32),
        dropout: float = 0.3,
        dropout_blocks: tuple[str, ...] | list[str] | None = None,
        mean: tuple[float, ...] | list[float] = IMAGENET_MEAN,
        std: tuple[float, ...] | list[float] = IMAGENET_STD,
    ):
        super().__init__()
        if dropout_blocks is None:
            dropout_blocks = ("enc32", "dec16", "dec8")
        dropout_blocks = checked_arch(DROPOUT_POINTS, dropout_blocks, f"dropout points of efficientnet_{self.variant}_unet", in_channels, mean, std, dropout)
        if len(decoder) != len(DECODER_STRIDES):
            raise ValueError(f"decoder needs {len(DECODER_STRIDES)} widths (strides {DECODER_STRIDES}), got {list(decoder)}")
        self.arch = {
            "num_classes": int(num_classes),
            "in_channels": int(in_channels),
            "decoder": [int(c) for c in decoder],
            "dropout": float(dropout),
            "dropout_blocks": dropout_blocks,
            "mean": [float(m) for m in mean],
            "std": [float(s) for s in std],
        }
        self.dropout_p = float(dropout)
        self.drop_at = set(self.arch["dropout_blocks"])
        self.register_buffer("mean", torch.tensor(self.arch["mean"]).view(1, -1, 1, 1))
        self.register_buffer("std", torch.tensor(self.arch["std"]).view(1, -1, 1, 1))
        self.encoder = EfficientNetLite(in_channels, self.variant)
        cin = self.encoder.channels(32)
        blocks = []
        for stride, cout in zip(DECODER_STRIDES, decoder):
            blocks.append(DecoderBlock(cin, self.encoder.channels(stride), cout))
            cin = cout
        self.decoder = nn.ModuleList(blocks)
        self.classifier = nn.Conv2d(cin, num_classes, 1)

    multiple = 32  # input height and width must be multiples of the encoder's output stride

    def load_imagenet_encoder(self, path=None) -> None:
        """Initialise the encoder from the ImageNet weights (strict mapping; see riskflow.perception.efficientnet)."""
        self.encoder.load_state_dict(imagenet_encoder_state(self.encoder, path), strict=True)

    def _drop(self, name: str, h: torch.Tensor, generators: list[torch.Generator] | None) -> torch.Tensor:
        if name not in self.drop_at or self.dropout_p == 0:
            return h
        if generators is None:
            return F.dropout(h, self.dropout_p, self.training)
        if h.shape[0] not in (1, len(generators)):
            raise ValueError(f"{len(generators)} generators for a batch of {h.shape[0]}")
        mask = dropout_mask(tuple(h.shape[1:]), 1.0 - self.dropout_p, generators, h.dtype, h.device)
        return h * mask

    def _encode(self, f: EncoderFeatures, until: int) -> EncoderFeatures:
        """Run the encoder from where `f` stands to stride `until`, keeping the skips."""
        skips = dict(f.skips)
        h, at = f.h, f.at
        ends = self.encoder.level_ends
        first = ends[at] + 1 if at else -1
        for stride, end in ends.items():
            if stride <= at or stride > until:
                continue
            h = self.encoder.run(h, first, end)
            first, at = end + 1, stride
            skips[stride] = h
        return EncoderFeatures(skips, h, at)

    def prefix(self, x: torch.Tensor) -> EncoderFeatures:
        """Normalise and run the encoder up to the first dropout point (mask-independent: once per tile)."""
        if x.shape[-2] % self.multiple or x.shape[-1] % self.multiple:
            raise ValueError(f"input {tuple(x.shape[-2:])} is not a multiple of {self.multiple}")
        dtype = self.mean.dtype  # normalise in fp32, then run in the weights' precision
        h = ((x.float() - self.mean.float()) / self.std.float()).to(dtype)
        return self._encode(EncoderFeatures({}, h, 0), 16 if "enc16" in self.drop_at else 32)

    def suffix(
        self, f: EncoderFeatures, generators: list[torch.Generator] | None = None, window: Span | None = None
    ) -> torch.Tensor:
        """From the prefix's features to logits (B, num_classes, H, W), or over `window` ((r0, r1), (c0, c1)).

        With `generators` (one per sample) dropout masks come from them
        whatever the training mode; without, dropout follows `self.training`.
        """
        h, at = self.decode(f, generators, window)
        return self.head(h, window, at)

    def head(self, h: torch.Tensor, window: Span | None = None, at: tuple[int, int] = (0, 0)) -> torch.Tensor:
        """Logits from the classifier's input `h` (its part from (row, col) `at` at stride 2), over `window` if given."""
        logits = F.interpolate(self.classifier(h), size=(h.shape[-2] * 2, h.shape[-1] * 2), mode="bilinear", align_corners=False)
        if window is None:
            return logits
        (r0, r1), (c0, c1) = window
        return logits[..., r0 - 2 * at[0] : r1 - 2 * at[0], c0 - 2 * at[1] : c1 - 2 * at[1]]

    feature_stride = 2  # the classifier's input is at half the input resolution

    def decode(
        self, f: EncoderFeatures, generators: list[torch.Generator] | None = None, window: Span | None = None
    ) -> tuple[torch.Tensor, tuple[int, int]]:
        """From the prefix's features to the classifier's input (B, decoder[-1], H/2, W/2), dropout as in `suffix`,
        and where it starts: with `window`, only the part the logits over it depend on, from (row, col) at stride 2."""
        n = len(generators) if generators is not None else f.h.shape[0]
        if f.at == 16:
            h16 = self._drop("enc16", f.h, generators)
            h = self.encoder.run(h16, self.encoder.level_ends[16] + 1, self.encoder.level_ends[32])
            skips = {**f.skips, 16: h16}
        else:
            h, skips = f.h, f.skips
        h = _expand(self._drop("enc32", h, generators), n)
        regions = self._regions(window, skips[2].shape[-2:], generators is not None)
        at = (0, 0)
        for stride, block, region in zip(DECODER_STRIDES, self.decoder, regions):
            h = self._drop(f"dec{stride}", block(h, skips[stride], at, region), generators)
            at = (region[0][0], region[1][0]) if region is not None else (0, 0)
        return h, at

    def classifier_input(self, x: torch.Tensor) -> torch.Tensor:
        """The features the classifier sees, at stride `feature_stride`, for input `x` (what novelty measures)."""
        return self.classifier_input_of(self.prefix(x))

    def classifier_input_of(self, f: EncoderFeatures) -> torch.Tensor:
        """`classifier_input` from the prefix's features of the input (dropout off), so a pass can share them."""
        return self.decode(f)[0]

    def _regions(self, window: Span | None, size2: tuple[int, int], masked: bool) -> list[Span | None]:
        """Per decoder block, the part of its output that the logits over `window` depend on (None: all of it).

        From the last block back, up to one whose output takes dropout masks (drawn over the whole level).
        """
        regions: list[Span | None] = [None] * len(DECODER_STRIDES)
        if window is None:
            return regions
        need = tuple(upsampled_from(a, b, n) for (a, b), n in zip(window, size2))  # the classifier's input
        for i in reversed(range(len(DECODER_STRIDES))):
            stride = DECODER_STRIDES[i]
            if masked and f"dec{stride}" in self.drop_at and self.dropout_p > 0:
                break
            regions[i] = need
            level = tuple(n * 2 // stride for n in size2)
            need = block_input(need, level)
        return regions

    def forward(self, x: torch.Tensor, generators: list[torch.Generator] | None = None) -> torch.Tensor:
        """Logits (B, num_classes, H, W) for pixel values 0..255."""
        return self.suffix(self.prefix(x), generators)

    def fused(self) -> EfficientUNet:
        """An eval-mode copy for inference only: every batch norm folded into its conv, and on the CPU every conv one
        oneDNN call with its activation as a post-op (riskflow.perception.onednn)."""
        m = copy.deepcopy(self).eval()
        fold_batch_norms(m.encoder)
        for block in m.decoder:
            block.conv = ConvAct(fuse_conv_bn_eval(block.conv, block.bn), "relu")
            block.bn = nn.Identity()
            block.act = None
        m.classifier = ConvAct(m.classifier)
        return m


class EfficientLite2UNet(EfficientUNet):
    """The same U-Net on the EfficientNet-Lite2 encoder (≈ 1.5× Lite0's encoder FLOPs): `efficientnet_lite2_unet`."""

    variant = "lite2"
