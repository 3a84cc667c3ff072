"""Candidate paths: least-cost paths from every vehicle to a demand, one search per (demand, λ).

A step a→b costs |d|·(c_a + c_b)/2, |d| ∈ {1, √2} pixels: exactly what
skimage.graph.MCP_Geometric reports. The cost is symmetric, so one Dijkstra search
rooted at the demand, with all vehicle starts as `ends` (it stops once all are
reached), gives every vehicle's path; tracebacks are reversed to run vehicle → demand.
Costs here are in pixel units (× pixel size for metres). The search functions are
top-level and picklable: MCP holds the GIL, so parallelise them with processes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from affine import Affine
from rasterio.windows import Window
from skimage.graph import MCP_Geometric

RC = tuple[int, int]


class PathResult(NamedTuple):
    """One least-cost path, vehicle → demand: int32 pixel rows and cols and its cost in pixel units."""

    rows: np.ndarray
    cols: np.ndarray
    cost: float


@dataclass
class CandidatePath:
    """A candidate path for (vehicle, demand), found under every λ in lambdas.

    predicted_cost maps each of those λ to the path's cost under that λ's cost map
    (pixel units); length_px is Σ|d| over its steps.
    """

    vehicle: str
    demand: str
    lambdas: tuple[float, ...]
    rows: np.ndarray
    cols: np.ndarray
    predicted_cost: dict[float, float]
    length_px: float

    def xy(self, transform: Affine) -> np.ndarray:
        """(n, 2) world coordinates (x, y) of the path's pixel centres."""
        x, y = transform @ (self.cols + 0.5, self.rows + 0.5)
        return np.column_stack([x, y])

    def length_m(self, pixel_size: float) -> float:
        """Path length in metres for square pixels of pixel_size metres."""
        return self.length_px * pixel_size


def path_length_px(rows: np.ndarray, cols: np.ndarray) -> float:
    """Σ|d| over a path's steps, |d| ∈ {1, √2}."""
    return float(np.hypot(np.diff(rows.astype(np.int64)), np.diff(cols.astype(np.int64))).sum())


def check_point(shape: tuple[int, int], rc: RC, name: str) -> tuple[int, int]:
    """(row, col) as ints; ValueError naming the point if it lies outside a raster of this shape."""
    r, c = int(rc[0]), int(rc[1])
    if not (0 <= r < shape[0] and 0 <= c < shape[1]):
        raise ValueError(f"point {name!r} at (row, col) {(r, c)} is outside the raster of shape {tuple(shape)}")
    return r, c


def _mcp(cost: np.ndarray) -> MCP_Geometric:
    """MCP_Geometric over cost, handed over as the Fortran-ordered float64 it stores.

    MCP keeps a flat Fortran-order float64 copy; giving it one avoids a second,
    strided copy (construction 2.9 s → 1.3 s at 4000², same memory). NaN raises here:
    it would crash MCP.
    """
    mcp_cost = np.asfortranarray(cost, dtype=np.float64)
    if np.isnan(mcp_cost).any():
        raise ValueError("cost map contains NaN; impassable cells must be +inf")
    return MCP_Geometric(mcp_cost, fully_connected=True)


def _search(
    mcp: MCP_Geometric, cost: np.ndarray, demand_rc: RC, starts: Mapping[str, RC]
) -> tuple[dict[str, PathResult | None], np.ndarray | None]:
    """One search on a prepared MCP; also returns the cumulative costs (None if no search ran)."""
    d = check_point(cost.shape, demand_rc, "demand")
    pts = {k: check_point(cost.shape, v, k) for k, v in starts.items()}
    out: dict[str, PathResult | None] = dict.fromkeys(pts)
    if not np.isfinite(cost[d]):
        return out, None
    ends = sorted({p for p in pts.values() if np.isfinite(cost[p])})
    if not ends:
        return out, None
    cum, _ = mcp.find_costs([d], ends=ends)
    for k, p in pts.items():
        if np.isfinite(cum[p]):
            rc = np.asarray(mcp.traceback(p), dtype=np.int32)[::-1]
            out[k] = PathResult(np.ascontiguousarray(rc[:, 0]), np.ascontiguousarray(rc[:, 1]), float(cum[p]))
    return out, cum


