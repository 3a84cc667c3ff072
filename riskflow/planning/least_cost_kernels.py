"""The exact search's numba kernels: the queues (a 4-ary heap for A*, a ring of buckets for Dial), the neighbour
step, and the traceback, over the resident tiles' pools (riskflow.planning.search_tiles).

They return to the caller (riskflow.planning.least_cost) when a tile is missing or the queue is full, so that
reading tiles and growing arrays stay in Python; they release the GIL, so searches run in threads.
"""

from __future__ import annotations

import numba
import numpy as np

from riskflow.planning.search_tiles import BLOCKED, OPEN, SETTLED, TARGET, UNSEEN

SOURCE_DIR = 8
DR = np.array([-1, -1, -1, 0, 0, 1, 1, 1], dtype=np.int64)
DC = np.array([-1, 0, 1, -1, 1, -1, 0, 1], dtype=np.int64)
DLEN = np.hypot(DR, DC).astype(np.float64)

# kernel return codes
FINISHED, NEED_TILE, HEAP_FULL = 0, 1, 2


@numba.njit(cache=True, nogil=True, inline="always")
def _octile(r0, c0, r1, c1):
    a = abs(r0 - r1)
    b = abs(c0 - c1)
    return max(a, b) + (np.sqrt(2.0) - 1.0) * min(a, b)


HS = 6  # the heuristic's nearest-target candidates are kept per 2**HS × 2**HS cells


