"""The detour rule: a route blocked in a sample is re-routed inside a corridor of D cells around it."""

import math

import numpy as np
import pytest
from rasterio.windows import Window

from riskflow.blocking import footprint_obstacles
from riskflow.classes import ClassSpec, class_costs
from riskflow.detour import detour, detour_costs, sample_field
from riskflow.path_samples import path_weights, sample_costs
from riskflow.planning import PathResult

ROAD, WATER, MUD = 0, 1, 2
LUT = class_costs([ClassSpec("road", (0, 0, 0), 1.0), ClassSpec("water", (0, 0, 0), np.inf), ClassSpec("mud", (0, 0, 0), 3.0)])
ROW = 20  # the route runs along this row of a 41 × 80 road
ROUTE = (np.full(80, ROW), np.arange(80))


def field(labels: np.ndarray, radius: float = 1.0) -> np.ndarray:
    """One sample's cost map by the footprint rule: +inf where blocked."""
    return sample_field(labels[None], footprint_obstacles(labels[None], LUT, radius), LUT)[0]


def road() -> np.ndarray:
    return np.full((41, 80), ROAD, np.uint8)


def test_an_unblocked_route_costs_what_sample_costs_says():
    s = road()
    s[ROW, 10:20] = MUD
    W, pixels = path_weights([ROUTE], s.shape)
    expected = sample_costs(W, s.reshape(1, -1)[:, pixels], LUT, 1.0)[0, 0]
    assert detour(*ROUTE, field(s), 5) == pytest.approx(expected)


def test_a_puddle_on_the_road_costs_a_short_detour_not_the_sample():
    s = road()
    s[ROW - 2 : ROW + 3, 38:43] = WATER  # 25 cells: no speck for r = 1, and inflated it covers rows 17..23
    c = detour(*ROUTE, field(s), 8)
    assert 79 < c < 79 + 10  # around the puddle: a few cells longer than the straight 79
    assert math.isinf(detour(*ROUTE, field(s), 2))  # a corridor narrower than the way round blocks


def test_a_channel_across_the_road_still_blocks():
    s = road()
    s[:, 40:43] = WATER
    assert math.isinf(detour(*ROUTE, field(s), 15))


def test_a_gap_in_a_wall_counts_only_inside_the_corridor():
    s = road()
    s[:, 40] = WATER
    s[ROW + 10 : ROW + 14, 40] = ROAD  # a gap 10–13 rows off the route, 4 cells wide (2 after inflation by r = 1)
    assert math.isinf(detour(*ROUTE, field(s), 5))
    assert math.isfinite(detour(*ROUTE, field(s), 14))


def test_a_blocked_end_of_the_route_blocks():
    s = road()
    s[ROW - 3 : ROW + 3, 0:4] = WATER  # the vehicle's own cell is in the water
    assert math.isinf(detour(*ROUTE, field(s), 20))


def test_detour_costs_replaces_only_blocked_samples_and_is_deterministic():
    free, puddle = road(), road()
    puddle[ROW - 2 : ROW + 3, 38:43] = WATER
    labels = np.stack([free, puddle])
    blocked = footprint_obstacles(labels, LUT, 1.0)
    W, pixels = path_weights([ROUTE], free.shape)
    costs = sample_costs(W, labels.reshape(2, -1)[:, pixels], LUT, 0.5, blocked.reshape(2, -1)[:, pixels])
    assert np.isfinite(costs[0, 0]) and np.isinf(costs[0, 1])

    def window(win: Window, idx: np.ndarray) -> np.ndarray:
        at = (idx, slice(win.row_off, win.row_off + win.height), slice(win.col_off, win.col_off + win.width))
        return sample_field(labels[at], blocked[at], LUT)

    path = PathResult(*ROUTE, 79.0)
    out = detour_costs(costs, [path], window, free.shape, 8, 0.5)
    assert out[0, 0] == costs[0, 0]
    assert out[0, 1] == pytest.approx(detour(*ROUTE, field(puddle), 8) * 0.5)
    assert np.array_equal(out, detour_costs(costs, [path], window, free.shape, 8, 0.5))
    assert np.array_equal(detour_costs(costs, [path], window, free.shape, 0, 0.5), costs)  # D = 0: the footprint rule
