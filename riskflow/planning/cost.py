"""Cost maps, obstacle inflation and coarse planning grids.

Modes (job key ``cost.mode``), each one cost map per λ:

- ``variance`` (the paper): Ĉ(x) = C(l_x) + λ·Var(x);
- ``p_impassable``: Ĉ(x) = C(l_x) + λ·p_imp(x), p_imp = the probability mass on impassable
  classes (risk_cost with p_imp in place of Var): the errors that block routes are
  confident, their variance tiny, but some of their probability is on water or building;
- ``expected``: Ĉ(x) = Σ_c p̄_c(x)·C̃(c) + λ·Var(x), C̃(c) = C(c) for a passable class and a
  finite penalty per unit probability for an impassable one (expected_cost): no wall but
  nodata, so a route may cross ground the network is unsure is water, at a price.

Impassable cells are +inf in memory, never NaN (NaN walls crash skimage 0.26's MCP). Costs
are per pixel; a step a→b costs |d|·(c_a + c_b)/2 (see riskflow.planning.paths).

On disk (the cost COGs) impassable cells are NaN with nodata NaN (stored_cost), the float rasters'
convention that GDAL, rasterio and QGIS 3.22 all skip: QGIS compares |value − nodata|, NaN for a
nodata of +inf, so a +inf nodata left every cost map's mean at inf there. read_cost turns NaN back
into +inf, and leaves the +inf of cost maps written before so, which therefore still plan.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numba
import numpy as np
from rasterio.windows import Window

from riskflow.classes import NODATA_LABEL


def _checked_lut(class_cost_lut: np.ndarray, lam: float) -> np.ndarray:
    lut = np.asarray(class_cost_lut, dtype=np.float64)
    if lut.shape != (256,):
        raise ValueError(f"class_cost_lut must have 256 entries, got shape {lut.shape}")
    if np.any(lut < 0) or np.isnan(lut).any():
        raise ValueError("class costs must be >= 0 or +inf")
    if not (np.isfinite(lam) and lam >= 0):
        raise ValueError(f"lambda must be finite and >= 0, got {lam}")
    return lut


def risk_cost(label: np.ndarray, variance: np.ndarray, class_cost_lut: np.ndarray, lam: float) -> np.ndarray:
    """C(label) + λ·Var as float32; nodata labels, NaN variance and impassable classes are +inf.

    label is uint8 (255 = nodata), variance float (NaN = nodata), class_cost_lut the
    256-entry table of riskflow.classes.class_costs. λ must be ≥ 0 and finite class costs
    ≥ 0: a negative cell cost would silently become a wall in MCP. Mode ``p_impassable``
    passes p_imp (impassable_probability) as `variance`.
    """
    lut = _checked_lut(class_cost_lut, lam)
    label = np.asarray(label)
    if label.dtype != np.uint8:
        raise TypeError(f"label must be uint8, got {label.dtype}")
    variance = np.asarray(variance, dtype=np.float32)
    if label.shape != variance.shape:
        raise ValueError(f"label {label.shape} and variance {variance.shape} differ in shape")
    lut32 = lut.astype(np.float32)
    lut32[NODATA_LABEL] = np.inf
    out = lut32[label]
    out += np.float32(lam) * variance
    out[~np.isfinite(variance)] = np.inf  # NaN variance; also keeps 0·inf from giving NaN
    return out


def expected_cost(
    probabilities: np.ndarray, variance: np.ndarray, class_cost_lut: np.ndarray, penalty: float, lam: float
) -> np.ndarray:
    """Σ_c p̄_c·C̃(c) + λ·Var as float32: C̃(c) = C(c) where finite, `penalty` for impassable classes.

    probabilities (C, H, W): mean class probabilities p̄_c of the MC samples (softmax means,
    or sample_frequencies); NaN (nodata) anywhere in a pixel's column, or NaN variance,
    makes it +inf. The penalty is per unit probability, finite and ≥ the dearest passable
    class, so sure water costs more than any passable ground but is no wall.
    """
    lut = _checked_lut(class_cost_lut, lam)
    p = np.asarray(probabilities, dtype=np.float32)
    n = p.shape[0]
    finite = lut[:n][np.isfinite(lut[:n])]
    if not (np.isfinite(penalty) and penalty >= (finite.max() if finite.size else 0.0)):
        raise ValueError(f"penalty must be finite and >= the dearest passable class cost, got {penalty}")
    variance = np.asarray(variance, dtype=np.float32)
    if p.ndim != 3 or p.shape[1:] != variance.shape:
        raise ValueError(f"probabilities {p.shape} must be (C, H, W) over variance {variance.shape}")
    priced = np.where(np.isfinite(lut[:n]), lut[:n], penalty).astype(np.float32)
    out = np.tensordot(priced, p, axes=1).astype(np.float32)
    out += np.float32(lam) * variance
    out[~np.isfinite(out)] = np.inf
    return out


def sample_frequencies(samples: np.ndarray, num_classes: int) -> np.ndarray:
    """(C, H, W) float32: the share of the MC samples (T, H, W) uint8 whose label is c; NaN where any is nodata."""
    samples = np.asarray(samples)
    out = np.stack([(samples == c).mean(axis=0, dtype=np.float32) for c in range(num_classes)])
    out[:, (samples >= num_classes).any(axis=0)] = np.nan
    return out


def impassable_probability(probabilities: np.ndarray, class_cost_lut: np.ndarray) -> np.ndarray:
    """(H, W) float32 p_imp = Σ over impassable classes c of p̄_c (probabilities (C, H, W))."""
    p = np.asarray(probabilities, dtype=np.float32)
    walls = ~np.isfinite(np.asarray(class_cost_lut, dtype=np.float64)[: p.shape[0]])
    return p[walls].sum(axis=0, dtype=np.float32)
def mode_cost(mode: str, read: Callable[[str], np.ndarray | None], class_cost_lut: np.ndarray, num_classes: int,
              lam: float, impassable_penalty: float) -> np.ndarray:
    """The cells' cost in `mode` (the module notes) at λ, before inflation, from the inference's rasters of one window.

    read(name) → that window of "label" (H, W), "variance" (H, W), "samples" (T, H, W) or "p_impassable" (H, W;
    None where the inference wrote none: the share of impassable samples then stands in for it).
    """
    variance = read("variance")
    if mode == "variance":
        return risk_cost(read("label"), variance, class_cost_lut, lam)
    if mode not in ("p_impassable", "expected"):
        raise ValueError(f"cost mode must be variance, p_impassable or expected, got {mode!r}")
    p = sample_frequencies(read("samples"), num_classes)
    if mode == "p_impassable":
        p_imp = read("p_impassable")
        return risk_cost(read("label"), impassable_probability(p, class_cost_lut) if p_imp is None else p_imp, class_cost_lut, lam)
    return expected_cost(p, variance, class_cost_lut, impassable_penalty, lam)


def stored_cost(cost: np.ndarray) -> np.ndarray:
    """A cost block as the cost maps store it: float32, impassable (+inf) cells NaN, the rasters' nodata."""
    out = np.asarray(cost, dtype=np.float32).copy()
    out[np.isposinf(out)] = np.nan
    return out


