"""Path cost samples: sparse path weights, joint and independent MC sampling, efficiency."""

import numpy as np
import pytest

import riskflow.planning.path_samples as ps
from riskflow.classes import ClassSpec, class_costs
from riskflow.planning import (
    efficiency,
    independent_sample_costs,
    p_blocked,
    path_weights,
    sample_costs,
    search_demand,
)

LUT = class_costs(
    [ClassSpec("road", (0, 0, 0), 1.0), ClassSpec("tree", (0, 0, 0), 2.0), ClassSpec("car", (0, 0, 0), np.inf)]
)


def test_weights_reproduce_mcp_costs():
    rng = np.random.default_rng(0)
    cost = rng.uniform(1, 3, (40, 45))
    cost[rng.random(cost.shape) < 0.1] = np.inf
    free = np.argwhere(np.isfinite(cost))
    pts = [tuple(free[i]) for i in rng.choice(len(free), 8, replace=False)]
    res = [r for r in search_demand(cost, pts[0], {str(i): p for i, p in enumerate(pts[1:])}).values() if r]
    assert len(res) >= 4
    W, pixels = path_weights(res, cost.shape)
    assert W.shape == (len(res), pixels.size) and np.all(np.diff(pixels) > 0)
    np.testing.assert_allclose(W @ cost.ravel()[pixels], [r.cost for r in res], rtol=1e-12)
    # Shared pixels appear once: paths to one demand overlap near it.
    assert pixels.size < sum(len(r.rows) for r in res)


def test_weights_by_hand():
    W, pixels = path_weights([(np.array([0, 1, 1]), np.array([0, 1, 2]))], (3, 3))
    np.testing.assert_array_equal(pixels, [0, 4, 5])
    s = np.sqrt(2)
    np.testing.assert_allclose(W.toarray(), [[s / 2, (s + 1) / 2, 0.5]])


def small_case():
    paths = [(np.array([0, 0, 0]), np.array([0, 1, 2])), (np.array([2]), np.array([2]))]
    W, pixels = path_weights(paths, (3, 3))  # pixels 0, 1, 2, 8
    labels = np.array([[0, 0, 0, 0], [1, 0, 1, 2], [0, 2, 0, 0], [255, 0, 0, 1]], np.uint8)
    return W, pixels, labels


def test_sample_costs_joint():
    W, pixels, labels = small_case()
    costs = sample_costs(W, labels, LUT, pixel_size=0.5)
    assert costs.shape == (2, 4) and not np.isnan(costs).any()
    # Path 0: weights 0.5, 1, 0.5 (pixels 0, 1, 2) x class cost x 0.5 m.
    np.testing.assert_allclose(costs[0, :2], [2 * 0.5, (0.5 * 2 + 1 + 0.5 * 2) * 0.5])
    assert np.isinf(costs[0, 2]) and np.isinf(costs[0, 3])  # car, nodata
    # One-pixel path: cost 0, yet blocked where its pixel is a car.
    np.testing.assert_array_equal(costs[1], [0, np.inf, 0, 0])
    np.testing.assert_array_equal(p_blocked(costs), [0.5, 0.25])


def test_efficiency():
    e = efficiency(np.array([[500.0, np.inf, 2000.0]]))
    np.testing.assert_array_equal(e, [[2.0, 0.0, 0.5]])


def test_independent_sampling():
    W, pixels, labels = small_case()
    rng = np.random.default_rng(3)
    a = independent_sample_costs(W, labels, LUT, 0.5, 400, np.random.default_rng(3))
    b = independent_sample_costs(W, labels, LUT, 0.5, 400, rng)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (2, 400) and not np.isnan(a).any()
    # Path 0 is blocked unless pixels 0 and 1 both avoid car/nodata: P = 1 - (3/4)(3/4).
    assert p_blocked(a)[0] == pytest.approx(1 - 9 / 16, abs=0.08)
    # Costs mix passes: with labels varying per pixel, some draws differ from every joint sample.
    joint = sample_costs(W, labels, LUT, 0.5)[0]
    assert not np.isin(a[0][np.isfinite(a[0])], joint).all()
    # One pass only: independent = joint.
    one = independent_sample_costs(W, labels[:1], LUT, 0.5, 5, rng)
    np.testing.assert_array_equal(one, np.repeat(sample_costs(W, labels[:1], LUT, 0.5), 5, axis=1))


def test_independent_sampling_does_not_depend_on_block_size(monkeypatch):
    W, pixels, labels = small_case()
    a = independent_sample_costs(W, labels, LUT, 1.0, 50, np.random.default_rng(7))
    monkeypatch.setattr(ps, "_CHUNK", 8)  # two draws per block
    b = independent_sample_costs(W, labels, LUT, 1.0, 50, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)


def test_labels_shape_checked():
    W, pixels, labels = small_case()
    with pytest.raises(ValueError, match=r"\(T, 4\)"):
        sample_costs(W, labels[:, :3], LUT, 1.0)
