"""Candidate paths: MCP searches against an independent Dijkstra, windows, merging, snapping."""

import pickle

import numpy as np
import pytest
import scipy.sparse as sp
from affine import Affine
from scipy.ndimage import gaussian_filter
from scipy.sparse.csgraph import dijkstra

from riskflow.planning import (
    PathResult,
    corridor_window,
    merge_candidates,
    search_demand,
    search_demand_windowed,
    search_demands,
    snap_to_passable,
)


def reference_costs(cost: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """Dijkstra on the 8-connected graph, edge a–b weighing |d|·(c_a + c_b)/2."""
    h, w = cost.shape
    idx = np.arange(h * w).reshape(h, w)
    src, dst, wt = [], [], []
    for dr, dc in [(0, 1), (1, 0), (1, 1), (1, -1)]:
        a = idx[max(0, -dr) : h - max(0, dr), max(0, -dc) : w - max(0, dc)].ravel()
        b = a + dr * w + dc
        ca, cb = cost.ravel()[a], cost.ravel()[b]
        ok = np.isfinite(ca) & np.isfinite(cb)
        src.append(a[ok])
        dst.append(b[ok])
        wt.append(np.hypot(dr, dc) * (ca[ok] + cb[ok]) / 2)
    g = sp.coo_matrix((np.concatenate(wt), (np.concatenate(src), np.concatenate(dst))), shape=(h * w,) * 2)
    return dijkstra(g.tocsr(), directed=False, indices=source[0] * w + source[1]).reshape(h, w)


def field(shape=(40, 50), seed=0, p_wall=0.15):
    rng = np.random.default_rng(seed)
    cost = rng.uniform(1, 3, shape)
    cost[rng.random(shape) < p_wall] = np.inf
    return cost


def gaussian_cost(rng, shape):
    """A smooth 1–3 cost field: detours are real, unlike in white noise."""
    f = gaussian_filter(rng.standard_normal(shape), 4)
    return 1 + 2 * (f - f.min()) / (f.max() - f.min())


def passable_cells(cost, n, rng):
    """n distinct finite-cost cells (row, col) of cost, drawn with rng."""
    rc = np.argwhere(np.isfinite(cost))
    return [tuple(int(v) for v in rc[i]) for i in rng.choice(len(rc), n, replace=False)]


def passable_points(cost, n, seed):
    return passable_cells(cost, n, np.random.default_rng(seed))


def assert_valid_path(p: PathResult, cost, start, demand):
    assert p.rows.dtype == np.int32 and p.cols.dtype == np.int32
    assert (p.rows[0], p.cols[0]) == start and (p.rows[-1], p.cols[-1]) == demand
    steps = np.abs(np.diff(np.stack([p.rows, p.cols]).astype(int), axis=1))
    assert steps.max(initial=1) == 1 and (steps.sum(0) > 0).all()
    assert np.isfinite(cost[p.rows, p.cols]).all()
    # The path's own cost under the step rule equals the reported cost.
    c = cost[p.rows, p.cols]
    own = (np.hypot(*np.diff(np.stack([p.rows, p.cols]).astype(int), axis=1)) * (c[:-1] + c[1:]) / 2).sum()
    assert own == pytest.approx(p.cost, rel=1e-9)


def test_search_matches_reference_dijkstra():
    cost = field()
    demand, *st = passable_points(cost, 9, seed=1)
    starts = {f"v{i}": p for i, p in enumerate(st)}
    res = search_demand(cost, demand, starts)
    ref = reference_costs(cost, demand)
    for name, p in starts.items():
        if np.isinf(ref[p]):
            assert res[name] is None
        else:
            assert res[name].cost == pytest.approx(ref[p], rel=1e-9)
            assert_valid_path(res[name], cost, p, demand)
    assert sum(r is not None for r in res.values()) >= 5


def test_cost_is_symmetric():
    cost = field(seed=2, p_wall=0.05)
    a, b = passable_points(cost, 2, seed=3)
    ab = search_demand(cost, b, {"v": a})["v"]
    ba = search_demand(cost, a, {"v": b})["v"]
    assert ab.cost == pytest.approx(ba.cost, rel=1e-12)


def test_unreachable_points_are_none():
    cost = np.ones((15, 15))
    cost[4:9, 4] = cost[4:9, 8] = cost[4, 4:9] = cost[8, 4:9] = np.inf  # a walled pocket around (6, 6)
    cost[0, 14] = np.inf
    res = search_demand(cost, (12, 12), {"pocket": (6, 6), "wall": (0, 14), "ok": (0, 0), "here": (12, 12)})
    assert res["pocket"] is None and res["wall"] is None
    assert res["ok"].cost > 0
    assert res["here"].cost == 0 and len(res["here"].rows) == 1
    assert all(v is None for v in search_demand(cost, (0, 14), {"ok": (0, 0)}).values())
    with pytest.raises(ValueError, match="'v9'"):
        search_demand(cost, (12, 12), {"v9": (15, 0)})
    cost[3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        search_demand(cost, (12, 12), {"ok": (0, 0)})


def test_search_demands_reuses_mcp_exactly():
    cost = field(seed=4)
    pts = passable_points(cost, 8, seed=5)
    demands = {"d0": pts[0], "d1": pts[1], "d2": pts[2]}
    starts = {f"v{i}": p for i, p in enumerate(pts[3:])}
    many = search_demands(cost, demands, starts)
    for d, rc in demands.items():
        one = search_demand(cost, rc, starts)
        for v in starts:
            assert (one[v] is None) == (many[d][v] is None)
            if one[v] is not None:
                assert one[v].cost == many[d][v].cost
                np.testing.assert_array_equal(one[v].rows, many[d][v].rows)


def test_search_is_picklable():
    cost = field(seed=6, p_wall=0.0)
    res = search_demand(cost, (0, 0), {"v": (5, 7)})["v"]
    back = pickle.loads(pickle.dumps((search_demand, res)))
    assert back[0] is search_demand and back[1].cost == res.cost


class Reader:
    """read_cost over an in-memory array that records the windows asked for."""

    def __init__(self, cost):
        self.cost, self.windows = cost, []

    def __call__(self, win):
        self.windows.append(win)
        return self.cost[win.row_off : win.row_off + win.height, win.col_off : win.col_off + win.width]


def test_windowed_equals_full_when_path_fits():
    cost = field((120, 130), seed=7, p_wall=0.05)
    starts = {"a": (50, 55), "b": (70, 60), "c": (60, 75)}
    demand = (62, 62)
    for rc in [*starts.values(), demand]:
        cost[rc] = 1.0
    reader = Reader(cost)
    win = search_demand_windowed(reader, cost.shape, demand, starts, margin_px=15)
    full = search_demand(cost, demand, starts)
    assert len(reader.windows) == 1 and reader.windows[0].width < 60
    for v in starts:
        assert win[v].cost == pytest.approx(full[v].cost, rel=1e-12)
        np.testing.assert_array_equal(win[v].rows, full[v].rows)
        np.testing.assert_array_equal(win[v].cols, full[v].cols)


def test_windowed_widens_around_a_wall():
    cost = np.ones((100, 100))
    cost[20:80, 50] = np.inf  # wall between start and demand; way round outside a small corridor
    reader = Reader(cost)
    res = search_demand_windowed(reader, cost.shape, (50, 40), {"v": (50, 60)}, margin_px=4)
    full = search_demand(cost, (50, 40), {"v": (50, 60)})
    assert len(reader.windows) > 1 and reader.windows[-1].height > reader.windows[0].height
    assert res["v"].cost == pytest.approx(full["v"].cost, rel=1e-12)
    assert_valid_path(res["v"], cost, (50, 60), (50, 40))


def test_windowed_walled_off_start_is_final_without_widening():
    cost = np.ones((200, 200))
    cost[95:106, 95] = cost[95:106, 105] = cost[95, 95:106] = cost[105, 95:106] = np.inf
    reader = Reader(cost)
    # Demand in the pocket: its region never reaches the window's edge, so no widening.
    res = search_demand_windowed(reader, cost.shape, (100, 100), {"in": (98, 98), "out": (110, 110)}, 30)
    assert res["in"] is not None and res["out"] is None
    assert len(reader.windows) == 1
    # Demand outside: the pocket's start can only be ruled out on the whole raster.
    reader = Reader(cost)
    res = search_demand_windowed(reader, cost.shape, (120, 120), {"in": (100, 100), "out": (110, 110)}, 8)
    assert res["in"] is None and res["out"] is not None
    last = reader.windows[-1]
    assert len(reader.windows) > 1 and (last.height, last.width) == cost.shape


def test_corridor_window_clips_to_raster():
    w = corridor_window((100, 80), [(5, 70), (20, 60)], 10)
    assert (w.row_off, w.col_off, w.height, w.width) == (0, 50, 31, 30)


def _pr(rows, cols, cost):
    return PathResult(np.array(rows, np.int32), np.array(cols, np.int32), cost)


def test_merge_dedups_identical_paths_across_lambdas():
    same = ([0, 1, 2], [0, 1, 1])
    per_lambda = {
        10.0: {"d": {"v1": _pr(*same, 5.0), "v2": None}},
        0.0: {"d": {"v1": _pr(*same, 3.0), "v2": _pr([4, 3], [4, 3], 1.0)}},
        50.0: {"d": {"v1": _pr([0, 1, 2], [0, 0, 1], 9.0), "v2": None}},
    }
    cands, unreachable = merge_candidates(per_lambda)
    assert [(c.vehicle, c.lambdas) for c in cands] == [("v1", (0.0, 10.0)), ("v1", (50.0,)), ("v2", (0.0,))]
    assert cands[0].predicted_cost == {0.0: 3.0, 10.0: 5.0}
    assert cands[0].length_px == pytest.approx(1 + np.sqrt(2))
    assert sorted(unreachable) == [("v2", "d", 10.0), ("v2", "d", 50.0)]


def test_candidate_xy_and_length():
    (cand,), _ = merge_candidates({1.0: {"d": {"v": _pr([0, 1], [0, 1], 2.0)}}})
    t = Affine(0.5, 0, 100, 0, -0.5, 200)
    np.testing.assert_allclose(cand.xy(t), [[100.25, 199.75], [100.75, 199.25]])
    assert cand.length_m(0.5) == pytest.approx(np.sqrt(2) / 2)


def test_snap_to_passable():
    cost = np.ones((10, 10))
    cost[3:8, 3:8] = np.inf
    assert snap_to_passable(cost, (1, 1), 2) == ((1, 1), 0.0)
    assert snap_to_passable(cost, (5, 4), 2) == ((5, 2), 2.0)
    assert snap_to_passable(cost, (4, 4), 2) == ((2, 4), 2.0)  # tie (2,4)/(4,2): smallest (row, col)
    cost[2, 3] = cost[3, 2] = np.inf
    rc, moved = snap_to_passable(cost, (3, 3), 1.5)
    assert rc == (2, 2) and moved == pytest.approx(np.sqrt(2))
    with pytest.raises(ValueError, match="'shelter'"):
        snap_to_passable(cost, (5, 5), 2.5, name="shelter")
