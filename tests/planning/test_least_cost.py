"""Exact tiled A*: equal to MCP_Geometric, admissible heuristic, bounded tiles, COG reading, schedulers."""

import functools

import dask
import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin
from skimage.graph import MCP_Geometric
from test_planning import (
    assert_valid_path,
    gaussian_cost,
    passable_cells,
    reference_costs,
)

from riskflow.planning import (
    HS,
    array_reader,
    cost_floor,
    cost_to_go_bound,
    inflate_obstacles,
    least_cost_paths,
    nearest_candidates,
    risk_cost,
    search_demand,
    search_demand_cog,
    search_demand_exact,
    stored_cost,
)


def assert_same_as_mcp(cost, demand, starts, got):
    ref = search_demand(cost, demand, starts)
    for v, p in starts.items():
        assert (got[v] is None) == (ref[v] is None), v
        if ref[v] is not None:
            assert got[v].cost == pytest.approx(ref[v].cost, rel=1e-9, abs=1e-12)
            assert_valid_path(got[v], np.asarray(cost, np.float64), tuple(p), tuple(demand))
    return ref


def risk_field(rng, shape, lam):
    """A float32 cost map as the cost stage makes it: class costs + λ·Var, cars inflated by 1 px."""
    label = np.digitize(gaussian_cost(rng, shape), [1.7, 2.3]).astype(np.uint8)  # road / tree / building
    label[gaussian_cost(rng, shape) > 2.5] = 3  # car blobs: impassable
    var = (0.2 * rng.random(shape)).astype(np.float32)
    lut = np.full(256, np.inf)
    lut[:4] = [1.0, 2.0, 3.0, np.inf]  # road, tree, building, car (riskflow.classes.class_costs' table)
    cost = inflate_obstacles(risk_cost(label, var, lut, lam), 1.0)
    assert cost[np.isfinite(cost)].min() >= cost_floor(lut) == 1.0
    return cost, cost_floor(lut)


@pytest.mark.parametrize("seed", range(12))
def test_equals_mcp_on_random_fields_with_obstacles(seed):
    rng = np.random.default_rng(seed)
    shape = tuple(int(v) for v in rng.integers(20, 110, 2))
    cost = rng.uniform(0.2, 4, shape) if seed % 2 else gaussian_cost(rng, shape)
    cost[rng.random(shape) < 0.25] = np.inf
    pts = [tuple(int(v) for v in rng.integers(0, shape)) for _ in range(9)]
    demand, starts = pts[0], {f"v{i}": p for i, p in enumerate(pts[1:])}
    for tile in (8, 32, 512):
        assert_same_as_mcp(cost, demand, starts, search_demand_exact(cost, demand, starts, tile=tile))
    # min_cost = 0 is Dijkstra: same costs
    assert_same_as_mcp(cost, demand, starts, search_demand_exact(cost, demand, starts, min_cost=0.0, tile=16))


@pytest.mark.parametrize("lam", [0.0, 10.0, 50.0])
def test_equals_mcp_with_variance_terms(lam):
    rng = np.random.default_rng(int(lam))
    cost, c_min = risk_field(rng, (96, 130), lam)
    assert cost.dtype == np.float32
    pts = passable_cells(cost, 8, rng)
    demand, starts = pts[0], {f"v{i}": p for i, p in enumerate(pts[1:])}
    got = search_demand_exact(cost, demand, starts, min_cost=c_min, tile=16)
    ref = assert_same_as_mcp(cost, demand, starts, got)
    assert sum(p is not None for p in ref.values()) >= 5


def test_unreachable_edges_corners_and_duplicates():
    cost = np.ones((40, 40))
    cost[9:18, 9] = cost[9:18, 17] = cost[9, 9:18] = cost[17, 9:18] = np.inf  # walled pocket around (13, 13)
    cost[0, 39] = np.inf
    starts = {"pocket": (13, 13), "wall": (0, 39), "corner": (39, 0), "edge": (0, 20), "corner2": (39, 39),
              "same": (39, 0), "here": (25, 30)}
    got = search_demand_exact(cost, (25, 30), starts, tile=8)
    assert got["pocket"] is None and got["wall"] is None
    assert got["here"].cost == 0 and len(got["here"].rows) == 1
    assert got["same"].cost == got["corner"].cost
    assert_same_as_mcp(cost, (25, 30), starts, got)
    # an impassable start is left out up front: the search does not flood the map for it
    stats = {}
    res = least_cost_paths(functools.partial(array_reader, cost), cost.shape, (25, 30), {"wall": (0, 39)}, 1.0, 8,
                           stats=stats)
    assert res == {"wall": None} and stats == {}
    # an impassable or walled-in demand: nothing is reachable
    assert all(p is None for p in search_demand_exact(cost, (0, 39), {"a": (5, 5)}, tile=8).values())
    assert all(p is None for p in search_demand_exact(cost, (13, 13), {"a": (5, 5), "b": (30, 30)}, tile=8).values())
    with pytest.raises(ValueError, match="'v9'"):
        search_demand_exact(cost, (12, 12), {"v9": (40, 0)})
    with pytest.raises(ValueError, match="'demand'"):
        search_demand_exact(cost, (-1, 12), {"v": (0, 0)})


