"""The detour rule: a route blocked in a sample is re-routed locally, inside a corridor around it.

In sample s a route crosses cells that block it (the footprint rule, riskflow.planning.blocking). The
vehicle drives the route up to the last free cell a before the first blocked cell, takes the
least-cost path on sample s's costs from a to the first free cell b after the last blocked cell
inside the corridor — the cells within D (+ ½) of the route's cells a..b — and drives the route
on from b. The sample's cost is that whole drive (same metric as riskflow.planning.path_samples, exact
search riskflow.planning.least_cost); the route is blocked (cost +inf) only if no such path exists, or
if its first or last cell is blocked (the vehicle or the demand stands in the obstacle). So a
flickering speck of water or a puddle at a road's edge costs a few metres, a channel across the
road still blocks. The detour may be cheaper than the route itself in a sample (it is a fresh
search in the corridor); only samples where the route is blocked are searched.

Ground truth is priced by the same rule (one "sample": the truth labels), so P(blocked) is
scored against "no detour within D exists on the ground".
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from rasterio.windows import Window

from riskflow.planning.cost import inflate_mask
from riskflow.planning.least_cost import search_demand_exact


def step_costs(rows: np.ndarray, cols: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """(n-1,) cost of each step of a route in pixel units: |d|·(c_a + c_b)/2 (cell: (n,) costs)."""
    return np.hypot(np.diff(rows), np.diff(cols)) * (cell[:-1] + cell[1:]) / 2


def route_window(rows: np.ndarray, cols: np.ndarray, pad: int, shape: tuple[int, int]) -> Window:
    """The bounding box of the route's cells grown by pad, clipped to the raster."""
    r0, c0 = max(int(rows.min()) - pad, 0), max(int(cols.min()) - pad, 0)
    r1, c1 = min(int(rows.max()) + pad + 1, shape[0]), min(int(cols.max()) + pad + 1, shape[1])
    return Window(c0, r0, c1 - c0, r1 - r0)


def detour(rows: np.ndarray, cols: np.ndarray, cost: np.ndarray, detour_px: float) -> float:
    """The cost (pixel units) of driving the route on `cost` (H, W), +inf blocked, detouring within detour_px.

    rows/cols index `cost`. The route's cells a..b around its blocked span are replaced by the
    least-cost path a → b over the cells within detour_px + ½ of them; +inf if none exists or an
    end of the route is blocked.
    """
    cell = cost[rows, cols]
    bad = np.flatnonzero(~np.isfinite(cell))
    if bad.size == 0:
        return float(step_costs(rows, cols, cell).sum())
    a, b = int(bad[0]) - 1, int(bad[-1]) + 1
    if a < 0 or b >= rows.size:
        return float("inf")
    pad = int(np.ceil(detour_px)) + 1
    win = route_window(rows[a : b + 1], cols[a : b + 1], pad, cost.shape)
    r, c = rows - win.row_off, cols - win.col_off
    local = np.zeros((win.height, win.width), bool)
    local[r[a : b + 1], c[a : b + 1]] = True
    sub = np.array(cost[win.row_off : win.row_off + win.height, win.col_off : win.col_off + win.width], dtype=np.float64)
    sub[~inflate_mask(local, detour_px)] = np.inf
    found = search_demand_exact(sub, (int(r[b]), int(c[b])), {"a": (int(r[a]), int(c[a]))})["a"]
    if found is None:
        return float("inf")
    steps = step_costs(rows, cols, np.where(np.isfinite(cell), cell, 0.0))  # steps a..b are replaced
    return float(steps[:a].sum() + found.cost + steps[b:].sum())


def detour_costs(
    costs: np.ndarray,
    paths: Sequence,
    cost_window: Callable[[Window, np.ndarray], np.ndarray],
    shape: tuple[int, int],
    detour_px: float,
    pixel_size: float,
) -> np.ndarray:
    """(P, S) costs in metres with every +inf entry (a blocked route-sample) replaced by its detour's cost.

    costs: (P, S) from riskflow.planning.path_samples.sample_costs under the same blocking; paths have rows/cols.
    cost_window(window, samples) → (k, h, w) float cost of those samples in the window, +inf where
    blocked (the rule's obstacles, seen with their margin). One window read per blocked route.
    """
    out = np.array(costs, dtype=np.float64, copy=True)
    if detour_px <= 0:
        return out
    for i, path in enumerate(paths):
        blocked = np.flatnonzero(np.isinf(out[i]))
        if blocked.size == 0:
            continue
        rows, cols = np.asarray(path.rows, np.int64), np.asarray(path.cols, np.int64)
        win = route_window(rows, cols, int(np.ceil(detour_px)) + 2, shape)
        field = cost_window(win, blocked)
        for k, s in enumerate(blocked):
            out[i, s] = detour(rows - win.row_off, cols - win.col_off, field[k], detour_px) * pixel_size
    return out


def sample_field(labels: np.ndarray, blocked: np.ndarray, class_cost_lut: np.ndarray) -> np.ndarray:
    """(k, h, w) float64 cost of labels (k, h, w): +inf where blocked, an impassable label that is not
    blocked (a speck the footprint rule dropped) at the slowest passable class, as riskflow.planning.path_samples prices it."""
    lut = np.asarray(class_cost_lut, dtype=np.float64)
    c = lut[labels]
    finite = lut[np.isfinite(lut)]
    c[~np.isfinite(c)] = finite.max() if finite.size else 1.0
    c[np.asarray(blocked, bool)] = np.inf
    return c
