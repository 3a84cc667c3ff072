"""Cost maps: risk_cost values, obstacle inflation, coarse planning grids."""

import numpy as np
import pytest

from riskflow.classes import ClassSpec, class_costs
from riskflow.planning import (
    coarse_to_fine_path,
    coarsen,
    inflate_obstacles,
    risk_cost,
    search_demand,
)

LUT = class_costs(
    [
        ClassSpec("road", (0, 0, 0), 1.0),
        ClassSpec("tree", (0, 0, 0), 2.0),
        ClassSpec("building", (0, 0, 0), 3.0),
        ClassSpec("car", (0, 0, 0), float("inf")),
    ]
)


def test_risk_cost_values_and_infinities():
    label = np.array([[0, 1, 2], [3, 255, 1]], np.uint8)
    var = np.array([[0.1, np.nan, 0.0], [0.2, 0.0, 0.05]], np.float32)
    out = risk_cost(label, var, LUT, 10.0)
    assert out.dtype == np.float32
    assert not np.isnan(out).any()
    np.testing.assert_allclose(out[0, [0, 2]], [1 + 10 * 0.1, 3.0], rtol=1e-6)
    np.testing.assert_allclose(out[1, 2], 2 + 10 * 0.05, rtol=1e-6)
    assert np.isinf(out[0, 1]) and np.isinf(out[1, 0]) and np.isinf(out[1, 1])
    # λ = 0 is the label cost alone; NaN variance is still nodata.
    np.testing.assert_array_equal(risk_cost(label, var, LUT, 0.0)[0], [1, np.inf, 3])


def test_risk_cost_nodata_is_inf_even_if_lut_says_otherwise():
    lut = LUT.copy()
    lut[255] = 1.0
    out = risk_cost(np.array([[255]], np.uint8), np.zeros((1, 1), np.float32), lut, 1.0)
    assert np.isinf(out[0, 0])


@pytest.mark.parametrize("lam", [-1.0, np.nan, np.inf])
def test_risk_cost_rejects_bad_lambda(lam):
    with pytest.raises(ValueError, match="lambda"):
        risk_cost(np.zeros((2, 2), np.uint8), np.zeros((2, 2), np.float32), LUT, lam)


def _brute_inflate(cost, radius):
    out = cost.copy()
    obs = np.argwhere(np.isinf(cost))
    for r, c in np.ndindex(cost.shape):
        if obs.size and (((obs - (r, c)) ** 2).sum(1) <= (radius + 0.5) ** 2).any():
            out[r, c] = np.inf
    return out


@pytest.mark.parametrize("radius", [0.0, 0.3, 0.5, 0.914, 1.0, 1.5, 2.7])
def test_inflate_matches_distance_rule(radius):
    rng = np.random.default_rng(1)
    cost = rng.uniform(1, 3, (23, 31)).astype(np.float32)
    cost[rng.random(cost.shape) < 0.02] = np.inf
    got = inflate_obstacles(cost, radius)
    np.testing.assert_array_equal(got, _brute_inflate(cost, radius))
    assert got.dtype == cost.dtype
    if radius < 0.5:
        np.testing.assert_array_equal(got, cost)


def test_inflation_closes_diagonal_gap():
    n = 12
    cost = np.ones((n, n))
    rr = np.arange(n)
    cost[rr, n - 1 - rr] = np.inf  # anti-diagonal wall: only diagonal squeezes cross it
    starts = {"v": (0, 0)}
    assert search_demand(cost, (n - 1, n - 1), starts)["v"] is not None
    assert search_demand(inflate_obstacles(cost, 0.5), (n - 1, n - 1), starts)["v"] is None


def test_coarsen_rule():
    cost = np.arange(35, dtype=np.float64).reshape(7, 5)
    cost[4, 1] = np.inf
    out = coarsen(cost, 3)
    assert out.shape == (3, 2)
    assert out[0, 0] == cost[:3, :3].mean()
    assert out[0, 1] == cost[:3, 3:].mean()  # partial block: mean of its own cells
    assert np.isinf(out[1, 0])  # one impassable fine cell blocks the coarse cell
    assert out[2, 1] == cost[6:, 3:].mean()
    np.testing.assert_array_equal(coarsen(cost, 1), cost)


