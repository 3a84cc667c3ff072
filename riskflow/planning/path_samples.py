"""Path cost samples: each MC sample's label cost along each candidate path, as a sparse product.

A path's cost is linear in its cells' costs (a step a→b costs |d|·(c_a + c_b)/2), so
for P paths over N distinct pixels one (P × N) weight matrix W prices every path under
any cost field: cost = W @ c[pixels]. Interior pixels weigh (|d_in| + |d_out|)/2, the
two ends |d|/2: exactly what MCP_Geometric reports.

Sampling is joint by default: sample s uses MC pass s for every pixel of every path,
which keeps the spatial correlation of one network pass. independent_sample_costs is
the seed authors' variant (every pixel draws its own pass).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

_CHUNK = 1 << 22  # pixel draws per block in independent_sample_costs


def _rows_cols(path) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(path, "rows"):
        return np.asarray(path.rows), np.asarray(path.cols)
    rows, cols = path
    return np.asarray(rows), np.asarray(cols)


def path_weights(paths: Sequence, shape: tuple[int, int]) -> tuple[sp.csr_matrix, np.ndarray]:
    """(W, pixels): W (P × N) float64 CSR and pixels (N,) sorted unique flat indices into shape.

    paths are objects with rows/cols (CandidatePath, PathResult) or (rows, cols) pairs.
    For a cost field c of that shape, W @ c.ravel()[pixels] is each path's cost in pixel
    units. Every path pixel is a stored entry, so a one-pixel path (start = demand) keeps
    an explicit 0 that still marks it for blocking.
    """
    flats, weights, owners = [], [], []
    for i, path in enumerate(paths):
        rows, cols = _rows_cols(path)
        if rows.size == 0:
            raise ValueError(f"path {i} is empty")
        rows, cols = rows.astype(np.int64), cols.astype(np.int64)
        step = np.hypot(np.diff(rows), np.diff(cols))
        w = np.zeros(rows.size)
        w[:-1] += step / 2
        w[1:] += step / 2
        flats.append(np.ravel_multi_index((rows, cols), shape))
        weights.append(w)
        owners.append(np.full(rows.size, i, dtype=np.int64))
    if not flats:
        return sp.csr_matrix((0, 0)), np.zeros(0, dtype=np.int64)
    pixels, inverse = np.unique(np.concatenate(flats), return_inverse=True)
    coo = sp.coo_matrix((np.concatenate(weights), (np.concatenate(owners), inverse)), shape=(len(flats), pixels.size))
    return coo.tocsr(), pixels.astype(np.int64)


def _priced(
    W: sp.csr_matrix, labels: np.ndarray, class_cost_lut: np.ndarray, pixel_size: float, blocked: np.ndarray | None = None
) -> np.ndarray:
    """(P, S) costs in metres for labels (S, N); +inf where a path crosses a blocked pixel.

    blocked (S, N) defaults to the impassable labels; an impassable label that is not
    blocked (a speck the footprint rule dropped) costs what the slowest passable class costs.
    """
    lut = np.asarray(class_cost_lut, dtype=np.float64)
    c = lut[labels]
    wall = ~np.isfinite(c)
    finite = lut[np.isfinite(lut)]
    c[wall] = finite.max() if finite.size else 0.0
    costs = np.asarray(W @ c.T) * pixel_size
    pattern = sp.csr_matrix((np.ones_like(W.data), W.indices, W.indptr), shape=W.shape)
    hit = wall if blocked is None else np.asarray(blocked, dtype=bool)
    costs[np.asarray(pattern @ hit.T.astype(np.float64)) > 0] = np.inf
    return costs


def sample_costs(
    W: sp.csr_matrix,
    labels_at_pixels: np.ndarray,
    class_cost_lut: np.ndarray,
    pixel_size: float,
    blocked_at_pixels: np.ndarray | None = None,
) -> np.ndarray:
    """(P, T) cost in metres of every path under every MC sample's labels (joint sampling).

    labels_at_pixels (T, N) uint8 holds sample t's label at path_weights' pixels (255 =
    nodata). Pure class cost C(l): no λ term, this is what the vehicle pays. A path is
    +inf in a sample where any of its pixels is blocked (never NaN): by default where its
    label is impassable, or as blocked_at_pixels (T, N) bool says (riskflow.planning.blocking).
    """
    labels = np.asarray(labels_at_pixels)
    if labels.ndim != 2 or labels.shape[1] != W.shape[1]:
        raise ValueError(f"labels_at_pixels must be (T, {W.shape[1]}), got {labels.shape}")
    if blocked_at_pixels is not None and np.shape(blocked_at_pixels) != labels.shape:
        raise ValueError(f"blocked_at_pixels must be {labels.shape}, got {np.shape(blocked_at_pixels)}")
    return _priced(W, labels, class_cost_lut, pixel_size, blocked_at_pixels)


def independent_sample_costs(
    W: sp.csr_matrix,
    labels_at_pixels: np.ndarray,
    class_cost_lut: np.ndarray,
    pixel_size: float,
    n_samples: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """(P, n_samples) costs where every pixel draws its own MC pass in every draw (seed authors' code).

    One draw per pixel, shared by the paths through it. Ignores the spatial correlation
    of a network pass, so long paths are blocked far more often than under joint
    sampling. rng: e.g. riskflow.seeding.numpy_rng(seed, "path_samples", ...).
    """
    labels = np.asarray(labels_at_pixels)
    if labels.ndim != 2 or labels.shape[1] != W.shape[1]:
        raise ValueError(f"labels_at_pixels must be (T, {W.shape[1]}), got {labels.shape}")
    t, n = labels.shape
    block = max(1, _CHUNK // max(n, 1))
    out = np.empty((W.shape[0], n_samples))
    cols = np.arange(n)
    for s0 in range(0, n_samples, block):
        s1 = min(s0 + block, n_samples)
        idx = rng.integers(0, t, size=(s1 - s0, n))
        out[:, s0:s1] = _priced(W, labels[idx, cols], class_cost_lut, pixel_size)
    return out


def efficiency(costs: np.ndarray) -> np.ndarray:
    """e = 1000 / cost (per cost-weighted km for costs in metres); 0 where blocked (inf).

    A zero cost (vehicle already at the demand) gives e = inf.
    """
    with np.errstate(divide="ignore"):
        return 1000.0 / np.asarray(costs, dtype=np.float64)


def p_blocked(costs: np.ndarray) -> np.ndarray:
    """(P,) fraction of samples in which each path is blocked."""
    return np.isinf(costs).mean(axis=1)
