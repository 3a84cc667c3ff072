"""Label-free test-time adaptation of a trained network to the mosaic it segments.

Batch-norm statistics (AdaBN: Li et al. 2016, "Revisiting Batch Normalization
For Practical Domain Adaptation") are recomputed from the mosaic's own pixels,
so features are normalised as the target domain's instead of the training
domain's. Colour matching maps each input channel's distribution onto the
training images' (a per-channel lookup table from quantiles). Both read a
fixed grid of windows of the mosaic, so the result depends on the mosaic
alone, never on tiling, scheduling or worker count.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

QUANTILE_LEVELS = np.linspace(0.0, 1.0, 257)  # the colour reference: per-channel quantiles at these levels


def window_grid(shape: tuple[int, int], size: int = 256, count: int = 16) -> list[tuple[int, int]]:
    """Top-left corners of ≤ `count` size × size windows on an evenly spaced grid covering an (H, W) image.

    A k × k grid (k² ≤ count) with the outer windows touching the edges; a side shorter than `size`
    gives one window there (the caller's window is then cut to the image).
    """
    k = max(1, int(np.sqrt(count)))
    axes = [np.unique(np.linspace(0, max(n - size, 0), k).round().astype(int)) for n in shape]
    return [(int(r), int(c)) for r in axes[0] for c in axes[1]]


def grid_windows(image: np.ndarray, size: int = 256, count: int = 16, multiple: int = 32) -> np.ndarray:
    """(N, C, s, s) windows of a (C, H, W) image at `window_grid`'s corners, s = min(size, H, W) cut to a `multiple`."""
    s = min(size, *image.shape[1:]) // multiple * multiple
    if s == 0:
        raise ValueError(f"image {image.shape[1:]} is smaller than one {multiple}-pixel window")
    return np.stack([image[:, r : r + s, c : c + s] for r, c in window_grid(image.shape[1:], s, count)])


def batchnorm_layers(modules: Sequence[nn.Module]) -> list[nn.BatchNorm2d]:
    """Every BatchNorm2d inside `modules`, in order, each once."""
    seen: dict[int, nn.BatchNorm2d] = {}
    for m in modules:
        for sub in m.modules():
            if isinstance(sub, nn.BatchNorm2d):
                seen.setdefault(id(sub), sub)
    return list(seen.values())


@torch.no_grad()
def adapt_batchnorm(model: nn.Module, windows: np.ndarray, modules: Sequence[str] | None = None) -> nn.Module:
    """A copy of `model` whose batch norms inside `modules` (names of submodules; None: all) hold the mean and
    variance of their inputs over `windows` (N, C, h, w) pixel values 0..255.

    One forward pass of all windows as one batch, the chosen batch norms in train mode with a cumulative
    average (momentum None), everything else — dropout included — in eval mode: each layer's statistics are
    those of its inputs when the layers before it are already adapted, as at inference.
    """
    m = copy.deepcopy(model).eval()
    named = dict(m.named_modules())
    missing = [n for n in modules or () if n not in named]
    if missing:
        raise ValueError(f"no submodule {missing[0]!r} in {type(model).__name__}")
    layers = batchnorm_layers([named[n] for n in modules] if modules is not None else [m])
    if not layers:
        raise ValueError("no batch norm to adapt")
    saved = [bn.momentum for bn in layers]
    for bn in layers:
        bn.reset_running_stats()
        bn.momentum = None
        bn.train()
    m(torch.from_numpy(np.ascontiguousarray(windows, dtype=np.float32)))
    for bn, momentum in zip(layers, saved):
        bn.momentum = momentum
        bn.eval()
    return m


def channel_quantiles(pixels: np.ndarray, levels: np.ndarray = QUANTILE_LEVELS) -> np.ndarray:
    """(C, L) per-channel quantiles of (C, ...) pixels at `levels`."""
    flat = np.asarray(pixels).reshape(pixels.shape[0], -1)
    return np.quantile(flat, levels, axis=1).T


def colour_lut(pixels: np.ndarray, reference: np.ndarray, levels: np.ndarray = QUANTILE_LEVELS) -> np.ndarray:
    """(C, 256) uint8 lookup tables that give 8-bit (C, ...) `pixels` the per-channel distribution `reference`
    ((C, L) quantiles at `levels`): value v goes to the reference quantile at v's mid-rank in `pixels`."""
    flat = np.asarray(pixels, np.uint8).reshape(pixels.shape[0], -1)
    lut = np.empty((flat.shape[0], 256), np.uint8)
    for c, ch in enumerate(flat):
        cdf = np.cumsum(np.bincount(ch, minlength=256)) / ch.size
        mid = cdf - np.bincount(ch, minlength=256) / (2 * ch.size)
        lut[c] = np.clip(np.rint(np.interp(mid, levels, reference[c])), 0, 255)
    return lut


def apply_lut(image: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """Map each channel c of a (C, H, W) uint8 image through lut[c]."""
    return np.take_along_axis(lut, np.asarray(image, np.uint8).reshape(image.shape[0], -1), 1).reshape(image.shape)