def test_bad_cost_blocks_are_refused_naming_the_window():
    cost = np.ones((40, 40))
    cost[30, 30] = np.nan
    with pytest.raises(ValueError, match="NaN in window"):
        search_demand_exact(cost, (0, 0), {"v": (35, 35)}, tile=8)
    cost[30, 30] = 0.5
    with pytest.raises(ValueError, match="below min_cost = 1.0"):
        search_demand_exact(cost, (0, 0), {"v": (35, 35)}, min_cost=1.0, tile=8)
    with pytest.raises(ValueError, match="min_cost"):
        search_demand_exact(cost, (0, 0), {"v": (35, 35)}, min_cost=-1.0)
    with pytest.raises(ValueError, match="power of two"):
        search_demand_exact(cost, (0, 0), {"v": (35, 35)}, tile=12)


def test_heuristic_never_exceeds_the_true_cost_to_go():
    """h(x) = c_min × octile distance to the nearest target is admissible and consistent on real-like fields."""
    rng = np.random.default_rng(3)
    for lam in (0.0, 50.0):
        cost, c_min = risk_field(rng, (50, 60), lam)
        cost = cost.astype(np.float64)
        targets = passable_cells(cost, 3, rng)
        to_go = np.min([reference_costs(cost, t) for t in targets], axis=0)
        tr = np.array([t[0] for t in targets], np.int64)
        tc = np.array([t[1] for t in targets], np.int64)
        live = np.ones(3, bool)

        def bound():
            qw = -(-60 >> HS)
            cand, ncand = np.empty((-(-50 >> HS) * qw, 3), np.int64), np.empty(-(-50 >> HS) * qw, np.int64)
            nearest_candidates(tr, tc, live, 50, 60, cand, ncand)
            return np.array([[cost_to_go_bound(r, c, tr, tc, cand, ncand, qw, c_min) for c in range(60)]
                             for r in range(50)])

        h = bound()
        reach = np.isfinite(to_go)
        assert (h[reach] <= to_go[reach]).all()
        assert (3 * h[reach] > to_go[reach]).any()  # the check catches a bound 3× too high
        # consistency: h(a) - h(b) <= step cost for every passable 8-neighbour step
        for dr, dc in [(0, 1), (1, 0), (1, 1), (1, -1)]:
            a = np.s_[max(0, -dr) : 50 - max(0, dr), max(0, -dc) : 60 - max(0, dc)]
            b = np.s_[max(0, dr) : 50 + min(0, dr) or None, max(0, dc) : 60 + min(0, dc) or None]
            w = np.hypot(dr, dc) * (cost[a] + cost[b]) / 2
            ok = np.isfinite(w)
            assert (np.abs(h[a] - h[b])[ok] <= w[ok] + 1e-12).all()
        # settling a target only raises h: the bound over fewer targets is >= the bound over all
        live[0] = False
        h2 = bound()
        assert (h2 >= h).all()


def test_memory_is_bounded_by_tiles_not_map():
    rng = np.random.default_rng(5)
    cost = gaussian_cost(rng, (256, 256))
    demand, starts = (128, 128), {"a": (2, 3), "b": (250, 250), "c": (5, 240)}
    stats = {}
    got = least_cost_paths(functools.partial(array_reader, cost), cost.shape, demand, starts, 1.0, 16,
                           memory_mb=0.5, stats=stats)
    assert_same_as_mcp(cost, demand, starts, got)
    # 0.5 MB holds 170 tiles of 16² (12 B a cell); of 256 tiles read, far fewer were held at once
    assert stats["tiles_read"] > 150 and stats["tiles_resident_max"] < 0.6 * stats["tiles_read"]
    assert 0 < stats["tiles_open_max"] <= stats["tiles_resident_max"]  # the front's need is under what was held
    with pytest.raises(MemoryError, match="search_memory_mb"):
        least_cost_paths(functools.partial(array_reader, cost), cost.shape, demand, starts, 1.0, 16, memory_mb=0.01)


