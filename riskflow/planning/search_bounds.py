"""Bounds that let the exact search (riskflow.planning.least_cost) skip cells without changing any cost.

A cell x popped with distance g from the demand can lie on an optimal path to a start t only
if g + LB_t(x) ≤ UB_t, where LB_t(x) ≤ d(x, t) and UB_t ≥ d(demand, t): every cell of an
optimal path to t satisfies it with equality-or-less. The search does not expand a cell that
fails it for every live start. Both bounds come from one pass over the cost tiles:

- LB (ring bound, per start and block): the raster in f × f blocks, μ_j(A) the smallest cost
  within Chebyshev block distance j of block A, μ = μ_R. Sample a path from a cell x of A
  to t each time its Chebyshev distance from the last sample reaches exactly R·f (unless it
  reaches t first): the next sample y lies in a block B exactly R blocks from A along one
  axis (the ring offsets), the other axis' offset is ≥ o = (j − 1)·f + 1 cells when B is j > 0
  blocks off it, and the segment x → y stays within R blocks of A. So the segment costs ≥
  μ(A)·octile(R·f, o) (its length is ≥ the octile offset, every cell costs ≥ μ(A)). Sharper:
  for each level ℓ = 1..R·f, the step that first reaches Chebyshev distance ℓ from x ends on a
  cell ≤ ⌈ℓ/f⌉ blocks from A, so costs ≥ μ_⌈ℓ/f⌉(A); these R·f steps are distinct, and the
  remaining length (≥ octile − R·f) costs ≥ μ(A) a unit, so the segment costs ≥
  w(A, B) = μ(A)·octile(R·f, o) + f·Σ_{j=1..R} (μ_j(A) − μ(A)) (ring_near). A Dijkstra over those
  edges from the blocks within R of block(t) (where the last, partial segment may start; it is
  charged 0) gives a lower bound per block; the search maxes it with c_lb·octile(x, t).
- UB (per start): the band path's cost, +inf where none is found (then nothing is pruned for that
  start): the exact search on the fine grid restricted to a corridor, the cells within BAND_R
  coarse cells of two coarse grids' least-cost paths (coarse cells of f_ub): (a) on the map
  coarsened by its mean (riskflow.planning.cost.coarsen; blocked where any cell is), from the points moved
  to a passable coarse cell when theirs is not (a cheapest way within 2·f_ub); (b) on the map
  min-pooled, which follows the cheap cells, such as a road one cell wide, that the mean blurs
  away. The corridor holds (a) mapped to the fine grid (riskflow.planning.cost.coarse_to_fine_path: through
  its coarse cells; the moves within 2 coarse cells of the points' cells, which are (b)'s ends), so
  the band path is never costlier than (a) priced on the fine grid, the bound used before.
  Measured on a 4096² crop of the 16384² demo-class run (10 starts, 5 demands): with (a) priced on
  the fine grid, 19–26 % above the optimum (medians), the searches settle 78 % (λ = 0) and 88 %
  (λ = 400) of the map; with the band path 52 % and 65 %, the band search itself ≈ 3–6 % of the map. The bound's
  slack mattered more than the lower bound's: with the optimum as UB, the ring bound's searches
  settle 60–68 %; with the exact cost-to-go as LB and (a) as UB, 74 %; with both exact, 3 %.
"""

from __future__ import annotations

import functools
import os
import threading
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba
import numpy as np
from rasterio.windows import Window
from scipy.ndimage import maximum_filter, minimum_filter
from skimage.graph import MCP_Geometric

RING_R = 3  # μ's neighbourhood radius in blocks
BLOCK = 16  # the ring bound's block side (cells), doubled on maps of more than RING_BLOCKS blocks
RING_BLOCKS = 1 << 18  # the ring Dijkstra is linear in blocks × starts: 16384² at 16 (2**20 blocks) took 0.8 s a
# start, at 32 0.2 s, and its searches settled 0.7 % more of the map (λ 400) in the same CPU time
MARGIN = 1e-9  # relative slack on UB, far above the float rounding of the bounds' sums
BAND_R = 3  # the band path's corridor half-width in coarse cells (≥ 2, module docstring): 1 → UB 5–6 % above the optimum, 3 → 2–3 %