def search_demand(cost: np.ndarray, demand_rc: RC, starts: Mapping[str, RC]) -> dict[str, PathResult | None]:
    """Least-cost path from every start to the demand with one MCP_Geometric search.

    cost: 2-D float array, +inf impassable (never NaN). Points are (row, col); a point
    outside the raster raises ValueError naming it. A start that is impassable, on an
    impassable demand, or not connected to it maps to None (reported, not raised).
    """
    cost = np.asarray(cost)
    return _search(_mcp(cost), cost, demand_rc, starts)[0]


def search_demands(
    cost: np.ndarray, demands: Mapping[str, RC], starts: Mapping[str, RC]
) -> dict[str, dict[str, PathResult | None]]:
    """search_demand for several demands on one cost map, sharing one MCP_Geometric.

    Building an MCP_Geometric takes ≈ 1.3 s at 4000² (≈ 15 % of a full search), so one
    task per λ saves that per extra demand.
    """
    cost = np.asarray(cost)
    mcp = _mcp(cost)
    return {name: _search(mcp, cost, d, starts)[0] for name, d in demands.items()}


def corridor_window(shape: tuple[int, int], points: list[RC], margin_px: int) -> Window:
    """Bounding box of points widened by margin_px on every side, clipped to the raster."""
    r = [p[0] for p in points]
    c = [p[1] for p in points]
    r0, r1 = max(min(r) - margin_px, 0), min(max(r) + margin_px + 1, shape[0])
    c0, c1 = max(min(c) - margin_px, 0), min(max(c) + margin_px + 1, shape[1])
    return Window(c0, r0, c1 - c0, r1 - r0)


def search_demand_windowed(
    read_cost: Callable[[Window], np.ndarray],
    shape: tuple[int, int],
    demand_rc: RC,
    starts: Mapping[str, RC],
    margin_px: int = 256,
) -> dict[str, PathResult | None]:
    """search_demand inside a corridor window, so memory follows the scenario, not the mosaic.

    read_cost(window) returns the cost map's (height, width) block for a
    rasterio Window (make it picklable, e.g. functools.partial of a top-level function,
    to run in processes). The window is the bounding box of the demand and starts plus
    margin_px, clipped to the raster of the given shape. It is doubled and the search
    repeated while a found path touches an edge of the window inside the raster, or a
    start is unreachable while the demand's reachable region touches such an edge (a
    start walled off inside the window is final). Paths come back in global pixel
    coordinates. A path off the edges is the best path inside the window; a better one
    would have to leave the window, i.e. detour more than margin_px around the corridor.
    """
    d = check_point(shape, demand_rc, "demand")
    pts = {k: check_point(shape, v, k) for k, v in starts.items()}
    margin = max(int(margin_px), 1)
    while True:
        win = corridor_window(shape, [d, *pts.values()], margin)
        r0, c0, h, w = win.row_off, win.col_off, win.height, win.width
        cost = np.asarray(read_cost(win))
        if cost.shape != (h, w):
            raise ValueError(f"read_cost returned shape {cost.shape} for a window of {(h, w)}")
        local = {k: (p[0] - r0, p[1] - c0) for k, p in pts.items()}
        res, cum = _search(_mcp(cost), cost, (d[0] - r0, d[1] - c0), local)
        inner = np.zeros((h, w), dtype=bool)  # window edges that are not the raster's edges
        if r0 > 0:
            inner[0] = True
        if c0 > 0:
            inner[:, 0] = True
        if r0 + h < shape[0]:
            inner[-1] = True
        if c0 + w < shape[1]:
            inner[:, -1] = True
        whole = not inner.any()
        touches = any(p is not None and inner[p.rows, p.cols].any() for p in res.values())
        unreachable = cum is not None and any(
            res[k] is None and np.isfinite(cost[local[k]]) for k in local
        )
        if whole or not (touches or (unreachable and np.isfinite(cum[inner]).any())):
            return {
                k: None if p is None else PathResult(p.rows + np.int32(r0), p.cols + np.int32(c0), p.cost)
                for k, p in res.items()
            }
        margin *= 2