def test_heuristic_settles_fewer_cells_than_dijkstra():
    rng = np.random.default_rng(6)
    cost = gaussian_cost(rng, (200, 200))
    demand, starts = (100, 100), {"a": (100, 190), "b": (110, 180)}
    s0, s1 = {}, {}
    a = least_cost_paths(functools.partial(array_reader, cost), cost.shape, demand, starts, 0.0, 32, stats=s0)
    b = least_cost_paths(functools.partial(array_reader, cost), cost.shape, demand, starts, 1.0, 32, stats=s1,
                         order="astar")
    assert [a[k].cost for k in starts] == pytest.approx([b[k].cost for k in starts], rel=1e-12)
    assert s1["settled"] < 0.5 * s0["settled"]


def write_cog(path, cost, block=16, nodata=None):
    with rasterio.open(path, "w", driver="GTiff", height=cost.shape[0], width=cost.shape[1], count=1,
                       dtype="float32", tiled=True, blockxsize=block, blockysize=block, compress="deflate",
                       transform=from_origin(0, 0, 1, 1), crs="EPSG:32640", nodata=nodata) as dst:
        dst.write(cost.astype(np.float32)[None])


@pytest.mark.parametrize("stored", ["nan", "inf"])
def test_reads_the_tiled_cost_raster(tmp_path, stored):
    """Walls stored as the cost stage stores them (NaN, nodata NaN) or as older run folders do (+inf, nodata +inf):
    the same exact paths as MCP on the +inf array."""
    rng = np.random.default_rng(7)
    cost, c_min = risk_field(rng, (100, 90), 10.0)
    assert np.isinf(cost).any()
    if stored == "nan":
        write_cog(tmp_path / "cost.tif", stored_cost(cost), nodata=np.nan)
        with rasterio.open(tmp_path / "cost.tif") as ds:
            assert np.isnan(ds.read(1)).sum() == np.isinf(cost).sum() and np.isfinite(ds.stats(approx=False)[0].mean)
    else:
        write_cog(tmp_path / "cost.tif", cost, nodata=np.inf)
    pts = passable_cells(cost, 6, rng)
    starts = {f"v{i}": p for i, p in enumerate(pts[1:])}
    got = search_demand_cog(str(tmp_path / "cost.tif"), cost.shape, pts[0], starts, c_min)
    assert_same_as_mcp(cost, pts[0], starts, got)
    with pytest.raises(ValueError, match="cost.tif"):
        search_demand_cog(str(tmp_path / "cost.tif"), (99, 90), pts[0], starts, c_min)
    with pytest.raises(ValueError, match=r"cost.tif: cost map has costs below min_cost = 5"):
        search_demand_cog(str(tmp_path / "cost.tif"), cost.shape, pts[0], starts, 5.0)


def test_same_results_on_every_scheduler(tmp_path):
    rng = np.random.default_rng(8)
    cost, c_min = risk_field(rng, (80, 80), 50.0)
    write_cog(tmp_path / "cost.tif", cost)
    pts = passable_cells(cost, 9, rng)
    starts = {f"v{i}": p for i, p in enumerate(pts[3:])}
    tasks = [dask.delayed(search_demand_cog)(str(tmp_path / "cost.tif"), cost.shape, d, starts, c_min)
             for d in pts[:3]]
    runs = [dask.compute(*tasks, scheduler=s) for s in ("synchronous", "threads", "processes")]
    for other in runs[1:]:
        for r0, r1 in zip(runs[0], other):
            for v in starts:
                assert (r0[v] is None) == (r1[v] is None)
                if r0[v] is not None:
                    assert r0[v].cost == r1[v].cost
                    np.testing.assert_array_equal(r0[v].rows, r1[v].rows)
                    np.testing.assert_array_equal(r0[v].cols, r1[v].cols)
    # MCP_Geometric directly, as the reference the issue names
    mcp = MCP_Geometric(cost.astype(np.float64), fully_connected=True)
    cum, _ = mcp.find_costs([pts[0]])
    for v, p in starts.items():
        r = runs[0][0][v]
        assert (r is None) == (not np.isfinite(cum[p]))
        if r is not None:
            assert r.cost == pytest.approx(cum[p], rel=1e-9)


