"""The exact search's tiles (riskflow.planning.least_cost): which are resident, the pools of their costs and distances.

A tile is read when the search first needs it, freed once all its cells are settled or
impassable, and evicted when slots run out if it has no OPEN cell (its distances are no
longer needed; it is read again if the front returns). Cell states (one byte per cell of
every tile ever read) stay for the tracebacks.
"""

from __future__ import annotations

import numba
import numpy as np
from rasterio.windows import Window

# cell state: low 2 bits status, bit 2 set on a start's cell until it is settled, high 4 bits the
# direction index of the step that reached it
UNSEEN, OPEN, SETTLED, BLOCKED = 0, 1, 2, 3
TARGET = 4
PAD = 8  # cells past each row of the cost and distance tiles of 128 cells a side or more


@numba.njit(cache=True, nogil=True)
def _fill(a, cost, state, set_state, min_cost):
    """Copy block a into a cost tile (+inf beyond a's edge) and, if set_state, its cells' states.

    Returns (code, the largest finite cost, passable cells): code 0, or 1 for a NaN, 2 for a cost
    below min_cost (the tile is then unusable). ≈ 5× faster than the numpy passes it replaced.
    """
    h, w = a.shape
    T = state.shape[0]
    c_max = 0.0
    passable = 0
    for i in range(T):
        for j in range(T):
            if i < h and j < w:
                v = a[i, j]
                if np.isnan(v):
                    return 1, 0.0, 0
                if v < min_cost:
                    return 2, 0.0, 0
                cost[i, j] = v
                fin = np.isfinite(v)
            else:  # an edge tile: the part outside the raster is impassable
                cost[i, j] = np.inf
                fin = False
            if fin:
                passable += 1
                c_max = max(c_max, np.float64(v))
            if set_state:
                state[i, j] = UNSEEN if fin else BLOCKED
    return 0, c_max, passable


