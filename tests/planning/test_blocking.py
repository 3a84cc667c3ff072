"""The per-sample blocking rule: what stops a vehicle of a given footprint in one MC sample."""

import numpy as np
import pytest

from riskflow.classes import ClassSpec, class_costs
from riskflow.planning import (
    footprint_obstacles,
    obstacles,
    path_weights,
    sample_costs,
    window_margin,
)

ROAD, WATER = 0, 1
LUT = class_costs([ClassSpec("road", (0, 0, 0), 1.0), ClassSpec("water", (0, 0, 0), np.inf)])
R = 2.0  # vehicle radius in cells: footprint π·r² ≈ 12.6 cells
ROW = 15  # the route runs along this row of a 31 × 60 road


def route_cost(sample: np.ndarray, rule: str) -> float:
    """Cost of the straight route along ROW under one sample (H, W) of labels and `rule`."""
    rows, cols = np.full(60, ROW), np.arange(60)
    W, pixels = path_weights([(rows, cols)], sample.shape)
    blocked = obstacles(sample[None], LUT, R, rule).reshape(1, -1)[:, pixels]
    return float(sample_costs(W, sample.reshape(1, -1)[:, pixels], LUT, 1.0, blocked)[0, 0])


def road() -> np.ndarray:
    return np.full((31, 60), ROAD, np.uint8)


def test_one_pixel_speck_does_not_block():
    s = road()
    s[ROW, 30] = WATER
    assert np.isfinite(route_cost(s, "footprint"))
    assert np.isinf(route_cost(s, "any_pixel"))  # the old rule: one flicker blocks the route
    # The speck is driven over at the slowest passable class's cost (here road's): 59 cells of 1.
    assert route_cost(s, "footprint") == pytest.approx(59.0)


def test_a_wall_across_the_road_blocks_even_one_cell_wide():
    s = road()
    s[:, 30] = WATER
    assert np.isinf(route_cost(s, "footprint"))


def test_a_gap_narrower_than_the_vehicle_blocks_and_a_wide_one_does_not():
    narrow, wide = road(), road()
    narrow[:, 30:33] = WATER
    narrow[ROW - 1 : ROW + 2, 30:33] = ROAD  # 3 cells: the vehicle (4 cells wide) cannot pass
    wide[:, 30:33] = WATER
    wide[ROW - 2 : ROW + 3, 30:33] = ROAD  # 5 cells: 3 cells from each side > r + 0.5
    assert np.isinf(route_cost(narrow, "footprint"))
    assert np.isfinite(route_cost(wide, "footprint"))


def test_an_obstacle_beside_the_route_blocks_within_the_vehicle_radius():
    near, far = road(), road()
    near[ROW + 2 : ROW + 6, 28:32] = WATER  # a 4 × 4 pond (16 cells ≥ π r²) two cells off the route
    far[ROW + 3 : ROW + 7, 28:32] = WATER  # three cells off: clear of a 2-cell radius
    assert np.isinf(route_cost(near, "footprint"))
    assert np.isfinite(route_cost(far, "footprint"))


def test_samples_are_independent_and_zero_radius_is_any_pixel():
    s = np.stack([road(), road()])
    s[0, 10:13, 10:13] = WATER  # a 9-cell blob: dropped under a 2-cell radius
    s[1, 0:20, 40] = WATER  # a 20-cell line (rows 0–19): kept and inflated by r + 0.5
    out = footprint_obstacles(s, LUT, R)
    assert not out[0].any()
    assert out[1, 21, 40] and not out[1, 22, 40] and out[1, 5, 42] and not out[1, 5, 43]
    np.testing.assert_array_equal(footprint_obstacles(s, LUT, 0.0), s == WATER)


def test_a_window_with_the_margin_decides_like_the_whole_raster():
    rng = np.random.default_rng(0)
    s = (rng.random((3, 120, 120)) < 0.08).astype(np.uint8)
    s[:, 40:80, 40:80] |= (rng.random((3, 40, 40)) < 0.5).astype(np.uint8)
    whole = footprint_obstacles(s, LUT, R)
    m = window_margin(R)
    r0, r1, c0, c1 = 50 - m, 70 + m, 50 - m, 70 + m
    part = footprint_obstacles(s[:, r0:r1, c0:c1], LUT, R)
    np.testing.assert_array_equal(part[:, m:-m, m:-m], whole[:, 50:70, 50:70])


def test_unknown_rule_is_refused():
    with pytest.raises(ValueError, match="blocking rule"):
        obstacles(road()[None], LUT, R, "detour")


def test_blocked_at_reads_block_by_block_like_the_whole_raster():
    from rasterio.windows import Window

    from riskflow.planning import blocked_at

    rng = np.random.default_rng(1)
    s = (rng.random((4, 90, 70)) < 0.1).astype(np.uint8)
    s[:, 30:50, 20:40] = WATER
    pixels = np.sort(rng.choice(90 * 70, 300, replace=False))

    def read(win: Window) -> np.ndarray:  # boundless, road outside
        out = np.zeros((4, int(win.height), int(win.width)), np.uint8)
        r0, c0 = int(win.row_off), int(win.col_off)
        rs, cs = slice(max(r0, 0), min(r0 + int(win.height), 90)), slice(max(c0, 0), min(c0 + int(win.width), 70))
        out[:, rs.start - r0 : rs.stop - r0, cs.start - c0 : cs.stop - c0] = s[:, rs, cs]
        return out

    for rule in ("any_pixel", "footprint"):
        labels, blocked = blocked_at(read, pixels, (90, 70), LUT, R, rule, block=32)
        np.testing.assert_array_equal(labels, s.reshape(4, -1)[:, pixels])
        np.testing.assert_array_equal(blocked, obstacles(s, LUT, R, rule).reshape(4, -1)[:, pixels])


def test_probability_rule_blocks_a_region_in_the_share_of_samples_it_is_likely_impassable():
    from riskflow.planning import probability_obstacles, sample_levels

    p = np.full((31, 60), 0.02, np.float32)  # sure road
    p[:, 30:34] = 0.3  # a channel across the road the network gives 30% water
    p[ROW, 10] = 0.9  # a one-cell speck: never blocks (smaller than the footprint)
    levels = sample_levels(100, np.random.default_rng(0))
    assert sorted(levels) == list((np.arange(100) + 0.5) / 100)
    out = probability_obstacles(p, levels, R)
    blocked_on_route = out[:, ROW, :].any(axis=1)
    assert blocked_on_route.mean() == pytest.approx(0.3)  # exactly the samples whose level is below 0.3
    np.testing.assert_array_equal(blocked_on_route, levels < 0.3)
    assert not out[levels > 0.3][:, ROW, 10].any()