def read_cost(stored: np.ndarray) -> np.ndarray:
    """A block read from a cost map as the planner takes it: NaN (nodata, impassable) cells +inf, in place."""
    stored[np.isnan(stored)] = np.inf
    return stored


def cost_floor(class_cost_lut: np.ndarray) -> float:
    """The smallest finite class cost: no cell of C(label) + λ·Var (λ, Var ≥ 0) costs less; 0 if none is finite.

    The exact search's heuristic (riskflow.planning.least_cost, min_cost) needs such a floor.
    """
    lut = np.asarray(class_cost_lut, dtype=np.float64)
    finite = lut[np.isfinite(lut)]
    return float(finite.min()) if finite.size else 0.0


def inflate_obstacles(cost: np.ndarray, radius_px: float) -> np.ndarray:
    """Mark every cell whose centre is within radius_px + 0.5 of an impassable cell's centre impassable.

    The +0.5 measures to the obstacle cell's inscribed circle, so radius 0 changes nothing
    and any radius ≥ 0.5 makes the 4-neighbours of obstacles impassable, which closes the
    diagonal gap between two obstacles touching at a corner (8-connected search could
    otherwise squeeze through it). Radii in (0, 0.5) change nothing. Returns a new array
    of cost's dtype; see inflate_mask for the rule.
    """
    out = np.array(cost, copy=True)
    out[inflate_mask(~np.isfinite(out), radius_px)] = np.inf
    return out


