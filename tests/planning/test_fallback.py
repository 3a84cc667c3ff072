"""Fallback routes: a pair the predicted map walls off gets a route across a thin, unsure false obstacle, and none
across a wide river the model is sure of."""

from __future__ import annotations

import numpy as np
import pytest

from riskflow.planning import crossing, crossing_cost, inflate_obstacles, risk_cost, search_demand

ROAD, WATER = 0, 1


def class_costs(costs: list[float]) -> np.ndarray:
    """The 256-entry class-cost table of riskflow.classes.class_costs for classes 0, 1, …; the rest +inf."""
    lut = np.full(256, np.inf)
    lut[: len(costs)] = costs
    return lut


LUT = class_costs([1.0, float("inf")])


def road_cut(width: int, p_wall: float) -> tuple[np.ndarray, np.ndarray]:
    """A 40 × 60 road cut top to bottom by a band of predicted water `width` px wide at column 30, p_imp `p_wall` on it."""
    label = np.full((40, 60), ROAD, np.uint8)
    p_imp = np.full(label.shape, 0.01, np.float32)
    label[:, 30 : 30 + width] = WATER
    p_imp[:, 30 : 30 + width] = p_wall
    return label, p_imp


def plan(label, p_imp, sure=0.99, penalty=20.0):
    """(route on the predicted map, fallback route) from (20, 5) to (20, 55), both with obstacles inflated by 1 px."""
    starts = {"v1": (20, 5)}
    walled = search_demand(inflate_obstacles(risk_cost(label, np.zeros(label.shape, np.float32), LUT, 0.0), 1.0), (20, 55), starts)
    fallback = search_demand(inflate_obstacles(crossing_cost(label, p_imp, LUT, penalty, sure), 1.0), (20, 55), starts)
    return walled["v1"], fallback["v1"]


def test_a_one_pixel_false_obstacle_line_gets_a_fallback():
    label, p_imp = road_cut(1, 0.9)  # what the network is fairly, not fully, sure is water
    walled, fallback = plan(label, p_imp)
    assert walled is None  # the predicted map cuts the road
    assert fallback is not None
    cross = crossing(fallback.rows, fallback.cols, label[fallback.rows, fallback.cols] == WATER,
                     p_imp[fallback.rows, fallback.cols], 0.5)  # fmt: skip
    assert cross["impassable_m"] == pytest.approx(0.5)  # one pixel of 0.5 m, crossed straight
    assert cross["mean_p_impassable"] == pytest.approx(0.9)
    assert cross["at"][1] == 30


def test_a_wide_certain_river_gets_none():
    label, p_imp = road_cut(20, 1.0)
    assert plan(label, p_imp) == (None, None)


def test_the_sure_level_decides():
    """The same thin line: crossed while p is below the sure level, a wall at or above it."""
    label, p_imp = road_cut(1, 0.995)
    assert plan(label, p_imp, sure=0.999)[1] is not None
    assert plan(label, p_imp, sure=0.99)[1] is None


def test_the_price_grows_with_probability():
    """Two gaps in a wall, one of p 0.3 and one of p 0.9, the likelier-passable one farther away: the route takes it."""
    label = np.full((60, 60), ROAD, np.uint8)
    p_imp = np.full(label.shape, 0.0, np.float32)
    label[:, 30] = WATER
    p_imp[:, 30] = 1.0
    p_imp[20, 30], p_imp[30, 30] = 0.9, 0.3
    path = search_demand(crossing_cost(label, p_imp, LUT, 20.0, 0.99), (20, 55), {"v1": (20, 5)})["v1"]
    assert (30, 30) in set(zip(path.rows.tolist(), path.cols.tolist()))


def test_bad_settings_are_refused():
    label, p_imp = road_cut(1, 0.5)
    with pytest.raises(ValueError, match="penalty"):
        crossing_cost(label, p_imp, class_costs([3.0, float("inf")]), 2.0, 0.99)
    with pytest.raises(ValueError, match="sure"):
        crossing_cost(label, p_imp, LUT, 20.0, 0.0)
