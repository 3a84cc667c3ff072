"""Novelty: how unlike the training data a pixel is, from the density of the network's own features.

Feature-density uncertainty in the manner of DDU (Mukhoti et al. 2021): per class c a Gaussian
N(μ_c, Σ_c) over the classifier's input features (dropout off) of the training pixels whose ground
truth is c — or, with `layer`, over one block's output (a SegNet's "dec4", say: a network that
collapses an unseen surface onto a known class by its last layer may still tell it apart earlier). A pixel's raw score is its smallest squared Mahalanobis distance over the classes, or
with `relative` that distance minus the one to a single Gaussian over all training pixels (relative
Mahalanobis, Ren et al. 2021), which discounts directions in which every class varies. Σ_c is shrunk
towards its diagonal by `shrinkage` (1: diagonal, 0: full). The score map is smoothed by a Gaussian of
`smoothing` feature pixels (errors come in regions, not speckle) and divided by `threshold`, its
`quantile` over the training pixels: novelty > 1 means "unlike the training data".

The statistics travel in the checkpoint's metadata ("novelty", plain JSON) and are checked when read.
A network is scored on its first ensemble member's features; images are processed in tiles with a
halo, as the inference does.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from scipy.ndimage import gaussian_filter
from torch import nn

from riskflow.classes import NODATA_LABEL
from riskflow.perception.mc_dropout import model_input

METHOD = "class-conditional Gaussians on the classifier's input features"
CLASSIFIER = "classifier"  # the layer whose features are the classifier's input
FIT_TILE, FIT_HALO = 512, 32


class NoveltyError(ValueError):
    """Novelty statistics that cannot be used; the message says which value is wrong in one line."""


@dataclass(frozen=True)
class NoveltyStatistics:
    """Per-class Gaussians (and the all-class one) of the classifier's input features, and the scaling."""

    means: np.ndarray  # (C, D); a class without training pixels has NaN rows and is skipped
    whiten: np.ndarray  # (C, D, D): W with (z − μ)ᵀ Σ⁻¹ (z − μ) = ‖(z − μ) W‖²
    background_mean: np.ndarray  # (D,)
    background_whiten: np.ndarray  # (D, D)
    counts: np.ndarray  # (C,) training feature pixels per class
    relative: bool
    shrinkage: float
    smoothing: float  # Gaussian σ in feature pixels
    quantile: float
    layer: str = CLASSIFIER  # whose features: the classifier's input, or a block of the network (block_features)
    threshold: float = 1.0  # raw (smoothed) score at `quantile` of the training pixels
    fitted_on: list[str] = field(default_factory=list)

    @property
    def method(self) -> str:
        kind = "relative Mahalanobis" if self.relative else "Mahalanobis"
        on = METHOD if self.layer == CLASSIFIER else f"class-conditional Gaussians on block {self.layer}'s features"
        return f"{kind} distance to {on} (shrinkage {self.shrinkage:g}, smoothing {self.smoothing:g} px)"

    def to_meta(self) -> dict:
        """Plain JSON for the checkpoint's metadata."""
        return {
            "method": self.method,
            "means": self.means.tolist(),
            "whiten": self.whiten.tolist(),
            "background_mean": self.background_mean.tolist(),
            "background_whiten": self.background_whiten.tolist(),
            "counts": self.counts.tolist(),
            "relative": self.relative,
            "shrinkage": self.shrinkage,
            "smoothing": self.smoothing,
            "quantile": self.quantile,
            "layer": self.layer,
            "threshold": self.threshold,
            "fitted_on": list(self.fitted_on),
        }

    @classmethod
    def from_meta(cls, meta: dict, model: nn.Module | None = None) -> NoveltyStatistics:
        """The statistics in a checkpoint's meta["novelty"], checked: shapes, finite values, threshold > 0, and with
        `model` that the network has their layer and its feature count."""
        try:
            means = np.asarray(meta["means"], dtype=np.float64)
            whiten = np.asarray(meta["whiten"], dtype=np.float64)
            stats = cls(
                means=means,
                whiten=whiten,
                background_mean=np.asarray(meta["background_mean"], dtype=np.float64),
                background_whiten=np.asarray(meta["background_whiten"], dtype=np.float64),
                counts=np.asarray(meta["counts"], dtype=np.int64),
                relative=bool(meta["relative"]),
                shrinkage=float(meta["shrinkage"]),
                smoothing=float(meta["smoothing"]),
                quantile=float(meta["quantile"]),
                layer=str(meta.get("layer", CLASSIFIER)),
                threshold=float(meta["threshold"]),
                fitted_on=list(meta.get("fitted_on", [])),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise NoveltyError(f"novelty statistics are incomplete or malformed ({type(e).__name__}: {e})") from None
        c, d = means.shape if means.ndim == 2 else (0, 0)
        if not d or whiten.shape != (c, d, d) or stats.background_mean.shape != (d,) or stats.background_whiten.shape != (d, d):
            raise NoveltyError(f"novelty statistics have inconsistent shapes (means {means.shape}, whiten {whiten.shape})")
        if model is not None and d != (features := feature_count(model, stats.layer)):
            raise NoveltyError(f"novelty statistics are for {d} features, the network's {stats.layer} has {features}")
        fitted = stats.counts > 0
        for name, value in (("means", means[fitted]), ("whiten", whiten[fitted]), ("background_mean", stats.background_mean),
                            ("background_whiten", stats.background_whiten)):  # fmt: skip
            if not np.isfinite(value).all():
                raise NoveltyError(f"novelty statistic '{name}' holds a non-finite value")
        if not fitted.any():
            raise NoveltyError("novelty statistics have no fitted class")
        if not (math.isfinite(stats.threshold) and stats.threshold > 0):
            raise NoveltyError(f"novelty threshold must be a finite number > 0, got {stats.threshold}")
        if not (math.isfinite(stats.smoothing) and stats.smoothing >= 0):
            raise NoveltyError(f"novelty smoothing must be ≥ 0, got {stats.smoothing}")
        return stats


def stored_novelty(meta: dict, model: nn.Module | None = None) -> NoveltyStatistics | None:
    """The checkpoint's novelty statistics (checked, against `model` when given), or None when it has none."""
    return None if meta.get("novelty") is None else NoveltyStatistics.from_meta(meta["novelty"], model)


def _network(model: nn.Module, layer: str) -> nn.Module:
    """The network whose features novelty measures (an ensemble's first member), checked to have `layer`."""
    net = model.members[0] if hasattr(model, "members") else model
    if layer != CLASSIFIER and layer not in getattr(net, "names", ()):
        have = ", ".join([CLASSIFIER, *getattr(net, "names", ())])
        raise NoveltyError(f"novelty layer {layer!r}: this network has no such block (it has {have})")
    return net


def feature_count(model: nn.Module, layer: str = CLASSIFIER) -> int:
    """D: the number of channels the classifier sees, or block `layer` puts out."""
    net = _network(model, layer)
    if layer == CLASSIFIER:  # an inference-prepared network's classifier is a ConvAct around its conv
        return int(getattr(net.classifier, "conv", net.classifier).in_channels)
    return int([m for m in net.blocks[layer].modules() if isinstance(m, nn.Conv2d)][-1].out_channels)


def feature_stride(model: nn.Module, layer: str = CLASSIFIER) -> int:
    """The stride of `layer`'s features relative to the image."""
    net = _network(model, layer)
    return net.feature_stride if layer == CLASSIFIER else net.block_stride(layer)


@torch.inference_mode()
def classifier_features(model: nn.Module, image: np.ndarray, layer: str = CLASSIFIER) -> np.ndarray:
    """(D, h, w) float32 classifier-input features (or block `layer`'s) of a (C, H, W) image at their stride.

    `model` is an inference-prepared network (mc_dropout.inference_model): eval mode, dropout off.
    """
    x = model_input(model, image)
    device, precision = model.inference
    net = _network(model, layer)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=device.type == "cuda" and precision == "bf16"):
        z = net.classifier_input(x) if layer == CLASSIFIER else net.block_features(x, layer)
    return _image_features(z, image.shape[1:], feature_stride(model, layer))