def merge_candidates(
    per_lambda: Mapping[float, Mapping[str, Mapping[str, PathResult | None]]],
) -> tuple[list[CandidatePath], list[tuple[str, str, float]]]:
    """Candidate paths from per_lambda[λ][demand][vehicle] search results.

    Identical pixel paths of a (vehicle, demand) found under several λ become one
    CandidatePath remembering every λ and its cost under each. Returns the candidates
    (ordered by demand, vehicle, then first λ, λ ascending) and the (vehicle, demand, λ)
    triples with no path.
    """
    by_key: dict[tuple[str, str, bytes, bytes], CandidatePath] = {}
    unreachable: list[tuple[str, str, float]] = []
    lams = sorted(per_lambda)
    demands = list(dict.fromkeys(dm for lam in lams for dm in per_lambda[lam]))
    for dm in demands:
        vehicles = list(dict.fromkeys(v for lam in lams for v in per_lambda[lam].get(dm, {})))
        for v in vehicles:
            for lam in lams:
                p = per_lambda[lam].get(dm, {}).get(v)
                if p is None:
                    unreachable.append((v, dm, lam))
                    continue
                key = (v, dm, p.rows.tobytes(), p.cols.tobytes())
                cand = by_key.get(key)
                if cand is None:
                    by_key[key] = CandidatePath(
                        v, dm, (lam,), p.rows, p.cols, {lam: p.cost}, path_length_px(p.rows, p.cols)
                    )
                else:
                    cand.lambdas += (lam,)
                    cand.predicted_cost[lam] = p.cost
    return list(by_key.values()), unreachable


def snap_to_passable(
    cost: np.ndarray, rc: RC, radius_px: float, name: str = "point"
) -> tuple[tuple[int, int], float]:
    """Move a point on an impassable cell to the nearest passable cell within radius_px.

    Returns ((row, col), distance moved in pixels); a passable point stays put (0.0).
    Ties go to the smallest (row, col). ValueError naming the point if it is outside the
    raster or no passable cell lies within the radius. Reads only the radius' window of cost.
    """
    r, c = check_point(cost.shape, rc, name)
    if np.isfinite(cost[r, c]):
        return (r, c), 0.0
    k = int(np.floor(radius_px))
    r0, c0 = max(r - k, 0), max(c - k, 0)
    block = np.asarray(cost[r0 : r + k + 1, c0 : c + k + 1])
    rr, cc = np.nonzero(np.isfinite(block))
    d2 = (rr + r0 - r) ** 2 + (cc + c0 - c) ** 2
    ok = d2 <= radius_px**2
    if not ok.any():
        raise ValueError(f"point {name!r} at (row, col) {(r, c)} has no passable cell within {radius_px} px")
    i = np.flatnonzero(ok)[np.argmin(d2[ok])]  # nonzero is row-major: first minimum = smallest (row, col)
    return (int(rr[i] + r0), int(cc[i] + c0)), float(np.sqrt(d2[i]))


def snap_in_raster(
    read: Callable[[Window], np.ndarray], rc: RC, radius_px: float, name: str = "point"
) -> tuple[tuple[int, int], float]:
    """snap_to_passable on a raster read window by window: read(window) → its boundless (h, w) costs (+inf impassable).

    Reads only the window of the snap radius around rc; returns ((row, col) in the raster, distance moved in pixels).
    """
    r, c = rc
    k = int(math.ceil(radius_px)) + 1
    (rr, cc), moved = snap_to_passable(read(Window(c - k, r - k, 2 * k + 1, 2 * k + 1)), (k, k), radius_px, name=name)
    return (r + rr - k, c + cc - k), moved
