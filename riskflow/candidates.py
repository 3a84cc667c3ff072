"""Candidate paths of one (demand, λ): every vehicle to the demand on the cost map of λ, read from its COG.

The search reads only a corridor window around the demand and the starts
(riskflow.planning.search_demand_windowed); with `coarsen` = k > 1 it plans on
cells of k × k pixels and refines each route back onto the pixel grid.
Top-level and picklable, so that a scheduler can run one search per process.
"""

from __future__ import annotations

import functools

import numpy as np
import rasterio
from rasterio.windows import Window

from riskflow.cost import coarse_to_fine_path, coarsen
from riskflow.planning import PathResult, search_demand_windowed


def read_cost_window(path: str, window: Window) -> np.ndarray:
    """A window of a cost map as float64."""
    with rasterio.open(path) as ds:
        return ds.read(1, window=window).astype(np.float64)


def search_candidates(cost_path: str, shape: tuple[int, int], demand_rc, starts: dict, margin_px: int, coarsen_by: int):
    """One search per (demand, λ): the least-cost path of every start to the demand (None where unreachable)."""
    read = functools.partial(read_cost_window, cost_path)
    if coarsen_by == 1:
        return search_demand_windowed(read, shape, demand_rc, starts, margin_px)
    f = coarsen_by
    cshape = (-(-shape[0] // f), -(-shape[1] // f))

    def read_coarse(win: Window) -> np.ndarray:
        fine = Window(win.col_off * f, win.row_off * f, win.width * f, win.height * f)
        with rasterio.open(cost_path) as ds:
            a = ds.read(1, window=fine, boundless=True, fill_value=np.inf).astype(np.float64)
        return coarsen(a, f)

    cd = (demand_rc[0] // f, demand_rc[1] // f)
    cs = {k: (v[0] // f, v[1] // f) for k, v in starts.items()}
    coarse = search_demand_windowed(read_coarse, cshape, cd, cs, max(1, margin_px // f))
    out = {}
    for k, p in coarse.items():
        if p is None:
            out[k] = None
            continue
        rows, cols = coarse_to_fine_path(p.rows, p.cols, f, shape, start_rc=starts[k], end_rc=tuple(demand_rc))
        out[k] = PathResult(rows, cols, p.cost * f)
    return out
