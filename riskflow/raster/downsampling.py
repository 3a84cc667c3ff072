"""Rasters reduced by an integer factor f = ⌈longer side / max_px⌉ to at most max_px a side, by NaN-aware block means.

The record (MCAP grids) keeps partial edge blocks; the figures drop them and shrink the extent to match.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from riskflow.raster.tiling import thumbnail_factor

BAND_CELLS = 1 << 24  # input cells per band when averaging large rasters


def block_nanmean(values: np.ndarray, f: int, *, whole_blocks: bool = False) -> np.ndarray:
    """float32 means of f×f blocks of (h, w[, bands]) ignoring non-finite cells, in row bands to bound memory.

    Edge blocks are partial, or dropped with whole_blocks; a block with no finite cell is NaN.
    """
    if whole_blocks:
        values = values[: values.shape[0] // f * f, : values.shape[1] // f * f]
    h_in, w_in = values.shape[:2]
    rest = values.shape[2:]
    h, w = -(-h_in // f), -(-w_in // f)
    out = np.empty((h, w, *rest), np.float32)
    band = max(1, BAND_CELLS // (f * f * w * int(np.prod(rest, dtype=np.int64))))
    for r0 in range(0, h, band):
        r1 = min(h, r0 + band)
        src = values[r0 * f : r1 * f]
        buf = np.full(((r1 - r0) * f, w * f, *rest), np.nan, np.float32)
        buf[: src.shape[0], :w_in] = src
        finite = np.isfinite(buf)
        buf[~finite] = 0
        total = buf.reshape(r1 - r0, f, w, f, *rest).sum(axis=3, dtype=np.float64).sum(axis=1)
        count = finite.reshape(r1 - r0, f, w, f, *rest).sum(axis=3).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[r0:r1] = np.where(count > 0, total / count, np.nan)
    return out


def block_mean(image: np.ndarray, extent: Sequence[float],
                max_px: int) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """Image (h, w[, b]) reduced by an integer factor to ≤ max_px a side by NaN-aware block means, and its extent.

    Rows and columns past the last whole block are dropped and the extent shrinks to match.
    """
    left, right, bottom, top = (float(v) for v in extent)
    h, w = image.shape[:2]
    k = thumbnail_factor(h, w, max_px)
    if k == 1:
        return image, (left, right, bottom, top)
    hk, wk = h // k, w // k
    out = block_nanmean(image, k, whole_blocks=True)
    if np.issubdtype(image.dtype, np.integer):
        out = out.round().astype(image.dtype)
    dx, dy = (right - left) / w, (top - bottom) / h
    return out, (left, left + wk * k * dx, top - hk * k * dy, top)
