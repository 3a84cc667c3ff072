"""Label-free test-time adaptation of a trained network to the mosaic it segments.

Batch-norm statistics (AdaBN: Li et al. 2016, "Revisiting Batch Normalization
For Practical Domain Adaptation") are recomputed from the mosaic's own pixels,
so features are normalised as the target domain's instead of the training
domain's. Colour matching maps each input channel onto the training images'
colours through a lookup table: their mean and standard deviation (what
`inference.adapt: colour` does) or their quantiles (histogram matching).
Both read a fixed grid of windows of the mosaic, so the result depends on the
mosaic alone, never on tiling, scheduling or worker count.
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
def adapt_batchnorm(
    model: nn.Module, windows: np.ndarray, modules: Sequence[str] | None = None, batch: int = 16, weight: float = 1.0
) -> nn.Module:
    """A copy of `model` whose batch norms inside `modules` (names of submodules; None: all) hold the mean and
    (population) variance of their inputs over `windows` (N, C, h, w) pixel values 0..255 — or, with `weight`
    w < 1, (1 − w)·trained + w·adapted (the source prior of Schneider et al. 2020, "Improving robustness
    against common corruptions by covariate shift adaptation").

    The windows run in batches of `batch`, the chosen batch norms normalising by each batch's statistics
    (train mode), everything else — dropout included — in eval mode; each layer's sums of x and x² are
    pooled over all batches. With one batch each layer sees its inputs as at inference with the layers
    before it adapted; with several, its statistics are the pooled ones of what each batch gave it.
    """
    m = copy.deepcopy(model).eval()
    named = dict(m.named_modules())
    missing = [n for n in modules or () if n not in named]
    if missing:
        raise ValueError(f"no submodule {missing[0]!r} in {type(model).__name__}")
    layers = batchnorm_layers([named[n] for n in modules] if modules is not None else [m])
    if not layers:
        raise ValueError("no batch norm to adapt")
    sums = {id(bn): [0, 0.0, 0.0] for bn in layers}
    trained = {id(bn): (bn.running_mean.clone(), bn.running_var.clone()) for bn in layers}  # train mode updates them

    def record(bn, args):
        x = args[0].double()
        acc = sums[id(bn)]
        acc[0] += x.numel() // x.shape[1]
        acc[1] = acc[1] + x.sum((0, 2, 3))
        acc[2] = acc[2] + (x * x).sum((0, 2, 3))

    hooks = [bn.register_forward_pre_hook(record) for bn in layers]
    try:
        for bn in layers:
            bn.train()
        x = torch.from_numpy(np.ascontiguousarray(windows, dtype=np.float32))
        for i in range(0, len(x), batch):
            m(x[i : i + batch])
    finally:
        for h in hooks:
            h.remove()
        for bn in layers:
            bn.eval()
    for bn in layers:
        n, s1, s2 = sums[id(bn)]
        mean = s1 / n
        var = (s2 / n - mean * mean).clamp_min(0)
        old_mean, old_var = trained[id(bn)]
        bn.running_mean.copy_(old_mean.lerp(mean.to(old_mean.dtype), weight))
        bn.running_var.copy_(old_var.lerp(var.to(old_var.dtype), weight))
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
        share = np.bincount(ch, minlength=256) / ch.size
        mid = np.cumsum(share) - share / 2
        lut[c] = np.clip(np.rint(np.interp(mid, levels, reference[c])), 0, 255)
    return lut


def moments_lut(pixels: np.ndarray, mean: Sequence[float], std: Sequence[float], weight: float = 1.0) -> np.ndarray:
    """(C, 256) uint8 lookup tables that give 8-bit (C, ...) `pixels` the per-channel `mean` and `std` — or, with
    `weight` w < 1, (1 − w)·identity + w·that map: a partial step towards the reference colours."""
    flat = np.asarray(pixels, np.float64).reshape(pixels.shape[0], -1)
    v = np.arange(256.0)
    mu, sd = flat.mean(1)[:, None], np.maximum(flat.std(1), 1e-6)[:, None]
    matched = (v - mu) / sd * np.asarray(std, np.float64)[:, None] + np.asarray(mean, np.float64)[:, None]
    return np.clip(np.rint((1 - weight) * v + weight * matched), 0, 255).astype(np.uint8)


def apply_lut(image: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """Map each channel c of a (C, H, W) uint8 image through lut[c]."""
    return np.take_along_axis(lut, np.asarray(image, np.uint8).reshape(image.shape[0], -1), 1).reshape(image.shape)