def test_nearest_candidates_give_the_minimum_over_all_live_targets():
    rng = np.random.default_rng(9)
    H, W = 300, 410
    tr, tc = rng.integers(0, H, 12), rng.integers(0, W, 12)
    live = rng.random(12) < 0.7
    qw = -(-W >> HS)
    cand, ncand = np.empty((-(-H >> HS) * qw, 12), np.int64), np.empty(-(-H >> HS) * qw, np.int64)
    nearest_candidates(tr, tc, live, H, W, cand, ncand)
    assert ncand.min() < live.sum()  # it prunes somewhere, so the comparison below means something
    r, c = rng.integers(0, H, 2000), rng.integers(0, W, 2000)
    brute = np.min([np.maximum(abs(r - a), abs(c - b)) + (np.sqrt(2) - 1) * np.minimum(abs(r - a), abs(c - b))
                    for a, b in zip(tr[live], tc[live])], axis=0)
    got = [cost_to_go_bound(int(i), int(j), tr, tc, cand, ncand, qw, 1.0) for i, j in zip(r, c)]
    np.testing.assert_allclose(got, brute, rtol=1e-12)


def test_tiles_with_no_open_cell_are_evicted_and_read_again():
    """Walled pockets in every tile keep each tile from completing: without eviction all 256 would stay resident."""
    rng = np.random.default_rng(12)
    cost = gaussian_cost(rng, (256, 256))
    for r in range(4, 256, 16):
        for c in range(4, 256, 16):
            cost[r : r + 5, c] = cost[r : r + 5, c + 4] = cost[r, c : c + 5] = cost[r + 4, c : c + 5] = np.inf
    demand, starts = (128, 120), {"a": (1, 1), "b": (254, 250), "c": (2, 250), "pocket": (6, 6)}
    stats = {}
    got = least_cost_paths(functools.partial(array_reader, cost), cost.shape, demand, starts, 1.0, 16,
                           memory_mb=0.3, stats=stats)  # 102 slots of 16² tiles
    assert got["pocket"] is None
    assert_same_as_mcp(cost, demand, starts, got)
    assert stats["tiles_evicted"] > 0 and stats["tiles_read"] > 256 and stats["tiles_resident_max"] <= 102
    assert 0 < stats["tiles_open_max"] < 102


