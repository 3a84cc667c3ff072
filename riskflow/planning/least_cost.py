"""Exact least-cost paths from a demand to every start, over cost tiles read on demand.

The metric is MCP_Geometric's (a step a→b costs |d|·(c_a + c_b)/2, |d| ∈ {1, √2},
+inf impassable), so costs equal planning.search_demand's to float rounding. The search
is rooted at the demand and stops once every start is settled, in one of two orders:

- "dial" (the default when min_cost > 0): Dijkstra with a bucket queue. Every step costs
  ≥ min_cost (|d| ≥ 1 and both cells cost ≥ min_cost), so with buckets of width δ a little
  under min_cost (bucket k: distances in [k·δ, (k+1)·δ)) a step from a cell of bucket k
  always lands in a later bucket. Hence every cell of the lowest non-empty bucket already
  has its final distance (a shorter path to it would end with a step from a cell of a
  lower bucket, all of which are settled and expanded), and the bucket's cells are taken
  in any order (a stack). The buckets form a ring of a power-of-two size above the largest
  step over δ (√2 × the costliest finite cell read so far, over δ), grown as costlier tiles
  are read; each bucket is a linked list in one node pool. O(1) a push and a pop.
- "astar" (min_cost = 0 gives plain Dijkstra): A* with a 4-ary heap toward the starts not yet
  settled: h(x) = c_lb·octile(x, nearest unsettled start) with c_lb ≤ every cell cost is
  admissible and consistent (octile distance is the step-length metric of the 8-connected
  grid, and each step of length |d| costs ≥ |d|·c_lb), and settling a start only raises h,
  which re-keys stale queue entries lazily.

Pruning (riskflow.planning.search_bounds; search_demand_exact and search_demand_cog make the bounds,
least_cost_paths takes them): with LB_t(x) ≤ d(x, t) and UB_t ≥ d(demand, t)
for each start t, a popped cell x whose g(x) + LB_t(x) > UB_t for every live start is
settled but not expanded. Why the costs stay exact, in either order: every cell y on an
optimal path to t has g*(y) + d(y, t) = d(demand, t) ≤ UB_t, so it is never skipped while
t is live; by induction along that path each of its cells is popped with g = g* (its
predecessor on the path was popped earlier — in Dijkstra order from a lower bucket, since
g* grows by ≥ min_cost a step; in A* order by the consistent h — and expanded, as t was
still live), and t is popped with its optimal cost. The order itself is the plain
search's: pruning only withholds pushes. A skipped cell's g may be too high for cells
behind it, but those lie on no optimal path to a live start, and any g is a real path's
cost, so no start's cost can come out low. The buckets are the default because they need no
log-factor sifts and no h per push (both orders' measurements: benchmarks/README.md, planning).

Memory: the raster is cut into tile × tile blocks; a block's costs and tentative distances
are read when the search first reaches it and dropped once all its cells are settled or
impassable, or, when the `memory_mb` of slots run out, once none of its cells is OPEN (read
again if the front returns; riskflow.planning.search_tiles). One byte per reached pixel (state and
predecessor direction) stays for the tracebacks. The queues live in numba kernels that
release the GIL, so searches run in threads.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Mapping

import numpy as np
import rasterio
from rasterio.windows import Window

from riskflow.planning import MEMORY_MB
from riskflow.planning.cost import read_cost
from riskflow.planning.least_cost_kernels import (
    DC,
    DLEN,
    DR,
    HEAP_FULL,
    HS,
    NEED_TILE,
    SOURCE_DIR,
    cost_to_go_bound,
    nearest_candidates,
    search_dial,
    search_heap,
    traceback,
)
from riskflow.planning.paths import RC, PathResult, check_point
from riskflow.planning.search_bounds import (
    StartBounds,
    cells_of,
    cog_bounds,
    start_bounds,
    upper_bounds,
)
from riskflow.planning.search_tiles import BLOCKED, OPEN, TARGET, Tiles

TILE = 512  # the cost COGs' block size: a tile is one block read
ARRAY_TILE = 256  # the tile over in-memory arrays: more of the front in cache (benchmarks/README.md, planning)
QUEUE0 = 1 << 16  # the queue's first size (entries; doubled when full)
MAX_BUCKETS = 1 << 20  # the most buckets in the ring; a wider cost range is searched with the heap

def _ring_size(c_max: float, inv_delta: float) -> int:
    """Buckets enough that a step (≤ √2·c_max) from the current bucket never wraps around the ring: a power of two."""
    return 1 << (int(np.sqrt(2) * c_max * inv_delta * (1 + 1e-9)) + 2).bit_length()


def least_cost_paths(
    read_block: Callable[[Window], np.ndarray],
    shape: tuple[int, int],
    demand_rc: RC,
    starts: Mapping[str, RC],
    min_cost: float = 0.0,
    tile: int = TILE,
    memory_mb: float = MEMORY_MB,
    stats: dict | None = None,
    bounds: StartBounds | None = None,
    order: str = "auto",
    block: int | None = None,
) -> dict[str, PathResult | None]:
    """Least-cost path from every start to the demand, exact, reading tile × tile cost blocks on demand.

    read_block(window) returns the cost raster's (height, width) block for a rasterio
    Window inside the raster (float32 or float64, +inf impassable, never NaN or negative).
    min_cost must not exceed any finite cell cost (e.g. the smallest finite class cost;
    0 gives Dijkstra); the larger it is, the fewer cells the search settles. A point
    outside the raster raises ValueError naming it; an impassable start, one on an
    impassable demand, or one not connected to it maps to None. memory_mb bounds the
    resident cost and distance tiles (MemoryError naming the setting if the front needs
    more). bounds (search_bounds.start_bounds of this map, min_cost and tile over these
    starts' cells) lets the search skip cells on no optimal path; the costs are the same.
    stats, if given, receives settled cells, those not expanded, pushes, tiles read, the
    most tiles resident at once, the most with OPEN cells (the front's need) (nothing when no search was needed). order: "dial" (Dijkstra
    with a bucket queue; needs min_cost > 0), "astar" (A* with a 4-ary heap) or "auto" (dial
    if min_cost > 0); the costs are the same. block (a multiple of tile): read the raster a
    block × block window at a time and keep that read's other tiles too (a COG's blocks,
    searched in smaller tiles).
    """
    if order == "auto":
        order = "dial" if min_cost > 0 else "astar"
    if order not in ("dial", "astar") or (order == "dial" and not min_cost > 0):
        raise ValueError(f"order must be 'auto', 'astar' or 'dial' (with min_cost > 0), got {order!r}")
    if not (np.isfinite(min_cost) and min_cost >= 0):
        raise ValueError(f"min_cost must be finite and >= 0, got {min_cost}")
    c_lb = float(min_cost) * (1 - 1e-12)  # so float rounding of octile × cost never overshoots a path's sum
    if max(shape) >= 1 << 24 or len(starts) >= 1 << 15:
        raise ValueError(f"a raster of {tuple(shape)} with {len(starts)} starts is beyond the search's 2**24 side, 2**15 starts")
    d = check_point(shape, demand_rc, "demand")
    pts = {k: check_point(shape, v, k) for k, v in starts.items()}
    out: dict[str, PathResult | None] = dict.fromkeys(pts)
    if not pts:
        return out
    T = int(tile)
    if T < 8 or T & (T - 1):
        raise ValueError(f"tile must be a power of two >= 8, got {tile}")
    dt = (d[0] // T) * -(-shape[1] // T) + d[1] // T
    first_win = Window((d[1] // T) * T, (d[0] // T) * T,
                       min(T, shape[1] - (d[1] // T) * T), min(T, shape[0] - (d[0] // T) * T))
    first = np.asarray(read_block(first_win))
    group = 1 if block is None else int(block) // T
    if group < 1 or group * T != (block or T):
        raise ValueError(f"block must be a multiple of tile, got {block} and {T}")
    tiles = Tiles(read_block, shape, T, memory_mb, first, float(min_cost), group)
    tiles.load(dt, first)
    if tiles.state[dt, d[0] % T, d[1] % T] == BLOCKED:
        return out
    # an impassable start is never settled: leave it out rather than flood the map looking for it
    passable = {p for p in set(pts.values()) if np.isfinite(np.asarray(read_block(Window(p[1], p[0], 1, 1)))).all()}
    cells = sorted(passable)
    if not cells:
        return out
    tr = np.array([p[0] for p in cells], np.int64)
    tc = np.array([p[1] for p in cells], np.int64)
    live = np.ones(len(cells), bool)
    found = np.full(len(cells), np.inf)
    QW = -(-shape[1] >> HS)
    cand = np.empty((-(-shape[0] >> HS) * QW, len(cells)), np.int64)
    ncand = np.empty(cand.shape[0], np.int64)
    nearest_candidates(tr, tc, live, shape[0], shape[1], cand, ncand)
    hk = np.empty(QUEUE0, np.float64)
    hv = np.empty(QUEUE0, np.int64)
    s = tiles.slot_of[dt]
    lr, lc = d[0] % T, d[1] % T
    tiles.dist[s, lr, lc] = 0.0
    tiles.mark_targets(cells)
    tiles.state[dt, lr, lc] = (SOURCE_DIR << 4) | (tiles.state[dt, lr, lc] & TARGET) | OPEN
    tiles.nopen[dt] = 1
    hk[0], hv[0] = cost_to_go_bound(d[0], d[1], tr, tc, cand, ncand, QW, c_lb), (d[0] << 24) | d[1]
    if bounds is None:
        lbt, ub, FS = np.empty((1, 1, 0), np.float32), np.empty(0), 0
    else:
        idx = [bounds.cells.index(p) for p in cells]
        FS = bounds.shift  # the bounds as they are when they are for these cells (no copy), else those columns
        lbt = bounds.lb if idx == list(range(len(bounds.cells))) else np.ascontiguousarray(bounds.lb[:, :, idx])
        band = functools.partial(least_cost_paths, shape=shape, demand_rc=d, min_cost=min_cost, tile=T,
                                 memory_mb=memory_mb, block=block)
        ub = upper_bounds(bounds, read_block, shape, d, coarse_paths, band)[idx]
    ctr = np.array([1, tiles.nfree, len(cells), -1, 0, 1, 0, 0, 0, -1, 0, -1, 1], np.int64)
    # bucket width δ a little under min_cost ≤ every step's cost, so a step always reaches a later bucket
    inv_delta = 1.0 / (float(min_cost) * (1 - 2.0**-20)) if min_cost > 0 else 0.0
    if order == "dial" and _ring_size(tiles.c_max, inv_delta) > MAX_BUCKETS:
        order = "astar"  # costs spanning more than ≈ 7·10^5 × min_cost: the heap (same costs)
    if order == "dial":  # the source, distance 0, is node 0 in bucket 0
        head = np.full(_ring_size(tiles.c_max, inv_delta), -1, np.int64)
        nval, nnext = np.empty(QUEUE0, np.int64), np.empty(QUEUE0, np.int64)
        nval[0], nnext[0], head[0] = (d[0] << 24) | d[1], -1, 0
    while order == "dial":
        code = search_dial(shape[0], shape[1], T.bit_length() - 1, tiles.TW, tiles.slot_of, tiles.cost, tiles.dist,
                            tiles.state, tiles.done, tiles.nopen, tiles.tile_cells, tiles.free, ctr, head, nval, nnext,
                            tr, tc, live, found, inv_delta, c_lb, lbt, ub, FS, DR, DC, DLEN)
        if code == NEED_TILE:
            tiles.nfree = int(ctr[1])
            tiles.load(int(ctr[3]), near=int(ctr[9]))
            ctr[1] = tiles.nfree
            nb = _ring_size(tiles.c_max, inv_delta)
            if nb > MAX_BUCKETS:  # a tile far costlier than min_cost: start again with the heap
                del tiles
                return least_cost_paths(read_block, shape, demand_rc, starts, min_cost, tile, memory_mb, stats, bounds,
                                        order="astar", block=block)
            if nb > head.size:  # a costlier tile: a longer ring, each bucket moved to its slot there
                cur, old = int(ctr[10]), head
                head = np.full(max(nb, 2 * old.size), -1, np.int64)
                for j in np.flatnonzero(old >= 0):
                    head[(cur + (j - cur) % old.size) % head.size] = old[j]
        elif code == HEAP_FULL:
            nval = np.concatenate([nval, np.empty_like(nval)])
            nnext = np.concatenate([nnext, np.empty_like(nnext)])
        else:
            break
    while order == "astar":
        code = search_heap(shape[0], shape[1], T.bit_length() - 1, tiles.TW, tiles.slot_of, tiles.cost, tiles.dist, tiles.state,
                       tiles.done, tiles.nopen, tiles.tile_cells, tiles.free, ctr, hk, hv, tr, tc, live, cand, ncand, found,
                       c_lb, lbt, ub, FS, DR, DC, DLEN)
        if code == NEED_TILE:
            tiles.nfree = int(ctr[1])
            tiles.load(int(ctr[3]), near=int(ctr[9]))
            ctr[1] = tiles.nfree
        elif code == HEAP_FULL:
            hk = np.concatenate([hk, np.empty_like(hk)])
            hv = np.concatenate([hv, np.empty_like(hv)])
        else:
            break
    if stats is not None:
        stats.update(settled=int(ctr[4]), not_expanded=int(ctr[7]), pushes=int(ctr[5]), tiles_read=tiles.loaded,
                     tiles_resident_max=tiles.resident_max, tiles_open_max=tiles.open_max,
                     tiles_evicted=tiles.evicted)
        if order == "dial":
            stats["buckets"] = head.size
    for name, p in pts.items():
        i = cells.index(p) if p in cells else None
        if i is not None and np.isfinite(found[i]):
            rows, cols = traceback(tiles.state, T.bit_length() - 1, tiles.TW, p[0], p[1], DR, DC)
            out[name] = PathResult(rows, cols, float(found[i]))
    return out


def array_reader(cost: np.ndarray, window: Window) -> np.ndarray:
    """read_block over an in-memory cost array."""
    return cost[window.row_off : window.row_off + window.height, window.col_off : window.col_off + window.width]


def search_demand_exact(
    cost: np.ndarray, demand_rc: RC, starts: Mapping[str, RC], min_cost: float | None = None, tile: int = ARRAY_TILE,
    bounds: StartBounds | bool = True, stats: dict | None = None,
) -> dict[str, PathResult | None]:
    """least_cost_paths over an in-memory cost array; min_cost defaults to the array's smallest finite cost.

    bounds: a StartBounds made for these starts (shared by the searches of several demands),
    True to make one here, False for none.
    """
    cost = np.asarray(cost)
    if min_cost is None:
        finite = cost[np.isfinite(cost)]
        min_cost = float(finite.min()) if finite.size else 0.0
    read = functools.partial(array_reader, cost)
    if bounds is True:
        bounds = start_bounds(read, cost.shape, cells_of(starts), min_cost, tile)
    return least_cost_paths(read, cost.shape, demand_rc, starts, min_cost, tile, stats=stats, bounds=bounds or None)


def coarse_paths(cost: np.ndarray, demand_rc: RC, starts: Mapping, min_cost: float) -> dict[str, PathResult | None]:
    """The unpruned search on a coarse grid: search_bounds.upper_bounds' paths."""
    return search_demand_exact(cost, demand_rc, starts, min_cost=min_cost, bounds=False)


