"""Candidate paths of one (demand, λ): every vehicle to the demand on the cost map of λ, read from its COG.

On the pixel grid the search is exact (riskflow.planning.least_cost: Dijkstra with a bucket
queue rooted at the demand, pruned by provable bounds, MCP_Geometric's costs, cost blocks read on demand and freed behind the
front, at most `memory_mb` of them resident). With `coarsen` = k > 1 it plans,
approximately, on cells of k × k pixels inside a corridor window around the
demand and the starts and refines each route back onto the pixel grid.
Top-level and picklable, so that a scheduler can run one search per process.
"""

from __future__ import annotations

import numpy as np
import rasterio
from rasterio.windows import Window

from riskflow.planning.cost import coarse_to_fine_path, coarsen, read_cost
from riskflow.planning.least_cost import search_demand_cog
from riskflow.planning.paths import PathResult, search_demand_windowed


def search_candidates(cost_path: str, shape: tuple[int, int], demand_rc, starts: dict, coarsen_by: int,
                      min_cost: float, memory_mb: float, margin_px: int):
    """One search per (demand, λ): the least-cost path of every start to the demand (None where unreachable).

    min_cost: a lower bound on every cell's cost (the search's bucket width and bounds' floor, riskflow.planning.cost.cost_floor).
    """
    if coarsen_by == 1:
        return search_demand_cog(cost_path, shape, demand_rc, starts, min_cost, memory_mb)
    f = coarsen_by
    cshape = (-(-shape[0] // f), -(-shape[1] // f))

    def read_coarse(win: Window) -> np.ndarray:
        fine = Window(win.col_off * f, win.row_off * f, win.width * f, win.height * f)
        with rasterio.open(cost_path) as ds:
            a = read_cost(ds.read(1, window=fine, boundless=True, fill_value=np.inf)).astype(np.float64)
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
