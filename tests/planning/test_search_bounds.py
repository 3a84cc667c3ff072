"""The exact search's pruning bounds: lower bounds never above the cost-to-go, upper bounds never below the optimum."""

import functools

import numpy as np
import pytest
from skimage.graph import MCP_Geometric
from test_least_cost import assert_same_as_mcp, risk_field
from test_planning import gaussian_cost, passable_cells

from riskflow.planning import (
    RING_BLOCKS,
    array_reader,
    block_min,
    block_pass,
    cells_of,
    coarse_paths,
    coarse_to_fine_path,
    coarsen,
    least_cost_paths,
    ring_block,
    search_demand_exact,
    start_bounds,
    upper_bounds,
)


def smooth_risk_field(rng, shape, lam):
    """A smooth 1–3 cost with blob obstacles + λ·Var (Var a smooth field in [0, 0.1]); floor 1."""
    cost = gaussian_cost(rng, shape) + lam * 0.05 * (gaussian_cost(rng, shape) - 1)
    cost[gaussian_cost(rng, shape) > 2.5] = np.inf
    return cost.astype(np.float32), 1.0


def mcp_to_go(cost, target):
    cum, _ = MCP_Geometric(np.asarray(cost, np.float64), fully_connected=True).find_costs([target])
    return cum


def octile(shape, t):
    r, c = np.mgrid[: shape[0], : shape[1]]
    a, b = np.abs(r - t[0]), np.abs(c - t[1])
    return np.maximum(a, b) + (np.sqrt(2) - 1) * np.minimum(a, b)


@pytest.mark.parametrize("lam, R, f", [(0.0, 2, 8), (50.0, 2, 4), (10.0, 3, 4), (50.0, 1, 8), (10.0, 4, 8), (0.0, 6, 4)])
def test_ring_bound_never_exceeds_the_cost_to_go(lam, R, f):
    rng = np.random.default_rng(int(lam) + R)
    cost, c_min = smooth_risk_field(rng, (150, 170), lam)
    targets = passable_cells(cost, 3, rng) + [(0, 5), (149, 169)]
    targets = [t for t in targets if np.isfinite(cost[t])]
    b = start_bounds(functools.partial(array_reader, cost), cost.shape, targets, c_min, 16, R, f)
    assert b.lb.dtype == np.float32
    tight, ratio = False, []
    for i, t in enumerate(b.cells):
        exact = mcp_to_go(cost, t)
        lb = np.repeat(np.repeat(b.lb[:, :, i], f, 0), f, 1)[: cost.shape[0], : cost.shape[1]].astype(np.float64)
        reach = np.isfinite(exact)
        assert (lb[reach] <= exact[reach]).all(), t
        far = reach & (octile(cost.shape, t) > 40)
        tight |= (lb[far] > 1.25 * c_min * octile(cost.shape, t)[far]).any()  # above the straight-line bound
        ratio.append((lb[far] / exact[far]).max())
    assert tight
    assert min(ratio) > 0.6, ratio  # the check would catch a bound 1.7× too high


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_block_pass_is_coarsen_and_block_min_in_one_read(dtype):
    rng = np.random.default_rng(3)
    cost = (1 + 2 * rng.random((83, 70))).astype(dtype)  # edge tiles and edge blocks of every size
    cost[rng.random(cost.shape) < 0.05] = np.inf
    read = functools.partial(array_reader, cost)
    bmin, mean, gmin = block_pass(read, cost.shape, 32, 16, 8, 1.0)
    np.testing.assert_allclose(mean, coarsen(cost.astype(np.float64), 8), rtol=1e-12)
    np.testing.assert_array_equal(gmin, block_min(cost.astype(np.float64), 8))
    np.testing.assert_array_equal(bmin, block_min(cost.astype(np.float64), 16))
    bad = cost.copy()
    bad[70, 40] = np.nan
    with pytest.raises(ValueError, match=r"NaN in window .*row_off=64"):
        block_pass(functools.partial(array_reader, bad), cost.shape, 32, 16, 8, 1.0)
    bad[70, 40] = 0.5
    with pytest.raises(ValueError, match="below min_cost = 1.0"):
        block_pass(functools.partial(array_reader, bad), cost.shape, 32, 16, 8, 1.0)