def inflate_mask(blocked: np.ndarray, radius_px: float) -> np.ndarray:
    """(H, W) bool: cells whose centre lies within radius_px + 0.5 of a blocked cell's centre.

    Exact Euclidean distance (OpenCV's precise distance transform); the raster border is
    not an obstacle. The one inflation rule of the cost maps and of the per-sample
    footprint blocking (riskflow.planning.blocking).
    """
    if radius_px < 0:
        raise ValueError(f"radius_px must be >= 0, got {radius_px}")
    blocked = np.asarray(blocked, dtype=bool)
    if radius_px == 0 or not blocked.any():
        return blocked.copy()
    dist = cv2.distanceTransform(np.ascontiguousarray(~blocked, dtype=np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    # Squared centre distances are integers: round away float32 error, then compare exactly.
    np.multiply(dist, dist, out=dist)
    return np.rint(dist, out=dist) <= (radius_px + 0.5) ** 2


def coarsen(cost: np.ndarray, factor: int) -> np.ndarray:
    """A planning grid factor× coarser: a coarse cell is +inf if any of its fine cells is, else their mean.

    Edge blocks of a raster whose size is not a multiple of factor average the cells they
    have. A coarse search's cost × factor approximates the fine cost in fine-pixel units;
    map its path back with coarse_to_fine_path and price it on the fine grid.
    """
    if factor < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    h, w = cost.shape
    hc, wc = -(-h // factor), -(-w // factor)
    padded = np.full((hc * factor, wc * factor), np.nan, dtype=cost.dtype)
    padded[:h, :w] = cost
    # nanmean skips the padding; any +inf in a block makes its mean +inf.
    return np.nanmean(padded.reshape(hc, factor, wc, factor), axis=(1, 3)).astype(cost.dtype)


def _cell_box(r: int, c: int, factor: int, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """Fine (row0, row1, col0, col1) inclusive extent of coarse cell (r, c)."""
    return r * factor, min((r + 1) * factor, shape[0]) - 1, c * factor, min((c + 1) * factor, shape[1]) - 1


def coarse_to_fine_path(
    rows: np.ndarray,
    cols: np.ndarray,
    factor: int,
    shape: tuple[int, int],
    start_rc: tuple[int, int] | None = None,
    end_rc: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Map a coarse path to an 8-connected fine path (int32 rows, cols) through the coarse cells' centres.

    shape is the fine raster's. Every fine pixel lies in one of the path's coarse cells
    (a step between cells crosses at their shared edge or corner), so the fine path is
    passable wherever the coarse one is (coarsen marks a cell impassable if any fine
    cell is). start_rc / end_rc, fine pixels inside the first / last coarse cell, replace
    that cell's centre as the path's ends.
    """
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    if rows.size == 0:
        raise ValueError("empty coarse path")
    boxes = [_cell_box(int(r), int(c), factor, shape) for r, c in zip(rows, cols)]
    centres = [((r0 + r1) // 2, (c0 + c1) // 2) for r0, r1, c0, c1 in boxes]
    for name, rc, box in (("start_rc", start_rc, boxes[0]), ("end_rc", end_rc, boxes[-1])):
        if rc is not None and not (box[0] <= rc[0] <= box[1] and box[2] <= rc[1] <= box[3]):
            raise ValueError(f"{name} {tuple(rc)} is not inside its coarse cell {box}")
    first = centres[0] if start_rc is None else (int(start_rc[0]), int(start_rc[1]))
    if end_rc is not None:
        centres[-1] = (int(end_rc[0]), int(end_rc[1]))
    waypoints = [first] if len(boxes) > 1 else [first, centres[0]]
    for k in range(1, len(boxes)):
        a, b = boxes[k - 1], boxes[k]
        dr, dc = int(rows[k] - rows[k - 1]), int(cols[k] - cols[k - 1])
        if max(abs(dr), abs(dc)) != 1:
            raise ValueError(f"coarse path is not 8-connected at step {k}")
        pr, pc = waypoints[-1]
        # Exit pixel of cell a on the side facing b, then the adjacent entry pixel of b.
        exit_r = a[1] if dr > 0 else a[0] if dr < 0 else pr
        exit_c = a[3] if dc > 0 else a[2] if dc < 0 else pc
        waypoints += [(exit_r, exit_c), (exit_r + dr, exit_c + dc), centres[k]]
    return polyline(np.array(waypoints, np.int64))


@numba.njit(cache=True)
def polyline(wp):
    """The Bresenham lines (skimage.draw.line's pixels: 8-connected, inside the bbox of their ends)
    through waypoints wp (k, 2), joined; int32 rows, cols."""
    n = 1
    for k in range(wp.shape[0] - 1):
        n += max(abs(wp[k + 1, 0] - wp[k, 0]), abs(wp[k + 1, 1] - wp[k, 1]))
    rows, cols = np.empty(n, np.int32), np.empty(n, np.int32)
    rows[0], cols[0] = wp[0, 0], wp[0, 1]
    j = 1
    for k in range(wp.shape[0] - 1):
        r, c, r1, c1 = wp[k, 0], wp[k, 1], wp[k + 1, 0], wp[k + 1, 1]
        dr, dc = abs(r1 - r), abs(c1 - c)
        sr = 1 if r1 - r > 0 else -1
        sc = 1 if c1 - c > 0 else -1
        steep = dr > dc
        if steep:  # step along rows: swap the roles
            r, c = c, r
            dr, dc = dc, dr
            sr, sc = sc, sr
        if dc == 0:  # a repeated waypoint adds no pixel
            continue
        d = 2 * dr - dc
        for i in range(dc):
            while d >= 0:
                r += sr
                d -= 2 * dc
            c += sc
            d += 2 * dr
            if i < dc - 1:
                rows[j], cols[j] = (c, r) if steep else (r, c)
                j += 1
        rows[j], cols[j] = r1, c1
        j += 1
    return rows[:j], cols[:j]


def cost_block(
    price: Callable[[Window], np.ndarray],
    window: Window,
    shape: tuple[int, int],
    finish: Callable[[np.ndarray], np.ndarray],
    halo: int,
) -> np.ndarray:
    """The finished cost of one window of a raster of `shape`: price(window grown by halo), then finish it.

    price reads boundless (nodata outside the raster) and returns the cell costs (+inf impassable);
    finish inflates obstacles (e.g. inflate_obstacles, or riskflow.planning.blocking.footprint_cost), which is
    why the halo: obstacles just outside the window still reach into it. The raster's border itself
    is not an obstacle.
    """
    big = Window(window.col_off - halo, window.row_off - halo, window.width + 2 * halo, window.height + 2 * halo)
    c = price(big)
    rows = np.arange(big.row_off, big.row_off + big.height)
    cols = np.arange(big.col_off, big.col_off + big.width)
    outside = ~((rows >= 0) & (rows < shape[0]))[:, None] | ~((cols >= 0) & (cols < shape[1]))[None, :]
    c[outside] = 1.0
    c = finish(c)
    return c[halo : halo + int(window.height), halo : halo + int(window.width)]
