"""Figures, GeoJSON and the summary page of riskflow.reporting.figures, riskflow.reporting.geojson and riskflow.reporting.summary."""

from __future__ import annotations

import copy
import json
import struct

import numpy as np
import pytest

from riskflow import reporting as rp
from riskflow.raster import block_mean

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
EXTENT = (500_000.0, 500_200.0, 2_700_000.0, 2_700_150.0)  # 200 m × 150 m


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def assert_png(path, min_bytes: int = 20_000) -> None:
    w, h = png_size(path)
    assert path.stat().st_mode & 0o044, "figure not readable by others"
    assert w >= 500 and h >= 400, (w, h)
    assert path.stat().st_size >= min_bytes
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")], "temp file left behind"


@pytest.fixture
def scene():
    rng = np.random.default_rng(1)
    h, w = 120, 160
    mosaic = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    variance = rng.random((h, w), dtype=np.float32) * 0.05
    variance[:10, :10] = np.nan
    left, right, bottom, top = EXTENT
    t = np.linspace(0, 1, 50)[:, None]
    a, b, c = np.array([left + 20, bottom + 20]), np.array([right - 30, top - 20]), np.array([left + 30, top - 30])
    paths = [
        dict(xy=a + t * (b - a), lambdas=[10.0, 50.0], vehicle="v1", demand="d1", assigned_alphas=[0.1, 1.0]),
        dict(xy=a + t * (b - a) + np.hstack([0 * t, 15 * np.sin(np.pi * t)]), lambdas=[100.0],
             vehicle="v1", demand="d1", assigned_alphas=[]),
        dict(xy=c + t * (b - c), lambdas=[10.0], vehicle="v2", demand="d1", assigned_alphas=[]),
    ]
    points = {"v1": dict(xy=a, kind="vehicle"), "v2": dict(xy=c, kind="vehicle"), "d1": dict(xy=b, kind="demand")}
    return mosaic, variance, paths, points


def test_fig_paths_and_variance(tmp_path, scene):
    mosaic, variance, paths, points = scene
    fig = rp.fig_paths(mosaic, EXTENT, paths, points, [10.0, 50.0, 100.0], "Candidate paths (NOMINAL grid)")
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "v1→d1, λ = 10, 50 — assigned at α = 0.1, 1" in labels
    assert "candidate, λ = 100" in labels and "vehicle start" in labels and "demand" in labels
    assert_png(rp.save_figure(fig, tmp_path / "figures" / "paths.png"), min_bytes=50_000)
    fig = rp.fig_variance(variance, EXTENT, paths, points)
    assert_png(rp.save_figure(fig, tmp_path / "variance.png"))
    assert_png(rp.save_figure(rp.fig_variance(variance, EXTENT), tmp_path / "variance_bare.png"))


def test_large_rasters_are_block_averaged():
    img = np.zeros((4000, 3000), dtype=np.float32)
    img[:, 1500:] = 1.0
    img[:2, :2] = np.nan
    out, ext = block_mean(img, (0.0, 3000.0, 0.0, 4000.0), max_px=1000)
    assert out.shape == (1000, 750)
    assert ext == (0.0, 3000.0, 0.0, 4000.0)
    assert out[0, 0] == 0.0 and out[0, -1] == 1.0  # NaN ignored, not propagated
    rgb, ext = block_mean(np.full((1001, 10, 3), 200, np.uint8), (0.0, 10.0, 0.0, 1001.0), max_px=500)
    assert rgb.dtype == np.uint8 and rgb.shape == (333, 3, 3) and (rgb == 200).all()
    assert ext == (0.0, 9.0, 2.0, 1001.0)  # leftover rows/cols dropped from the bottom/right