@dataclass(frozen=True)
class StartBounds:
    """One cost map's lower bounds toward a fixed set of starts, and the coarse grid for upper bounds.

    lb: (blocks down, blocks across, starts) float32, the ring bound in blocks of 2**shift
    cells (a block's starts side by side: the search reads them together); coarse and guide: the
    map coarsened by f_ub, by mean and by minimum (for upper_bounds), coarse_min ≤ their finite costs.
    """

    cells: tuple
    lb: np.ndarray
    shift: int
    coarse: np.ndarray
    guide: np.ndarray
    f_ub: int
    coarse_min: float = 0.0  # ≤ every finite coarse cost (the coarse search's bucket width; 0: a heap)


def block_min(a: np.ndarray, k: int) -> np.ndarray:
    """The minimum of each k × k block of a (+inf beyond its edge)."""
    h, w = -(-a.shape[0] // k), -(-a.shape[1] // k)
    pad = np.full((h * k, w * k), np.inf)
    pad[: a.shape[0], : a.shape[1]] = a
    return pad.reshape(h, k, w, k).min(axis=(1, 3))


def block_pass(read_block: Callable[[Window], np.ndarray], shape: tuple[int, int], tile: int, f: int, f_ub: int,
               min_cost: float):
    """(block minima at f, the map coarsened by f_ub: mean, minimum) in one read of every tile.

    tile % f == tile % f_ub == f % f_ub == 0. The mean is riskflow.planning.cost.coarsen's (+inf where any
    cell is; edge blocks average the cells they have). Refuses, naming the window, a block with
    NaN or a cost below min_cost (the bounds would not hold).
    """
    H, W = shape
    gmin = np.empty((-(-H // f_ub), -(-W // f_ub)))
    coarse = np.empty_like(gmin)
    for r0 in range(0, H, tile):
        for c0 in range(0, W, tile):
            win = Window(c0, r0, min(tile, W - c0), min(tile, H - r0))
            rows = slice(r0 // f_ub, r0 // f_ub + -(-win.height // f_ub))
            cols = slice(c0 // f_ub, c0 // f_ub + -(-win.width // f_ub))
            bad = tile_blocks(np.asarray(read_block(win)), f_ub, float(min_cost), gmin[rows, cols], coarse[rows, cols])
            if bad == 1:
                raise ValueError(f"cost map contains NaN in window {win}; impassable cells must be +inf")
            if bad == 2:
                raise ValueError(f"cost map has costs below min_cost = {min_cost} in window {win}")
    return block_min(gmin, f // f_ub), coarse, gmin


@numba.njit(cache=True, nogil=True)
def tile_blocks(a, k, min_cost, bmin, bmean):
    """Each k × k block's minimum and mean of tile a into bmin, bmean; 1 if a has NaN, 2 a cost below min_cost, else 0."""
    h, w = a.shape
    for br in range(bmin.shape[0]):
        for bc in range(bmin.shape[1]):
            m, s, n = np.inf, 0.0, 0
            for r in range(br * k, min(br * k + k, h)):
                for c in range(bc * k, min(bc * k + k, w)):
                    v = np.float64(a[r, c])
                    if v != v:
                        return 1
                    if v < min_cost:
                        return 2
                    m = min(m, v)
                    s += v
                    n += 1
            bmin[br, bc] = m
            bmean[br, bc] = s / n
    return 0


def ring_near(bmin: np.ndarray, f: int, R: int):
    """(μ_R, f·Σ_{j=1..R} (μ_j − μ_R)): μ_j the blocks' minima within j blocks; 0 where μ_R is +inf (module docstring)."""
    mus = [minimum_filter(bmin, size=2 * j + 1, mode="constant", cval=np.inf) for j in range(1, R + 1)]
    mu = mus[-1]
    fin = np.isfinite(mu)
    near = np.zeros_like(mu)
    for m in mus[:-1]:
        near[fin] += m[fin] - mu[fin]  # +inf where μ_j is (the block and its near ring impassable)
    return mu, near * f


def ring_offsets(f: int, R: int):
    """The ring's block offsets (dr, dc) at Chebyshev distance R and each one's octile length bound (cells)."""
    d = np.array([(dr, dc) for dr in range(-R, R + 1) for dc in range(-R, R + 1) if max(abs(dr), abs(dc)) == R])
    j = np.abs(d).min(axis=1)  # the other offset: at least (j - 1)·f + 1 cells if j > 0
    other = np.where(j > 0, (j - 1) * f + 1, 0)
    return d[:, 0].astype(np.int64), d[:, 1].astype(np.int64), R * f + (np.sqrt(2) - 1) * other


@numba.njit(cache=True, nogil=True)
def ring_bound(mu, near, R, odr, odc, olen, br, bc):
    """The ring lower bound on the cost from each block to a cell in block (br, bc) (module docstring).

    mu: the blocks' minima within R blocks; near: the shells' extra (ring_near); (odr, odc, olen)
    = ring_offsets(f, R).
    """
    CH, CW = mu.shape
    dist = np.full((CH, CW), np.inf)
    hk = np.empty(2 * CH * CW + (2 * R + 1) ** 2)
    hv = np.empty(hk.size, np.int64)
    n = 0
    for r in range(max(0, br - R), min(CH, br + R + 1)):
        for c in range(max(0, bc - R), min(CW, bc + R + 1)):
            dist[r, c] = 0.0
            hk[n], hv[n] = 0.0, r * CW + c  # equal keys: already a heap
            n += 1
    while n > 0:  # Dijkstra with a binary heap of (key, block), stale entries skipped
        key, v = hk[0], hv[0]
        n -= 1
        hk[0], hv[0] = hk[n], hv[n]
        _sift_down(hk, hv, n, 0)
        rb, cb = v // CW, v % CW
        if key > dist[rb, cb]:
            continue
        for k in range(odr.size):
            ra, ca = rb + odr[k], cb + odc[k]
            if not (0 <= ra < CH and 0 <= ca < CW):
                continue
            nd = key + near[ra, ca] + mu[ra, ca] * olen[k]
            if nd < dist[ra, ca]:
                dist[ra, ca] = nd
                if n == hk.size:
                    hk = np.concatenate((hk, np.empty_like(hk)))
                    hv = np.concatenate((hv, np.empty_like(hv)))
                i = n
                n += 1
                while i > 0:
                    p = (i - 1) >> 1
                    if hk[p] <= nd:
                        break
                    hk[i], hv[i] = hk[p], hv[p]
                    i = p
                hk[i], hv[i] = nd, ra * CW + ca
    return dist


@numba.njit(cache=True, nogil=True, inline="always")
def _sift_down(hk, hv, n, i):
    while True:
        lo = 2 * i + 1
        if lo >= n:
            return
        if lo + 1 < n and hk[lo + 1] < hk[lo]:
            lo += 1
        if hk[i] <= hk[lo]:
            return
        hk[i], hk[lo] = hk[lo], hk[i]
        hv[i], hv[lo] = hv[lo], hv[i]
        i = lo


def ring_block(shape: tuple[int, int]) -> int:
    """The ring bound's block side for a map: BLOCK, doubled until the map has at most RING_BLOCKS blocks."""
    f = BLOCK
    while -(-shape[0] // f) * -(-shape[1] // f) > RING_BLOCKS:
        f *= 2
    return f


def start_bounds(read_block: Callable[[Window], np.ndarray], shape: tuple[int, int], cells, c_lb: float,
                 tile: int, R: int = RING_R, f: int | None = None) -> StartBounds:
    """The ring lower bounds toward each cell of cells (row, col) and the coarse grid, in one pass over the tiles."""
    f = min(f or ring_block(shape), tile)
    f_ub = min(8, f)
    bmin, coarse, guide = block_pass(read_block, shape, tile, f, f_ub, c_lb)
    mu, near = ring_near(bmin, f, R)
    offsets = ring_offsets(f, R)
    lb = np.empty(mu.shape + (len(cells),), np.float32)

    def one(i):  # numba releases the GIL: the starts' bounds in threads
        d = ring_bound(mu, near, R, *offsets, cells[i][0] // f, cells[i][1] // f)
        d32 = d.astype(np.float32)
        d32[d32 > d] = np.nextafter(d32[d32 > d], np.float32(0))  # float32 rounded down, still a bound
        lb[:, :, i] = d32

    with ThreadPoolExecutor(min(len(cells), os.cpu_count() or 1) or 1) as pool:
        list(pool.map(one, range(len(cells))))
    return StartBounds(tuple(cells), lb, f.bit_length() - 1, coarse, guide, f_ub, float(c_lb) * (1 - 1e-9))


def _exit(read_block, shape, coarse, f, rc):
    """The fine cell of a passable coarse cell cheapest to reach from rc within 2·f (MCP); rc if its cell is passable."""
    if np.isfinite(coarse[rc[0] // f, rc[1] // f]):
        return rc
    r0, c0 = max(0, rc[0] - 2 * f), max(0, rc[1] - 2 * f)
    win = Window(c0, r0, min(shape[1], rc[1] + 2 * f + 1) - c0, min(shape[0], rc[0] + 2 * f + 1) - r0)
    a = np.asarray(read_block(win), np.float64)
    cum, _ = MCP_Geometric(a, fully_connected=True).find_costs([(rc[0] - r0, rc[1] - c0)])
    rr, cc = np.mgrid[r0 : r0 + a.shape[0], c0 : c0 + a.shape[1]]
    cum[~np.isfinite(coarse[rr // f, cc // f])] = np.inf
    k = np.unravel_index(np.argmin(cum), cum.shape)
    return (int(rr[k]), int(cc[k])) if np.isfinite(cum[k]) else None


def in_corridor(read_block: Callable[[Window], np.ndarray], corridor: np.ndarray, f: int, window: Window) -> np.ndarray:
    """read_block's costs in window, +inf outside corridor (a bool grid of f × f cells): the band search's map."""
    a = np.array(read_block(window), copy=True)
    rows = np.arange(window.row_off, window.row_off + a.shape[0]) // f
    cols = np.arange(window.col_off, window.col_off + a.shape[1]) // f
    a[~corridor[np.ix_(rows, cols)]] = np.inf
    return a


def upper_bounds(bounds: StartBounds, read_block: Callable[[Window], np.ndarray], shape: tuple[int, int],
                 demand_rc, coarse_search: Callable, band_search: Callable) -> np.ndarray:
    """UB per cell of bounds.cells: the band path's cost to the demand (module docstring; +inf if none found).

    coarse_search(cost, demand, starts, min_cost) → {key: path with .rows, .cols or None} finds
    the paths on the coarse grids; band_search(read_block=, starts=) → {key: path or None} the
    band paths over in_corridor's map (least_cost passes its own searches: no import circle).
    """
    f = bounds.f_ub
    points = dict(enumerate(bounds.cells))
    paths = list(coarse_search(bounds.guide, (demand_rc[0] // f, demand_rc[1] // f),
                               {i: (p[0] // f, p[1] // f) for i, p in points.items()}, bounds.coarse_min).values())
    ed = _exit(read_block, shape, bounds.coarse, f, tuple(demand_rc))
    if ed is not None:
        exits = {i: _exit(read_block, shape, bounds.coarse, f, p) for i, p in points.items()}
        paths += coarse_search(bounds.coarse, (ed[0] // f, ed[1] // f),
                               {i: (e[0] // f, e[1] // f) for i, e in exits.items() if e is not None},
                               bounds.coarse_min).values()
    paths = [p for p in paths if p is not None]
    ub = np.full(len(bounds.cells), np.inf)
    if not paths:
        return ub
    corridor = np.zeros(bounds.guide.shape, bool)
    corridor[demand_rc[0] // f, demand_rc[1] // f] = True
    for p in paths:
        corridor[p.rows, p.cols] = True
    corridor = maximum_filter(corridor, size=2 * BAND_R + 1, mode="constant")
    band = band_search(read_block=functools.partial(in_corridor, read_block, corridor, f), starts=points)
    for i, p in band.items():
        if p is not None:
            ub[i] = p.cost * (1 + MARGIN)
    return ub


def cells_of(starts: Mapping) -> list:
    """The distinct start cells in the order the search keeps them."""
    return sorted(set(starts.values()))


_BOUNDS: dict = {}  # (cost path, mtime, shape, starts, min_cost, tile) → [lock, StartBounds], for a process's threads
_BOUNDS_LOCK = threading.Lock()


def cog_bounds(path: str, mtime: int, read, shape, cells: tuple, min_cost: float, tile: int) -> StartBounds:
    """start_bounds of one cost raster, made once per process for the searches of all its demands."""
    key = (path, mtime, tuple(shape), cells, min_cost, tile)
    with _BOUNDS_LOCK:
        entry = _BOUNDS.setdefault(key, [threading.Lock(), None])
    with entry[0]:  # the other threads wait for this map's bounds rather than make them again
        if entry[1] is None:
            entry[1] = start_bounds(read, shape, list(cells), min_cost, tile)
            with _BOUNDS_LOCK:
                while len(_BOUNDS) > 4:
                    del _BOUNDS[next(iter(_BOUNDS))]
    return entry[1]