@pytest.mark.parametrize("seed", range(8))
def test_bucket_and_heap_orders_equal_mcp(seed):
    """Dijkstra with the bucket queue (the default when min_cost > 0) and A* with the heap: MCP's costs,
    pruned or not, on fields with obstacles and λ·Var terms, starts on the map's edges and corners."""
    from test_search_bounds import smooth_risk_field

    from riskflow.planning import cells_of, start_bounds

    rng = np.random.default_rng(300 + seed)
    shape = tuple(int(v) for v in rng.integers(40, 140, 2))
    if seed % 2:
        cost, c_min = risk_field(rng, shape, [0.0, 10.0, 50.0][seed % 3])
    else:
        cost, c_min = smooth_risk_field(rng, shape, [0.0, 10.0, 50.0][seed % 3])
        cost[rng.random(shape) < 0.1] = np.inf
    pts = passable_cells(cost, 7, rng)
    rim = [p for p in map(tuple, np.argwhere(np.isfinite(cost)))
           if p[0] in (0, shape[0] - 1) or p[1] in (0, shape[1] - 1)]
    demand = rim[0] if seed % 3 == 0 else pts[0]  # sometimes the demand on the edge too
    starts = {f"v{i}": p for i, p in enumerate(pts[1:] + rim[1:: max(1, len(rim) // 4)][:4])}
    read = functools.partial(array_reader, cost)
    for tile in (8, 32):
        b = start_bounds(read, shape, cells_of(starts), c_min, tile, R=2, f=4)
        got = {}
        for order in ("dial", "astar"):
            for bounds in (None, b):
                got[order, bounds is None] = least_cost_paths(read, shape, demand, starts, c_min, tile, bounds=bounds,
                                                              order=order)
                assert_same_as_mcp(cost, demand, starts, got[order, bounds is None])
        for v in starts:  # the orders break ties differently but find the same costs
            costs = {k: None if r[v] is None else r[v].cost for k, r in got.items()}
            assert len({c is None for c in costs.values()}) == 1
            if costs["dial", True] is not None:
                assert max(costs.values()) == pytest.approx(min(costs.values()), rel=1e-12)


def test_bucket_ring_and_queue_grow(monkeypatch):
    """Tiles far from the demand cost up to 400× the floor (the ring of buckets grows when they are read),
    and the queue starts at 4 entries (grown many times): still MCP's costs; also float64 costs."""
    import riskflow.planning.least_cost as lc

    monkeypatch.setattr(lc, "QUEUE0", 4)
    rng = np.random.default_rng(21)
    r, c = np.mgrid[:90, :110]
    cost = 1 + rng.random((90, 110)) * (1 + 399 * ((r > 40) | (c > 60)))
    cost[rng.random(cost.shape) < 0.15] = np.inf
    demand = (5, 5)
    cost[demand] = 1.0
    starts = {f"v{i}": p for i, p in enumerate(passable_cells(cost, 8, rng) + [(89, 109), (0, 109)])}
    stats = {}
    got = search_demand_exact(cost, demand, starts, tile=8, bounds=False, stats=stats)
    assert_same_as_mcp(cost, demand, starts, got)
    assert stats["buckets"] >= 512  # grown from 8 (the demand's tile costs ≤ 2)
    for order in ("dial", "astar"):
        got = least_cost_paths(functools.partial(array_reader, cost), cost.shape, demand, starts, 1.0, 16, order=order)
        assert_same_as_mcp(cost, demand, starts, got)
    got = search_demand_exact(cost.astype(np.float32), demand, starts, tile=16)
    assert_same_as_mcp(cost.astype(np.float32), demand, starts, got)


def test_queue_order_is_checked():
    cost = np.ones((20, 20))
    with pytest.raises(ValueError, match="order"):
        least_cost_paths(functools.partial(array_reader, cost), cost.shape, (0, 0), {"v": (5, 5)}, 0.0, 8,
                         order="dial")  # buckets need min_cost > 0
    with pytest.raises(ValueError, match="order"):
        least_cost_paths(functools.partial(array_reader, cost), cost.shape, (0, 0), {"v": (5, 5)}, 1.0, 8,
                         order="radix")
    a = least_cost_paths(functools.partial(array_reader, cost), cost.shape, (0, 0), {"v": (5, 5)}, 0.0, 8)  # auto: heap
    assert a["v"].cost == pytest.approx(5 * np.sqrt(2))


def test_huge_cost_range_falls_back_to_the_heap(monkeypatch):
    """Costs spanning more buckets than MAX_BUCKETS: the heap, up front or once such a tile is read."""
    import riskflow.planning.least_cost as lc

    monkeypatch.setattr(lc, "MAX_BUCKETS", 64)
    rng = np.random.default_rng(5)
    cost = 1 + rng.random((60, 70))
    cost[30:, 40:] *= 1e3  # far tiles cost up to 2000× the floor
    cost[rng.random(cost.shape) < 0.1] = np.inf
    cost[3, 3] = 1.0
    starts = {f"v{i}": p for i, p in enumerate(passable_cells(cost, 6, rng) + [(59, 69)])}
    for demand in ((3, 3), (50, 60)):  # the first tile cheap (restart mid-search) or costly (heap up front)
        stats = {}
        got = search_demand_exact(cost, demand, starts, tile=8, stats=stats)
        assert_same_as_mcp(cost, demand, starts, got)
        assert "buckets" not in stats  # the heap ran


def test_tiles_read_a_block_at_a_time():
    """block = k·tile: the reader sees block windows only (but the demand's first tile), the read's other
    tiles are kept (evicted again when slots run out), and the costs are MCP's."""
    rng = np.random.default_rng(8)
    cost = gaussian_cost(rng, (150, 170))
    cost[rng.random(cost.shape) < 0.1] = np.inf
    pts = passable_cells(cost, 8, rng)
    demand, starts = pts[0], {f"v{i}": p for i, p in enumerate(pts[1:] + [(149, 169), (0, 169)])}
    for block, memory_mb in ((16, 1024), (32, 1024), (32, 0.08)):  # 0.08 MB: the front needs ≈ 55 tiles, the blocks' others crowd the slots and are evicted
        wins = []

        def read(win):
            wins.append(win)
            return array_reader(cost, win)

        stats = {}
        got = least_cost_paths(read, cost.shape, demand, starts, 1.0, 8, memory_mb=memory_mb, stats=stats, block=block)
        assert_same_as_mcp(cost, demand, starts, got)
        blocks = [w for w in wins[1:] if w.width > 1]  # the first read is the demand's tile; 1 × 1 reads check starts
        assert all(w.row_off % block == 0 and w.col_off % block == 0 for w in blocks)
        assert max(w.width for w in blocks) == block
        assert stats["tiles_read"] > len(blocks)  # a read brought in more than one tile
        if memory_mb < 1:
            assert stats["tiles_evicted"] > 0
    with pytest.raises(ValueError, match="multiple of tile"):
        least_cost_paths(functools.partial(array_reader, cost), cost.shape, demand, starts, 1.0, 8, block=12)