def read_cog_block(ds: rasterio.DatasetReader, window: Window) -> np.ndarray:
    """Band 1 of an open cost raster in a window (a cost COG's tile-aligned block), impassable cells +inf (read_cost)."""
    return read_cost(ds.read(1, window=window))


def search_demand_cog(
    cost_path: str, shape: tuple[int, int], demand_rc: RC, starts: dict, min_cost: float = 0.0,
    memory_mb: float = MEMORY_MB, stats: dict | None = None,
) -> dict[str, PathResult | None]:
    """One plan-stage search: least_cost_paths reading the tiled cost COG at cost_path on the worker."""
    with rasterio.open(cost_path) as ds:
        if (ds.height, ds.width) != tuple(shape):
            raise ValueError(f"{cost_path}: raster is {(ds.height, ds.width)}, the job's grid is {tuple(shape)}")
        bh, bw = ds.block_shapes[0]
        tile = bh if bh == bw and bh >= 64 and not bh & (bh - 1) else TILE
        read = functools.partial(read_cog_block, ds)
        T = min(tile, ARRAY_TILE)  # the search's tiles: a block's quarters for 512² blocks, read a block at a time
        try:
            bounds = cog_bounds(cost_path, os.stat(cost_path).st_mtime_ns, read, shape, tuple(cells_of(starts)),
                                float(min_cost), tile)
            return least_cost_paths(read, shape, demand_rc, starts, min_cost, T, memory_mb, stats, bounds,
                                    block=tile if T < tile else None)
        except ValueError as e:  # a bad block: say which raster it is in
            raise ValueError(f"{cost_path}: {e}") from None
