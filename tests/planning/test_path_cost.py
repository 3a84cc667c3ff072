"""Properties of a path's cost for any cost field: the design's step rule, symmetric, linear in the cell costs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from riskflow.planning import path_weights, search_demand


@st.composite
def cost_fields(draw):
    """A small cost field with some impassable cells and two distinct passable points."""
    shape = (draw(st.integers(2, 12)), draw(st.integers(2, 12)))
    cost = draw(arrays(np.float64, shape, elements=st.floats(0.1, 10.0)))
    walls = draw(arrays(np.bool_, shape, elements=st.sampled_from([False, False, False, True])))
    cost[walls] = np.inf
    free = np.argwhere(np.isfinite(cost))
    assume(len(free) >= 2)
    i, j = draw(st.lists(st.integers(0, len(free) - 1), min_size=2, max_size=2, unique=True))
    return cost, tuple(int(v) for v in free[i]), tuple(int(v) for v in free[j])


def step_rule(rows, cols, cost) -> float:
    """A path's cost by the design's definition: Σ over steps |d|·(c_a + c_b)/2."""
    c = cost[rows, cols]
    return float((np.hypot(np.diff(rows), np.diff(cols)) * (c[:-1] + c[1:]) / 2).sum())


@settings(max_examples=80, deadline=None)
@given(cost_fields())
def test_path_cost_is_symmetric(field):
    cost, a, b = field
    ab = search_demand(cost, b, {"v": a})["v"]
    ba = search_demand(cost, a, {"v": b})["v"]
    assert (ab is None) == (ba is None)
    if ab is not None:
        assert ab.cost == pytest.approx(ba.cost, rel=1e-12)
        assert step_rule(ab.rows, ab.cols, cost) == pytest.approx(ab.cost, rel=1e-12)


@settings(max_examples=80, deadline=None)
@given(cost_fields(), st.floats(0.0, 5.0), st.floats(0.0, 5.0), st.integers(0, 2**32 - 1), st.floats(0.1, 10.0))
def test_path_cost_is_linear_in_cell_costs(field, alpha, beta, seed, k):
    """W prices a path as a linear function of its cells, the one MCP optimises; scaling costs scales optima."""
    cost, a, b = field
    found = search_demand(cost, b, {"v": a})["v"]
    assume(found is not None)
    W, pixels = path_weights([found], cost.shape)
    other = np.random.default_rng(seed).uniform(0.1, 10.0, cost.shape)
    mixed = np.where(np.isfinite(cost), alpha * np.where(np.isfinite(cost), cost, 0.0) + beta * other, np.inf)

    def price(c: np.ndarray) -> float:
        return float((W @ c.ravel()[pixels])[0])

    assert price(cost) == pytest.approx(found.cost, rel=1e-12)
    assert price(mixed) == pytest.approx(alpha * price(cost) + beta * price(other), rel=1e-12, abs=1e-12)
    assert price(other) == pytest.approx(step_rule(found.rows, found.cols, other), rel=1e-12)
    scaled = search_demand(k * cost, b, {"v": a})["v"]
    assert scaled.cost == pytest.approx(k * found.cost, rel=1e-9)