def test_fig_demand_and_total_efficiency(tmp_path):
    rng = np.random.default_rng(2)
    e1 = rng.normal(1.2, 0.1, 200)
    e2 = np.where(rng.random(200) < 0.3, 0.0, rng.normal(1.5, 0.2, 200))
    paths = [dict(id="p1", vehicle="v1", lambdas=[10.0], efficiency=e1),
             dict(id="p2", vehicle="v2", lambdas=[10.0, 50.0], efficiency=e2),
             dict(id="p3", vehicle="v3", lambdas=[50.0], efficiency=np.full(200, 0.9)),  # no spread
             dict(id="p4", vehicle="v3", lambdas=[100.0], efficiency=np.zeros(200))]  # always blocked
    fig = rp.fig_demand_efficiency("d1", paths, {0.1: ["p1", "other-demand"], 1.0: ["p2"]})
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert "assigned\nα = 0.1" in texts and "assigned\nα = 1" in texts and len(texts) == 2
    ticks = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert ticks[1] == f"v2\nλ = 10, 50\nblocked {100 * np.mean(e2 == 0):.0f}%"
    assert ticks[3] == "v3\nλ = 100\nblocked 100%"
    assert_png(rp.save_figure(fig, tmp_path / "demand_d1.png"))

    f = {0.1: rng.normal(3, 0.5, 200), 1.0: rng.normal(3.3, 0.9, 200)}
    fig = rp.fig_total_efficiency(f, {0.1: 2.4, 1.0: 3.3}, {0.1: 2.9, 1.0: 2.5})
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["α = 0.1", "α = 1"]
    assert_png(rp.save_figure(fig, tmp_path / "total.png"))


def test_fig_surprise_and_class_xent(tmp_path):
    rows = [dict(lam=lam, surprise=s, vehicle="v1", demand="d1")
            for lam, s in [(10, 40.0), (10, 55.0), (10, np.inf), (50, 12.0), (50, -3.0), (100, 1.0)]]
    fig = rp.fig_surprise(rows)
    assert "1 of 3" in [t.get_text() for t in fig.axes[0].texts]
    assert fig.axes[0].get_yticklabels()[-1].get_text() == "blocked\n(∞)"  # its own labelled band, not a made-up height
    assert_png(rp.save_figure(fig, tmp_path / "surprise.png"))
    with pytest.raises(ValueError, match="finite or \\+inf"):
        rp.fig_surprise(rows + [dict(lam=10, surprise=np.nan, vehicle="v1", demand="d1")])

    fig = rp.fig_class_xent(["road", "tree", "building", "car"], [0.2, 0.5, 0.4, np.nan], [90_000, 20_000, 35_000, 0])
    assert "no test pixels: car" in [t.get_text() for t in fig.axes[0].texts]
    assert fig.axes[0].get_xscale() == "log"
    assert_png(rp.save_figure(fig, tmp_path / "xent.png"))


def test_save_figure_leaves_nothing_on_failure(tmp_path, scene):
    fig = rp.fig_class_xent(["road"], [0.1], [10])
    target = tmp_path / "x.png"
    target.write_bytes(b"old")
    fig.savefig = lambda *a, **k: (_ for _ in ()).throw(OSError("disk full"))
    with pytest.raises(OSError):
        rp.save_figure(fig, target)
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["x.png"]


def make_geojson() -> dict:
    paths = [dict(id="v1-d1-l10", lonlat=np.array([[55.27123456789, 25.2], [55.272, 25.2011], [55.273, 25.2015]]),
                  properties=dict(vehicle="v1", demand="d1", lambdas=(10.0, 50.0), p_blocked=np.float32(0.25),
                                  cvar=np.nan, cost_m=np.inf, assigned_alphas=np.array([0.1, 1.0])))]
    points = [dict(name="v1", kind="vehicle", lonlat=(55.27123456789, 25.2), properties={}),
              dict(name="d1", kind="demand", lonlat=np.array([55.273, 25.2015]), properties=dict(priority=1))]
    return rp.paths_geojson(paths, points, dict(job="demo", nominal_grid=True, alphas=[0.1, 1.0], seed=np.int64(0)))


def test_paths_geojson_is_valid_rfc7946():
    obj = make_geojson()
    rp.check_geojson(obj)
    again = json.loads(json.dumps(obj, allow_nan=False))
    assert again == obj and "crs" not in obj
    assert obj["riskflow"] == dict(job="demo", nominal_grid=True, alphas=[0.1, 1.0], seed=0)
    line, start, demand = obj["features"]
    assert line["geometry"]["type"] == "LineString" and line["geometry"]["coordinates"][0] == [55.2712346, 25.2]
    assert line["properties"]["p_blocked"] == 0.25 and line["properties"]["cvar"] is None
    assert line["properties"]["cost_m"] is None and line["properties"]["lambdas"] == [10.0, 50.0]
    assert start["geometry"] == {"type": "Point", "coordinates": [55.2712346, 25.2]}
    assert demand["properties"] == {"feature": "demand", "name": "d1", "priority": 1}
    assert obj["bbox"] == [55.2712346, 25.2, 55.273, 25.2015]