def test_ring_block_keeps_the_ring_grid_bounded():
    assert ring_block((4000, 4000)) == ring_block((8192, 8192)) == 16
    assert ring_block((16384, 16384)) == 32 and ring_block((16385, 100)) == 16
    for side in (100, 8193, 16384, 40000):  # at most RING_BLOCKS blocks, and f no larger than needed for it
        f = ring_block((side, side))
        blocks = lambda f: (-(-side // f)) ** 2  # noqa: E731
        assert blocks(f) <= RING_BLOCKS and (f == 16 or blocks(f // 2) > RING_BLOCKS)


def test_upper_bounds_are_real_paths_or_inf():
    rng = np.random.default_rng(4)
    cost, c_min = risk_field(rng, (120, 140), 10.0)
    cost[:, 70] = np.inf  # a wall: the right half is unreachable from the left
    rc = np.argwhere(np.isfinite(cost))
    starts = [tuple(int(v) for v in rc[i]) for i in rng.choice(len(rc), 8, replace=False)]
    demand = next(tuple(int(v) for v in p) for p in rc if p[1] < 70)
    read = functools.partial(array_reader, cost)
    b = start_bounds(read, cost.shape, cells_of({i: p for i, p in enumerate(starts)}), c_min, 16)
    band = functools.partial(least_cost_paths, shape=cost.shape, demand_rc=demand, min_cost=c_min, tile=16)
    ub = upper_bounds(b, read, cost.shape, demand, coarse_paths, band)
    exact = mcp_to_go(cost, demand)
    for t, u in zip(b.cells, ub):
        assert u >= exact[t] * (1 - 1e-12)
        if t[1] > 70:
            assert not np.isfinite(u)
    assert np.isfinite(ub).any()


def test_band_path_follows_a_road_the_coarse_grid_blurs_away():
    """Cost 3 with one-cell roads (cost 1) every 20 rows and columns: the mean-coarsened grid sees no road,
    so its path prices ≈ 3 a cell; the band path (the corridor around the min-pooled grid's path) rides
    the roads. Both are real paths: never below the optimum."""
    cost = np.full((160, 180), 3.0, np.float32)
    cost[5::20, :] = cost[:, 5::20] = 1.0
    demand, starts = (5, 5), {"a": (145, 165), "b": (5, 165), "c": (150, 12)}
    read = functools.partial(array_reader, cost)
    b = start_bounds(read, cost.shape, cells_of(starts), 1.0, 16)
    band = functools.partial(least_cost_paths, shape=cost.shape, demand_rc=demand, min_cost=1.0, tile=16)
    ub = upper_bounds(b, read, cost.shape, demand, coarse_paths, band)
    f = b.f_ub  # the mean-coarsened grid's path mapped to the fine grid and priced there (the former bound)
    coarse = coarse_paths(b.coarse, (demand[0] // f, demand[1] // f), {t: (t[0] // f, t[1] // f) for t in b.cells},
                          b.coarse_min)
    never = []
    for t in b.cells:
        rows, cols = coarse_to_fine_path(coarse[t].rows, coarse[t].cols, f, cost.shape, start_rc=t, end_rc=demand)
        v = cost[rows, cols].astype(np.float64)
        never.append(np.sum(np.hypot(np.diff(rows), np.diff(cols)) * (v[1:] + v[:-1]) / 2))
    exact = mcp_to_go(cost, demand)
    for t, u, c in zip(b.cells, ub, never):
        assert exact[t] * (1 - 1e-12) <= u <= exact[t] * 1.02, (t, u, exact[t])
        assert c > 1.5 * exact[t]


@pytest.mark.parametrize("seed", range(6))
def test_pruned_search_equals_mcp_and_skips_cells(seed):
    rng = np.random.default_rng(100 + seed)
    cost, c_min = smooth_risk_field(rng, (200, 230), [0.0, 10.0, 50.0][seed % 3])
    if seed % 2:  # scattered one-cell obstacles too: they break the coarse grid's paths, so UB is often +inf
        cost[rng.random(cost.shape) < 0.02] = np.inf
    rc = np.argwhere(np.isfinite(cost))
    pts = [tuple(int(v) for v in rc[i]) for i in rng.choice(len(rc), 6, replace=False)]
    edge = [p for p in map(tuple, rc) if p[0] == 0][::50][:2]  # starts on the map edge
    demand, starts = pts[0], {f"v{i}": p for i, p in enumerate(pts[1:] + edge)}
    read = functools.partial(array_reader, cost)
    b = start_bounds(read, cost.shape, cells_of(starts), c_min, 32, R=2, f=4)
    s0, s1 = {}, {}
    plain = least_cost_paths(read, cost.shape, demand, starts, c_min, 32, stats=s0)
    got = least_cost_paths(read, cost.shape, demand, starts, c_min, 32, stats=s1, bounds=b)
    assert_same_as_mcp(cost, demand, starts, got)
    assert_same_as_mcp(cost, demand, starts, plain)
    assert s1["settled"] <= s0["settled"]
    if not seed % 2:
        assert s1["settled"] < 0.95 * s0["settled"]


def test_pruning_with_unreachable_starts_and_demands():
    rng = np.random.default_rng(11)
    cost = gaussian_cost(rng, (120, 120))
    cost[30:50, 30] = cost[30:50, 50] = cost[30, 30:51] = cost[50, 30:51] = np.inf  # a walled pocket
    starts = {"pocket": (40, 40), "edge": (0, 60), "corner": (119, 119), "far": (5, 110)}
    got = search_demand_exact(cost, (100, 10), starts)
    assert got["pocket"] is None
    assert_same_as_mcp(cost, (100, 10), starts, got)
    # a demand in the pocket reaches only the pocket's start
    got = search_demand_exact(cost, (35, 35), starts)
    assert got["pocket"] is not None and all(got[k] is None for k in ("edge", "corner", "far"))
    assert_same_as_mcp(cost, (35, 35), starts, got)