class Tiles:
    """The search's tile bookkeeping and the pools of resident cost and distance tiles."""

    def __init__(self, read_block, shape, tile, memory_mb, first, min_cost, group=1):
        H, W = shape
        self.group = group  # tiles read group × group at a time (one block of the raster), the others kept
        self.read, self.shape, self.T = read_block, shape, tile
        self.TH, self.TW = -(-H // tile), -(-W // tile)
        n = self.TH * self.TW
        self.dtype = np.float64 if first.dtype == np.float64 else np.float32
        pad = PAD if tile >= 128 else 0
        per_tile = tile * (tile + pad) * (8 + np.dtype(self.dtype).itemsize)
        slots = int(min(n, max(9, memory_mb * 2**20 // per_tile)))
        self.memory_mb, self.min_cost = memory_mb, min_cost
        self.resident_max = 0
        self.open_max = 0  # the most tiles with OPEN cells at a load: what the front needs resident
        # np.empty does not touch its pages: only slots and state tiles in use become resident.
        # rows padded past a power-of-two stride: the search reads 3 rows of a column at once, and rows
        # 2 or 4 KiB apart fall in the same L1 cache sets (≈ 1.3× slower at 512² tiles)
        self.cost = np.empty((slots, tile, tile + pad), self.dtype)
        self.dist = np.empty((slots, tile, tile + pad), np.float64)
        self.state = np.empty((n, tile, tile), np.uint8)
        self.slot_of = np.full(n, -1, np.int64)
        self.done = np.zeros(n, np.int64)
        self.nopen = np.zeros(n, np.int64)
        self.seen = np.zeros(n, bool)
        self.tile_cells = np.full(n, tile * tile, np.int64)
        self.free = np.arange(slots - 1, -1, -1, dtype=np.int64)
        self.nfree = slots
        self.loaded = self.evicted = 0
        self.c_max = 0.0  # the largest finite cost read so far (the bucket queue's span)
        self.targets: dict[int, list] = {}

    def mark_targets(self, cells) -> None:
        """Flag the start cells (row, col) in their tiles' states, now for tiles read already, else when read."""
        self.targets = {}
        for r, c in cells:
            self.targets.setdefault((r // self.T) * self.TW + c // self.T, []).append((r % self.T, c % self.T))
        for t in np.flatnonzero(self.seen):
            self._flag(int(t))

    def _flag(self, t: int) -> None:
        for lr, lc in self.targets.get(t, []):
            if self.state[t, lr, lc] & 3 != BLOCKED:
                self.state[t, lr, lc] |= TARGET

    def evict(self, near: int) -> None:
        """Free the slot of a tile with no OPEN cell (its distances are no longer needed), not next to tile near."""
        r, c = np.divmod(np.arange(self.slot_of.size), self.TW)
        nr, nc = divmod(near, self.TW)
        ok = (self.slot_of >= 0) & (self.nopen == 0) & ((np.abs(r - nr) > 1) | (np.abs(c - nc) > 1))
        if ok.any():
            v = int(np.flatnonzero(ok)[0])
            self.free[self.nfree] = self.slot_of[v]
            self.nfree += 1
            self.slot_of[v] = -1  # read again if the front comes back to it; its cell states stay
            self.evicted += 1

    def load(self, t: int, block: np.ndarray | None = None, near: int = -1) -> None:
        """Make tile t resident (read, or from block); with group > 1, also its group's other tiles not
        resident, while free slots last (they are evictable until the front reaches them)."""
        if self.group == 1 or block is not None:
            return self._load(t, block, near)
        G, T, (H, W) = self.group, self.T, self.shape
        tr, tc = divmod(t, self.TW)
        gr, gc = tr // G * G, tc // G * G
        big = np.asarray(self.read(Window(gc * T, gr * T, min(G * T, W - gc * T), min(G * T, H - gr * T))))
        group = [(r, c) for r in range(gr, min(gr + G, self.TH)) for c in range(gc, min(gc + G, self.TW))]
        for r, c in sorted(group, key=lambda rc: rc != (tr, tc)):  # t first: the others only take free slots
            t2 = r * self.TW + c
            if t2 == t or (self.slot_of[t2] == -1 and self.nfree > 0):
                self._load(t2, big[(r - gr) * T : (r - gr + 1) * T, (c - gc) * T : (c - gc + 1) * T], near)

    def _load(self, t: int, block: np.ndarray | None, near: int) -> None:
        if self.nfree == 0 and near >= 0:
            self.evict(near)
        if self.nfree == 0:
            raise MemoryError(
                f"the search front needs more than {self.cost.shape[0]} resident {self.T}² tiles "
                f"(planning.search_memory_mb = {self.memory_mb}); raise it"
            )
        tr, tc = divmod(t, self.TW)
        T = self.T
        win = Window(tc * T, tr * T, min(T, self.shape[1] - tc * T), min(T, self.shape[0] - tr * T))
        a = np.asarray(self.read(win) if block is None else block)
        if a.shape != (win.height, win.width):
            raise ValueError(f"read_block returned shape {a.shape} for a window of {(win.height, win.width)}")
        s = self.free[self.nfree - 1]
        # one pass: check, copy into the slot (distances are read only once a cell is OPEN), and the states
        # of a tile read for the first time (read again after an eviction, its states and count stand)
        code, c_max, passable = _fill(a, self.cost[s], self.state[t], not self.seen[t], float(self.min_cost))
        if code == 1:
            raise ValueError(f"cost map contains NaN in window {win}; impassable cells must be +inf")
        if code == 2:  # the bounds and bucket widths must hold, or the search would not be exact
            raise ValueError(f"cost map has costs below min_cost = {self.min_cost} in window {win}")
        self.nfree -= 1
        self.slot_of[t] = s
        self.c_max = max(self.c_max, c_max)
        self.loaded += 1
        self.resident_max = max(self.resident_max, self.cost.shape[0] - self.nfree)
        self.open_max = max(self.open_max, int(np.count_nonzero(self.nopen)))
        if self.seen[t]:
            return
        self.seen[t] = True
        self._flag(t)
        self.done[t] = T * T - passable
        if self.done[t] == T * T:
            self.free[self.nfree] = s
            self.nfree += 1
            self.slot_of[t] = -2