@pytest.mark.parametrize("factor", [3, 4])
def test_coarse_path_maps_to_connected_passable_fine_path(factor):
    rng = np.random.default_rng(factor)
    shape = (50, 43)  # not multiples of factor: partial edge cells
    fine = rng.uniform(1, 3, shape)
    fine[rng.random(shape) < 0.01] = np.inf
    coarse = coarsen(fine, factor)
    start, demand = (1, 1), (shape[0] - 1, shape[1] - 2)
    start_c = (start[0] // factor, start[1] // factor)
    demand_c = (demand[0] // factor, demand[1] // factor)
    coarse[start_c] = coarse[demand_c] = 2.0
    fine[start] = fine[demand] = 1.0
    res = search_demand(coarse, demand_c, {"v": start_c})["v"]
    assert res is not None and len(res.rows) > 5
    # Make every fine cell of a blocked coarse cell inf so 'passable' is a strict check.
    blocked = np.kron(np.isinf(coarse), np.ones((factor, factor), bool))[: shape[0], : shape[1]]
    fine[blocked] = np.inf
    rows, cols = coarse_to_fine_path(res.rows, res.cols, factor, shape, start, demand)
    assert rows.dtype == np.int32
    assert (rows[0], cols[0]) == start and (rows[-1], cols[-1]) == demand
    steps = np.abs(np.diff(np.stack([rows, cols]), axis=1))
    assert steps.max() == 1 and (steps.sum(0) > 0).all()
    assert np.isfinite(fine[rows, cols]).all()
    cells = set(zip(res.rows.tolist(), res.cols.tolist()))
    assert set(zip((rows // factor).tolist(), (cols // factor).tolist())) <= cells


def test_coarse_to_fine_straight_through_full_cells():
    rows, cols = coarse_to_fine_path(np.array([0, 1, 1]), np.array([0, 1, 2]), 4, (8, 12))
    # Centres (1, 1), (5, 5), (5, 9): a straight diagonal, then a straight row.
    np.testing.assert_array_equal(rows, [1, 2, 3, 4, 5, 5, 5, 5, 5])
    np.testing.assert_array_equal(cols, [1, 2, 3, 4, 5, 6, 7, 8, 9])
    rows, cols = coarse_to_fine_path(np.array([1]), np.array([0]), 4, (8, 8), (4, 0), (7, 3))  # one cell
    np.testing.assert_array_equal(np.stack([rows, cols]), [[4, 5, 6, 7], [0, 1, 2, 3]])
    with pytest.raises(ValueError, match="start_rc"):
        coarse_to_fine_path(np.array([0, 1]), np.array([0, 1]), 4, (8, 8), start_rc=(5, 5))


def test_expected_cost_prices_impassable_probability_by_the_penalty():
    from riskflow.planning import (
        expected_cost,
        impassable_probability,
        sample_frequencies,
    )

    lut = class_costs([ClassSpec("road", (0, 0, 0), 1.0), ClassSpec("land", (0, 0, 0), 2.0), ClassSpec("water", (0, 0, 0), np.inf)])
    samples = np.array([[[0, 0, 2]], [[0, 1, 2]], [[0, 1, 0]], [[0, 2, 255]]], np.uint8)  # (T=4, 1, 3)
    p = sample_frequencies(samples, 3)
    np.testing.assert_allclose(p[:, 0, :2], [[1, 0.25], [0, 0.5], [0, 0.25]])
    assert np.isnan(p[:, 0, 2]).all()  # a nodata sample makes the pixel nodata
    var = np.zeros((1, 3), np.float32)
    c = expected_cost(p, var, lut, penalty=100.0, lam=0.0)
    # Σ p̄_c C̃(c): 1·1; 0.25·1 + 0.5·2 + 0.25·100
    np.testing.assert_allclose(c[0, :2], [1.0, 26.25])
    assert np.isinf(c[0, 2])
    np.testing.assert_allclose(impassable_probability(p, lut)[0, :2], [0, 0.25])
    np.testing.assert_allclose(expected_cost(p, var + 0.5, lut, 100.0, lam=4.0)[0, :2], [3.0, 28.25])
    with pytest.raises(ValueError, match="penalty"):
        expected_cost(p, var, lut, penalty=1.5, lam=0.0)  # cheaper than land: water would be a shortcut


def testpolyline_is_skimage_bresenham_joined():
    from skimage.draw import line

    from riskflow.planning import polyline

    rng = np.random.default_rng(0)
    for trial in range(3000):
        wp = rng.integers(-3, 40, (rng.integers(1, 6), 2)) if trial % 2 else rng.integers(0, 4, (rng.integers(1, 6), 2))
        rows, cols = [wp[:1, 0]], [wp[:1, 1]]
        for a, b in zip(wp[:-1], wp[1:]):  # repeated waypoints included (the second adds nothing)
            r, c = line(a[0], a[1], b[0], b[1])
            rows.append(r[1:])
            cols.append(c[1:])
        got = polyline(wp.astype(np.int64))
        assert np.array_equal(got[0], np.concatenate(rows)) and np.array_equal(got[1], np.concatenate(cols)), wp