@pytest.mark.parametrize("break_it, message", [
    (lambda o: o["features"][1]["geometry"].update(coordinates=[55.27, 95.0]), "latitude"),
    (lambda o: o["features"][1]["geometry"].update(coordinates=[181.0, 25.2]), "longitude"),
    (lambda o: o.update(crs={"type": "name", "properties": {"name": "EPSG:4326"}}), "crs"),
    (lambda o: o["features"][0]["geometry"].update(coordinates=[[55.27, 25.2]]), "at least 2"),
    (lambda o: o["features"][0]["properties"].update(x=float("nan")), "not valid JSON"),
    (lambda o: o["features"][0]["geometry"].update(type="Line"), "unknown geometry"),
    (lambda o: o["features"][0].pop("properties"), "properties"),
    (lambda o: o.update(bbox=[0, 0, 1, 1]), "outside bbox"),
    (lambda o: o.update(type="Feature"), "FeatureCollection"),
])
def test_check_geojson_rejects(break_it, message):
    obj = copy.deepcopy(make_geojson())
    break_it(obj)
    with pytest.raises(ValueError, match=message):
        rp.check_geojson(obj)


def test_paths_geojson_rejects_bad_input():
    with pytest.raises(ValueError, match="'p'.*non-finite"):
        rp.paths_geojson([dict(id="p", lonlat=[[55.0, np.nan], [55.1, 25.0]], properties={})], [], {})
    with pytest.raises(ValueError, match="latitude"):
        rp.paths_geojson([], [dict(name="d", kind="demand", lonlat=(25.2, 95.0), properties={})], {})


SUMMARY = {
    "name": "demo",
    "mosaic": "data/demo/image.tif",
    "grid": {"nominal": True, "crs": "EPSG:3857", "width": 512, "height": 384, "pixel_size_m": 0.5},
    "samples": 20,
    "lambdas": [10.0, 50.0],
    "stages": [{"name": "infer", "seconds": 41.25}, {"name": "plan", "seconds": 83.0}],
    "alphas": [
        {"alpha": 0.1, "cvar": 2.13721, "mean": 2.6049, "truth": 2.4411,
         "assignment": [{"vehicle": "v1", "demand": "d1", "path": "v1-d1-l50", "lambdas": [50.0], "p_blocked": 0.05},
                        {"vehicle": "v2", "demand": "d1", "path": "v2-d1-l10", "lambdas": [10.0, 50.0],
                         "p_blocked": 0.0}]},
        {"alpha": 1.0, "cvar": 2.9, "mean": 2.9, "truth": 1.7702,
         "assignment": [{"vehicle": "v1", "demand": "d2", "path": "v1-d2-l10", "lambdas": [10.0], "p_blocked": 0.35}]},
    ],
    "demands": ["d1", "d2"],
    "truth": {"miou": 0.7412, "calibration_error": 0.0312,
              "surprise": [{"lam": 10.0, "median": 35.25, "paths": 6, "blocked": 1},
                           {"lam": 50.0, "median": 8.125, "paths": 6, "blocked": 0}]},
    "figures": [{"file": "figures/paths.png", "caption": "Candidate paths over the mosaic"}],
    "sampling": {"blocking": "footprint", "samples": 20, "vehicle_radius_m": 1.0, "cost_mode": "variance", "resampled_tiles": 0},
    "no_route": [{"vehicle": "v3", "demand": "d2", "lambdas": [10.0, 50.0], "cause": "v3 is cut off by predicted-impassable ground"}],
    "unreachable": [{"vehicle": "v3", "demand": "d2", "lambda": 10.0}],
    "blocking_score": {"auroc_p_blocked": 0.8125, "truth_blocked": 1, "truth_passable": 11},
    "truth_share": {0.1: 1.0, 1.0: 0.7252},
}
SUMMARY["alphas"][0]["tie_break"] = {"tied": 3, "all_at_zero": True, "by": "mean", "solver_pick": ["v1-d1-l10"]}


