"""The detour rule: a route blocked in a sample is re-routed inside a corridor of D cells around it."""

import math

import numpy as np
import pytest
from rasterio.windows import Window

from riskflow.classes import ClassSpec, class_costs
from riskflow.planning import (
    PathResult,
    detour,
    detour_costs,
    footprint_obstacles,
    path_weights,
    sample_costs,
    sample_field,
)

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


def test_the_sample_stage_detours_only_what_the_footprint_rule_blocks(tmp_path):
    """The pipeline under blocking detour: samples the footprint rule leaves passable are priced alike, none is
    blocked that the footprint rule lets pass, and the summary states the rule with D. (This synthetic scene's
    routes are blocked in no sample; the detours themselves are tested above and through the stage's reader below.)"""
    from helpers import make_model, make_scene, write_job

    from workflow.cli import main

    make_scene(tmp_path / "scene")
    make_model(tmp_path / "model.pt")
    runs = {}
    for rule in ("footprint", "detour", "probability_detour"):
        job = write_job(tmp_path, f"{rule}.yaml", output=f"out_{rule}", planning={"lambdas": [0], "vehicle_radius_m": 1.0},
                        sampling={"blocking": rule, "detour_m": 6.0})
        assert main(["run", str(job), "--quiet"]) == 0
        runs[rule] = np.load(tmp_path / f"out_{rule}/plan/samples.npz")["cost_m"]
    fp, dt = runs["footprint"], runs["detour"]
    free = np.isfinite(fp)
    np.testing.assert_array_equal(dt[free], fp[free])
    assert (np.isinf(dt) <= np.isinf(fp)).all()
    from workflow.artefacts import load_evaluation

    ev = {rule: load_evaluation(tmp_path / f"out_{rule}") for rule in runs}
    for a, b in zip(ev["footprint"].paths, ev["detour"].paths):  # other rules: the truth is "crosses truth-impassable"
        assert a["blocked_in_truth"] == a["crosses_impassable"] and a["truth_driven_cost_m"] == a["truth_cost_m"]
        assert b["blocked_in_truth"] == np.isinf(b["truth_driven_cost_m"]) and not np.isnan(b["truth_driven_cost_m"])
    assert "auroc_p_blocked_crosses_impassable" in ev["detour"].blocking
    summary = (tmp_path / "out_detour/summary.md").read_text()
    assert "blocking rule detour" in summary and "within 6 m of the route" in summary
    assert "blocking rule probability_detour" in (tmp_path / "out_probability_detour/summary.md").read_text()
    assert "blocked in truth = no detour within the rule's bound" in summary and "against 'crosses a truth-impassable cell'" in summary


def test_the_stage_reader_sees_the_footprint_rule_with_its_margin():
    """workflow.stages.sample.detour_window over a boundless reader: a window's costs equal the whole raster's, cropped."""
    from workflow.stages.sample import detour_window

    labels = np.stack([road(), road()])
    labels[1, ROW - 2 : ROW + 3, 38:43] = WATER
    labels[1, 5, 5] = WATER  # a speck: dropped, priced as the slowest passable class
    whole = sample_field(labels, footprint_obstacles(labels, LUT, 1.0), LUT)

    def read(win: Window) -> np.ndarray:  # boundless, road outside the raster
        out = np.full((2, win.height, win.width), ROAD, np.uint8)
        r0, c0 = max(win.row_off, 0), max(win.col_off, 0)
        r1, c1 = min(win.row_off + win.height, 41), min(win.col_off + win.width, 80)
        out[:, r0 - win.row_off : r1 - win.row_off, c0 - win.col_off : c1 - win.col_off] = labels[:, r0:r1, c0:c1]
        return out

    win = Window(30, 10, 20, 15)
    got = detour_window(read, LUT, 1.0)(win, np.array([1]))
    np.testing.assert_array_equal(got[0], whole[1, 10:25, 30:50])
    assert math.isinf(got[0][ROW - 10, 40 - 30]) and got[0][0, 0] == 1.0


def test_the_stage_reader_detours_the_probability_rule_s_obstacles():
    """With p_impassable and the levels, the window's obstacles are the probability rule's on the whole raster, cropped."""
    from riskflow.planning import probability_obstacles
    from workflow.stages.sample import detour_window

    labels = np.stack([road(), road(), road()])
    p = np.zeros((41, 80), np.float32)
    p[ROW - 2 : ROW + 3, 38:43] = 0.5  # water in half the samples' levels
    levels = np.array([0.25, 0.75, 0.45])
    whole = sample_field(labels, probability_obstacles(p, levels, 1.0), LUT)

    def crop(a: np.ndarray, win: Window) -> np.ndarray:  # windows inside the raster here
        return a[..., win.row_off : win.row_off + win.height, win.col_off : win.col_off + win.width]

    win = Window(30, 10, 20, 15)
    got = detour_window(lambda w: crop(labels, w), LUT, 1.0, lambda w: crop(p, w), levels)(win, np.array([0, 1]))
    np.testing.assert_array_equal(got, crop(whole[:2], win))
    assert math.isinf(got[0][ROW - 10, 10]) and math.isfinite(got[1][ROW - 10, 10])