@numba.njit(cache=True, nogil=True)
def nearest_candidates(tr, tc, live, H, W, cand, ncand):
    """For each 2**HS-cell square, the live targets that are the nearest (octile) to some cell in it.

    A target whose octile distance to the square exceeds another's distance to the square's
    farthest corner is never the nearest there, so the minimum over the candidates equals the
    minimum over all live targets. cand is (squares, targets), ncand (squares,).
    """
    Q = 1 << HS
    QW = (W + Q - 1) >> HS
    for q in range(ncand.size):
        r0, c0 = (q // QW) * Q, (q % QW) * Q
        r1, c1 = min(r0 + Q, H) - 1, min(c0 + Q, W) - 1
        best_far = np.inf
        for i in range(tr.size):
            if live[i]:
                far = max(max(_octile(tr[i], tc[i], r0, c0), _octile(tr[i], tc[i], r0, c1)),
                          max(_octile(tr[i], tc[i], r1, c0), _octile(tr[i], tc[i], r1, c1)))
                best_far = min(best_far, far)
        k = 0
        for i in range(tr.size):
            if live[i]:
                near = _octile(tr[i], tc[i], min(max(tr[i], r0), r1), min(max(tc[i], c0), c1))
                if near <= best_far:
                    cand[q, k] = i
                    k += 1
        ncand[q] = k


@numba.njit(cache=True, nogil=True, inline="always")
def cost_to_go_bound(r, c, tr, tc, cand, ncand, QW, c_lb):
    """A*'s h at (r, c): c_lb × octile distance to the nearest live target; 0 if none is live.

    (tr, tc) are the targets, cand / ncand their nearest_candidates over squares QW a row.
    """
    if c_lb == 0.0:
        return 0.0
    q = (r >> HS) * QW + (c >> HS)
    best = np.inf
    for j in range(ncand[q]):
        i = cand[q, j]
        d = _octile(r, c, tr[i], tc[i])
        if d < best:
            best = d
    return c_lb * best if best < np.inf else 0.0


@numba.njit(cache=True, nogil=True, inline="always")
def _push(hk, hv, n, key, val):
    """Insert into a 4-ary min-heap of n entries (keys hk, values hv)."""
    i = n
    while i > 0:
        p = (i - 1) >> 2
        if hk[p] <= key:
            break
        hk[i] = hk[p]
        hv[i] = hv[p]
        i = p
    hk[i] = key
    hv[i] = val


@numba.njit(cache=True, nogil=True, inline="always")
def _pop(hk, hv, n):
    """Remove the root of a 4-ary heap of n entries (n ≥ 1); the caller read it first."""
    n -= 1
    key, val = hk[n], hv[n]
    i = 0
    while True:
        first = 4 * i + 1
        if first >= n:
            break
        best = first
        bk = hk[first]
        for j in range(first + 1, min(first + 4, n)):
            if hk[j] < bk:
                best, bk = j, hk[j]
        if bk >= key:
            break
        hk[i] = bk
        hv[i] = hv[best]
        i = best
    if n > 0:
        hk[i] = key
        hv[i] = val


@numba.njit(cache=True, nogil=True, inline="always")
def _missing_tile(r, c, H, W, S, TW, slot_of, dr, dc):
    """The first tile beside cell (r, c) that is not in memory, or -1."""
    for k in range(8):
        nr, nc = r + dr[k], c + dc[k]
        if 0 <= nr < H and 0 <= nc < W:
            nt = (nr >> S) * TW + (nc >> S)
            if slot_of[nt] == -1:
                return nt
    return -1


@numba.njit(cache=True, nogil=True, inline="always")
def _relax(k, r, c, t, s, lr, lc, inner, g, cu, H, W, S, TW, slot_of, cost_pool, dist_pool, state, nopen, dr, dc, dlen):
    """Step k from cell (r, c), settled at distance g with cost cu (tile t in slot s at (lr, lc); inner: all its
    neighbours in that tile): the neighbour's new distance if the step lowered it, now OPEN with step k
    as its predecessor, else -1 (outside the raster, settled, impassable or no better)."""
    M = (1 << S) - 1
    if inner:
        nt, ns, nlr, nlc = t, s, lr + dr[k], lc + dc[k]
    else:
        nr, nc = r + dr[k], c + dc[k]
        if not (0 <= nr < H and 0 <= nc < W):
            return -1.0
        nt = (nr >> S) * TW + (nc >> S)
        ns, nlr, nlc = slot_of[nt], nr & M, nc & M
    nst = state[nt, nlr, nlc] & 3
    if nst == SETTLED or nst == BLOCKED:
        return -1.0
    nd = g + dlen[k] * 0.5 * (cu + np.float64(cost_pool[ns, nlr, nlc]))
    if nst == UNSEEN or nd < dist_pool[ns, nlr, nlc]:
        nopen[nt] += nst == UNSEEN
        dist_pool[ns, nlr, nlc] = nd
        state[nt, nlr, nlc] = (k << 4) | (state[nt, nlr, nlc] & TARGET) | OPEN
        return nd
    return -1.0


@numba.njit(cache=True, nogil=True, inline="always")
def _expand_for(g, r, c, tr, tc, live, c_lb, lbt, ub, FS, last):
    """The first live start (from last on) to which a cell popped at distance g can be on an optimal path, or -1.

    (Module docstring.) lbt: the lower bounds as (blocks, blocks, starts), a block's starts in one
    cache line; with no starts every cell is expanded (returns last).
    """
    if lbt.shape[2] == 0:
        return last
    for j in range(tr.size):
        i = j + last  # the start that kept the last cell first: neighbours share it
        if i >= tr.size:
            i -= tr.size
        if live[i] and g + lbt[r >> FS, c >> FS, i] <= ub[i]:
            if g + c_lb * _octile(r, c, tr[i], tc[i]) <= ub[i]:
                return i
    return -1


# _nrt=False: the kernel allocates nothing, so numba's reference counting is not needed; with it,
# every call of a helper taking arrays (the heap, the heuristic) did 2 atomic operations per array,
# ≈ 30 % of the kernel's time (perf: NRT_incref / NRT_decref), even when the helper was inlined.
@numba.njit(cache=True, nogil=True, _nrt=False)
def search_heap(H, W, S, TW, slot_of, cost_pool, dist_pool, state, done, nopen, tile_cells, free, ctr,
            hk, hv, tr, tc, live, cand, ncand, found, c_lb, lbt, ub, FS, dr, dc, dlen):
    """Run the A* until every start is settled, the queue is empty, or a tile or heap space is missing.

    Tiles are 2**S cells a side. ctr: [heap size, free-slot count, live starts, missing
    tile id, settled cells, pushes, targets settled, cells settled but not expanded, the start
    that kept the last one, the tile of the cell that needs the missing one]; nopen counts
    each tile's OPEN cells.
    lbt (blocks, blocks, starts; blocks of 2**FS cells) and ub are search_bounds' lower and
    upper bounds per start (lbt with no starts: expand every cell). Queue values pack (the number of
    targets settled when pushed, row, col) in 16 + 24 + 24 bits, so an entry's key is
    known current without recomputing h. Returns FINISHED, NEED_TILE (ctr[3] names the
    tile; nothing was popped) or HEAP_FULL.
    """
    T = 1 << S
    M = T - 1
    QW = (W + (1 << HS) - 1) >> HS
    n = ctr[0]
    gen = ctr[6]
    while n > 0 and ctr[2] > 0:
        key, v = hk[0], hv[0]
        r, c = (v >> 24) & 0xFFFFFF, v & 0xFFFFFF
        t = (r >> S) * TW + (c >> S)
        lr, lc = r & M, c & M
        st = state[t, lr, lc]
        if st & 3 == SETTLED:
            _pop(hk, hv, n)
            n -= 1
            continue
        s = slot_of[t]
        g = dist_pool[s, lr, lc]
        if v >> 48 != gen:  # targets were settled since this entry was pushed: h may have grown
            f = g + cost_to_go_bound(r, c, tr, tc, cand, ncand, QW, c_lb)
            if f > key:
                _pop(hk, hv, n)
                _push(hk, hv, n - 1, f, (gen << 48) | (r << 24) | c)
                continue
        i = _expand_for(g, r, c, tr, tc, live, c_lb, lbt, ub, FS, ctr[8])
        expand = i >= 0
        if expand:
            ctr[8] = i
        inner = 0 < lr < M and 0 < lc < M  # all neighbours in this tile
        nt = _missing_tile(r, c, H, W, S, TW, slot_of, dr, dc) if expand and not inner else -1
        if nt >= 0:  # every neighbour's tile must be in memory before this cell is settled
            ctr[0] = n
            ctr[3] = nt
            ctr[9] = t
            return NEED_TILE
        if n + 8 > hk.size:
            ctr[0] = n
            return HEAP_FULL
        _pop(hk, hv, n)
        n -= 1
        state[t, lr, lc] = (st & 0xF0) | SETTLED
        nopen[t] -= 1
        ctr[4] += 1
        for i in range(tr.size if st & TARGET else 0):
            if live[i] and tr[i] == r and tc[i] == c:
                live[i] = False
                found[i] = g
                ctr[2] -= 1
                gen += 1
                ctr[6] = gen
                nearest_candidates(tr, tc, live, H, W, cand, ncand)
        cu = np.float64(cost_pool[s, lr, lc])
        if not expand:
            ctr[7] += 1
        for k in range(8 if expand else 0):
            nd = _relax(k, r, c, t, s, lr, lc, inner, g, cu, H, W, S, TW, slot_of, cost_pool, dist_pool, state, nopen,
                        dr, dc, dlen)
            if nd >= 0:
                nr, nc = r + dr[k], c + dc[k]
                _push(hk, hv, n, nd + cost_to_go_bound(nr, nc, tr, tc, cand, ncand, QW, c_lb),
                      (gen << 48) | (nr << 24) | nc)
                n += 1
                ctr[5] += 1
        done[t] += 1
        if done[t] == tile_cells[t]:  # every cell settled or impassable: free its slot
            free[ctr[1]] = s
            ctr[1] += 1
            slot_of[t] = -2
    ctr[0] = n
    return FINISHED


@numba.njit(cache=True, nogil=True, _nrt=False)
def search_dial(H, W, S, TW, slot_of, cost_pool, dist_pool, state, done, nopen, tile_cells, free, ctr,
                 head, nval, nnext, tr, tc, live, found, inv_delta, c_lb, lbt, ub, FS, dr, dc, dlen):
    """Dijkstra with a bucket (Dial) queue until every start is settled, the queue is empty, or space is missing.

    Bucket k holds the cells pushed with a distance in [k·δ, (k+1)·δ), δ = 1/inv_delta below
    every step's cost, so the lowest non-empty bucket's cells all have their final distance
    and are taken in any order (module docstring). head (NB,) is a ring of buckets, each a
    linked list of queue nodes (nval: row << 24 | col, nnext: the next node or -1); NB must
    exceed the largest step over δ plus 2 and be a power of two (least_cost_paths grows it as tiles are read).
    ctr as in _search, plus [10] the current bucket number, [11] the free-node list, [12]
    the nodes ever used. Returns FINISHED, NEED_TILE or HEAP_FULL (nodes missing).
    """
    T = 1 << S
    M = T - 1
    NBM = head.size - 1  # a power of two
    n = ctr[0]
    cur = ctr[10]
    fh = ctr[11]
    used = ctr[12]
    nlive, settled, pushes, kept, last = ctr[2], ctr[4], ctr[5], ctr[7], ctr[8]  # in registers, saved on return
    while n > 0 and nlive > 0:
        b = cur & NBM
        node = head[b]
        if node < 0:
            cur += 1
            continue
        v = nval[node]
        r, c = v >> 24, v & 0xFFFFFF
        t = (r >> S) * TW + (c >> S)
        lr, lc = r & M, c & M
        st = state[t, lr, lc]
        if st & 3 == SETTLED:  # a stale entry: the cell was reached again at a lower distance
            head[b] = nnext[node]
            nnext[node] = fh
            fh = node
            n -= 1
            continue
        s = slot_of[t]
        g = dist_pool[s, lr, lc]
        i = _expand_for(g, r, c, tr, tc, live, c_lb, lbt, ub, FS, last)
        expand = i >= 0
        if expand:
            last = i
        inner = 0 < lr < M and 0 < lc < M  # all neighbours in this tile
        nt = _missing_tile(r, c, H, W, S, TW, slot_of, dr, dc) if expand and not inner else -1
        if nt >= 0:  # every neighbour's tile must be in memory before this cell is settled
            ctr[0], ctr[10], ctr[11], ctr[12] = n, cur, fh, used
            ctr[2], ctr[4], ctr[5], ctr[7], ctr[8] = nlive, settled, pushes, kept, last
            ctr[3] = nt
            ctr[9] = t
            return NEED_TILE
        if n + 8 > nval.size:
            ctr[0], ctr[10], ctr[11], ctr[12] = n, cur, fh, used
            ctr[2], ctr[4], ctr[5], ctr[7], ctr[8] = nlive, settled, pushes, kept, last
            return HEAP_FULL
        head[b] = nnext[node]
        nnext[node] = fh
        fh = node
        n -= 1
        state[t, lr, lc] = (st & 0xF0) | SETTLED
        nopen[t] -= 1
        settled += 1
        for i in range(tr.size if st & TARGET else 0):
            if live[i] and tr[i] == r and tc[i] == c:
                live[i] = False
                found[i] = g
                nlive -= 1
                ctr[6] += 1
        cu = np.float64(cost_pool[s, lr, lc])
        if not expand:
            kept += 1
        for k in range(8 if expand else 0):
            nd = _relax(k, r, c, t, s, lr, lc, inner, g, cu, H, W, S, TW, slot_of, cost_pool, dist_pool, state, nopen,
                        dr, dc, dlen)
            if nd >= 0:
                nr, nc = r + dr[k], c + dc[k]
                kb = max(np.int64(nd * inv_delta), cur) & NBM  # > cur but for rounding; < cur + NB by NB's size
                if fh >= 0:
                    node = fh
                    fh = nnext[fh]
                else:
                    node = used
                    used += 1
                nval[node] = (nr << 24) | nc
                nnext[node] = head[kb]
                head[kb] = node
                n += 1
                pushes += 1
        done[t] += 1
        if done[t] == tile_cells[t]:  # every cell settled or impassable: free its slot
            free[ctr[1]] = s
            ctr[1] += 1
            slot_of[t] = -2
    ctr[0], ctr[10], ctr[11], ctr[12] = n, cur, fh, used
    ctr[2], ctr[4], ctr[5], ctr[7], ctr[8] = nlive, settled, pushes, kept, last
    return FINISHED


@numba.njit(cache=True, nogil=True)
def traceback(state, S, TW, r, c, dr, dc):
    """Cells from (r, c) back to the source along the stored step directions."""
    M = (1 << S) - 1
    rows, cols = [r], [c]
    while True:
        k = state[(r >> S) * TW + (c >> S), r & M, c & M] >> 4
        if k == SOURCE_DIR:
            break
        r, c = r - dr[k], c - dc[k]
        rows.append(r)
        cols.append(c)
    return np.array(rows, dtype=np.int32), np.array(cols, dtype=np.int32)