def test_summary_markdown_reports_the_numbers():
    md = rp.summary_markdown(SUMMARY)
    assert md.startswith("# riskflow run: demo")
    assert "NOMINAL GRID — not a real location" in md
    assert "512 × 384 px, 0.5 m/px" in md and "T = 20" in md
    assert "infer 41.2 s" in md and "plan 1 min 23 s" in md and "total 2 min 4 s" in md
    assert "### α = 0.1: CVaR 2.137, mean f 2.605, on ground truth 2.441" in md
    assert "| v2 | d1 | v2-d1-l10 | 10, 50 | 0.0% |" in md
    assert "| v1 | d2 | v1-d2-l10 | 10 | 35.0% |" in md
    assert "**Not served at this α:** d2" in md and "**Not served at this α:** d1" in md
    assert "mIoU 0.741" in md and "(ECE) 0.0312" in md
    assert "| 10 | 35.25 | 6 | 1 |" in md and "| 50 | 8.125 | 6 | 0 |" in md
    assert "| 1 | 1.77 | 72.5% | 2.9 | 2.9 |" in md and "| 0.1 | 2.441 | 100.0% |" in md
    assert "Efficiency samples S = 20; blocking rule footprint (a sample blocks a route only where the vehicle of radius 1 m" in md
    assert "Tie: every assignment has CVaR 0 here; chosen by the highest mean f" in md
    assert "| v3 | d2 | 10 | v3 is cut off by predicted-impassable ground |" in md
    assert "AUROC 0.812 over 1 truth-blocked and 11 truth-passable candidates" in md
    assert "- [Candidate paths over the mosaic](figures/paths.png)" in md


def test_summary_markdown_without_truth_or_nominal_grid():
    s = copy.deepcopy(SUMMARY)
    s["grid"]["nominal"] = False
    s["truth"] = None
    for a in s["alphas"]:
        a["truth"] = None
    md = rp.summary_markdown(s)
    assert "NOMINAL" not in md and "ground truth" not in md.lower()
    assert "CVaR 2.9, mean f 2.9" in md


def test_caveats_say_why_pairs_got_no_route():
    from riskflow.reporting import no_route_causes

    unreachable = [{"vehicle": "v3", "demand": d, "lambda": lam} for d in ("d1", "d2") for lam in (0.0, 50.0)]
    unreachable += [{"vehicle": "v1", "demand": "d2", "lambda": 50.0}]  # found at λ = 0: not a pair without route
    found = [{"vehicle": v, "demand": d} for v in ("v1", "v2") for d in ("d1", "d2")]
    rows = no_route_causes(unreachable, found, ["v1", "v2", "v3"], ["d1", "d2"], {"v3": {"moved_m": 1.5}}, {"v3": "water"})
    assert [(r["vehicle"], r["demand"], r["lambdas"]) for r in rows] == [("v3", "d1", [0.0, 50.0]), ("v3", "d2", [0.0, 50.0])]
    assert rows[0]["cause"].startswith("v3 is cut off") and "v3 stood on predicted-impassable ground (water), snapped 1.5 m" in rows[0]["cause"]
    cut_d = no_route_causes([{"vehicle": v, "demand": "d2", "lambda": 0.0} for v in ("v1", "v2")],
                            [{"vehicle": "v1", "demand": "d1"}, {"vehicle": "v2", "demand": "d1"}], ["v1", "v2"], ["d1", "d2"])
    assert [r["cause"] for r in cut_d] == ["d2 is cut off by predicted-impassable ground (no vehicle reaches it)"] * 2
def test_summary_markdown_lists_pairs_without_a_route_with_the_cause():
    s = copy.deepcopy(SUMMARY)
    s.pop("no_route")  # without the plan's cause analysis: the generic cause
    s["unreachable"] = [{"vehicle": "v3", "demand": "d2", "lambda": 50.0}]
    s["paths"] = [{"vehicle": "v1", "demand": "d1", "lambdas": [10.0], "p_blocked": 1.0},
                  {"vehicle": "v2", "demand": "d1", "lambdas": [10.0], "p_blocked": 0.2}]
    md = rp.summary_markdown(s)
    assert "## Vehicle–demand pairs without a usable route" in md
    assert "| v3 | d2 | 50 | no path of finite cost: impassable cells" in md
    assert "| v1 | d1 | 10 | the planned path is blocked in every MC sample" in md and "| v2 | d1 |" not in md.split("usable route")[1]
    assert "GeoJSON positions" not in md and "local metres" in md  # the nominal banner names what a nominal run writes
    assert "without a usable route" not in rp.summary_markdown({**SUMMARY, "unreachable": []})