def _image_features(z: torch.Tensor, size: tuple[int, int], s: int) -> np.ndarray:
    """A batch-1 feature map (1, D, h', w') of the padded input → (D, h, w) float32 over the image of `size` only."""
    return z[0, :, : -(-size[0] // s), : -(-size[1] // s)].float().cpu().numpy()


def whitening(cov: np.ndarray, shrinkage: float) -> np.ndarray:
    """W = the Cholesky factor of the inverse of cov shrunk towards its diagonal, with a small ridge."""
    d = cov.shape[0]
    shrunk = (1 - shrinkage) * cov + shrinkage * np.diag(np.diag(cov))
    shrunk = shrunk + 1e-6 * (np.trace(shrunk) / d + 1e-12) * np.eye(d)
    return np.linalg.cholesky(np.linalg.inv(shrunk))


def raw_scores(stats: NoveltyStatistics, z: np.ndarray) -> np.ndarray:
    """The unsmoothed score of features (D, h, w): min over fitted classes of the (relative) squared distance."""
    d, h, w = z.shape
    x = torch.from_numpy(np.ascontiguousarray(z.reshape(d, -1).T, dtype=np.float32))
    best = None
    background = 0.0
    if stats.relative:
        y = (x - torch.from_numpy(stats.background_mean.astype(np.float32))) @ torch.from_numpy(stats.background_whiten.astype(np.float32))
        background = (y * y).sum(1)
    for c in np.flatnonzero(stats.counts > 0):
        y = (x - torch.from_numpy(stats.means[c].astype(np.float32))) @ torch.from_numpy(stats.whiten[c].astype(np.float32))
        dist = (y * y).sum(1) - background
        best = dist if best is None else torch.minimum(best, dist)
    return best.numpy().reshape(h, w)


def smoothed(stats: NoveltyStatistics, z: np.ndarray) -> np.ndarray:
    """The raw score map of features z (D, h, w), smoothed by the statistics' Gaussian."""
    score = raw_scores(stats, z)
    return gaussian_filter(score, stats.smoothing, mode="reflect") if stats.smoothing > 0 else score


def novelty_map(model: nn.Module, image: np.ndarray, stats: NoveltyStatistics) -> np.ndarray:
    """(H, W) float32 novelty of a (C, H, W) image: smoothed score / threshold, upsampled to the pixels.

    Smoothing runs over the whole image: give it the tile with its halo and crop the core.
    """
    return _novelty_of(model, classifier_features(model, image, stats.layer), image.shape[1:], stats)


def novelty_from_features(net: nn.Module, z: torch.Tensor, size: tuple[int, int], stats: NoveltyStatistics) -> np.ndarray:
    """`novelty_map` of an image of `size` from the classifier input z (1, D, h', w') `net` computed of it.

    What mc_dropout's `on_features` hands over: the identity view's pass serves novelty too. Only the
    classifier-input layer can be read this way.
    """
    if stats.layer != CLASSIFIER:
        raise NoveltyError(f"novelty layer {stats.layer!r}: only {CLASSIFIER!r} can be read from a pass")
    return _novelty_of(net, _image_features(z, size, net.feature_stride), size, stats)


def _novelty_of(model: nn.Module, z: np.ndarray, size: tuple[int, int], stats: NoveltyStatistics) -> np.ndarray:
    """Features (D, h, w) of an image of `size` → its (H, W) float32 novelty (smoothed score / threshold)."""
    s = feature_stride(model, stats.layer)
    score = smoothed(stats, z) / stats.threshold
    h, w = size
    if s > 1:
        t = torch.from_numpy(np.ascontiguousarray(score, dtype=np.float32))[None, None]
        score = F.interpolate(t, scale_factor=s, mode="bilinear", align_corners=False)[0, 0].numpy()
    return np.ascontiguousarray(score[:h, :w], dtype=np.float32)


def _image_tiles(image, tile: int = FIT_TILE, halo: int = FIT_HALO):
    """(pixels with halo, labels of the core, core slices within them) of a labelled image, clamped to its bounds."""
    height, width = image.shape
    for r0 in range(0, height, tile):
        for c0 in range(0, width, tile):
            a, b = max(r0 - halo, 0), max(c0 - halo, 0)
            h, w = min(r0 + tile + halo, height) - a, min(c0 + tile + halo, width) - b
            pixels, labels = image.read(a, b, h, w)
            core = (slice(r0 - a, min(r0 + tile, height) - a), slice(c0 - b, min(c0 + tile, width) - b))
            yield pixels, labels, core


def _paired(z: np.ndarray, labels: np.ndarray, core: tuple[slice, slice], s: int, step: int):
    """Features (D, h, w) at stride s of a tile and its labels, both limited to the core and every `step`-th pixel."""
    z = z[(slice(None), *(slice(sl.start // s, -(-sl.stop // s), step) for sl in core))]
    y = labels[core][::s, ::s][::step, ::step]
    h, w = min(z.shape[1], y.shape[0]), min(z.shape[2], y.shape[1])
    return z[:, :h, :w], y[:h, :w]


def fit_novelty(
    model: nn.Module,
    images: Sequence,
    num_classes: int,
    *,
    relative: bool = False,
    shrinkage: float = 0.0,
    smoothing: float = 0.0,
    quantile: float = 0.99,
    layer: str = CLASSIFIER,
    step: int = 2,
) -> NoveltyStatistics:
    """Fit the Gaussians on labelled `images` (riskflow.perception.datasets), every `step`-th feature pixel, then
    the threshold: the `quantile` of the smoothed score over those pixels. `model` is inference-prepared."""
    if not 0 <= shrinkage <= 1 or not 0 < quantile < 1 or smoothing < 0:
        raise ValueError(f"need 0 ≤ shrinkage ≤ 1, 0 < quantile < 1, smoothing ≥ 0 (got {shrinkage}, {quantile}, {smoothing})")
    s = feature_stride(model, layer)
    d = feature_count(model, layer)
    n = np.zeros(num_classes, np.int64)
    total = np.zeros((num_classes, d))
    scatter = np.zeros((num_classes, d, d))
    for im in images:
        for pixels, labels, core in _image_tiles(im):
            z, y = _paired(classifier_features(model, pixels, layer), labels, core, s, step)
            z = z.reshape(d, -1).astype(np.float64)
            y = y.reshape(-1)
            for c in np.unique(y[y != NODATA_LABEL]):
                zc = z[:, y == c]
                n[c] += zc.shape[1]
                total[c] += zc.sum(1)
                scatter[c] += zc @ zc.T
    if not n.any():
        raise ValueError("no labelled training pixels to fit novelty statistics on")
    means = np.full((num_classes, d), np.nan)
    whiten = np.full((num_classes, d, d), np.nan)
    for c in np.flatnonzero(n > 1):
        means[c] = total[c] / n[c]
        whiten[c] = whitening(scatter[c] / n[c] - np.outer(means[c], means[c]), shrinkage)
    all_mean = total.sum(0) / n.sum()
    background = whitening(scatter.sum(0) / n.sum() - np.outer(all_mean, all_mean), shrinkage)
    counts = np.where(n > 1, n, 0)
    stats = NoveltyStatistics(
        means, whiten, all_mean, background, counts, relative, float(shrinkage), float(smoothing), float(quantile), layer,
        fitted_on=[im.name for im in images],
    )  # fmt: skip
    scores = []
    for im in images:
        for pixels, labels, core in _image_tiles(im):
            score, y = _paired(smoothed(stats, classifier_features(model, pixels, layer))[None], labels, core, s, step)
            scores.append(score[0][y != NODATA_LABEL])
    threshold = float(np.quantile(np.concatenate(scores), quantile))
    if not threshold > 0:
        raise ValueError(f"the training pixels' {quantile} quantile of the novelty score is {threshold}, not > 0")
    return NoveltyStatistics(**{**stats.__dict__, "threshold": threshold})


def fit_novelty_checkpoint(path, sources: Sequence, *, device="cpu", precision: str = "auto", half: bool = False,
                           **settings) -> NoveltyStatistics:  # fmt: skip
    """Fit novelty statistics on the training `sources` and store them in the checkpoint at `path` (weights unchanged)."""
    from riskflow.perception.checkpoint import load_checkpoint, save_checkpoint
    from riskflow.perception.datasets import labelled_images
    from riskflow.perception.mc_dropout import inference_model

    model, meta = load_checkpoint(path)
    stats = fit_novelty(
        inference_model(model, device, precision), labelled_images(sources), len(meta["classes"]), **settings
    )
    meta = {**meta, "novelty": stats.to_meta()}
    meta.pop("arch", None)
    save_checkpoint(path, model, meta, half=half)
    return stats
