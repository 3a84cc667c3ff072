"""`riskflow run` end to end on a small real scene: outputs, skipping, MCAP read-back, schedulers."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import rasterio
from helpers import (
    SCREENSHOTS,
    assert_same_raster,
    open_in_chromium,
    write_job,
)

from riskflow.reporting import check_geojson
from workflow.cli import main

RASTERS = ["label.tif", "variance.tif", "samples.tif", "entropy.tif", "mutual_info.tif", "confidence.tif", "nll.tif"]


@pytest.fixture(scope="module")
def case(inputs):
    root = inputs(name="run")
    job = write_job(root)
    assert main(["run", str(job), "--quiet"]) == 0
    return root, job


def test_run_folder_has_every_output(case):
    root, _ = case
    out = root / "out"
    for name in RASTERS + ["paths.geojson", "assignment.csv", "assignment.json", "summary.json", "summary.md",
                           "manifest.json", "run.mcap", "evaluation.json", "plan/candidates.json", "plan/samples.npz",
                           "cost/cost_lambda_0.tif", "cost/cost_lambda_50.tif", "figures/paths.png", "figures/variance.png",
                           "figures/total_efficiency.png", "figures/surprise.png"]:
        assert (out / name).exists(), name
    assert not list(out.rglob("*.partial")), "no temporary files left behind"
    assert not (out / "tiles").exists()


def test_first_run_records_tile_previews_and_a_mosaic_preview(case):
    """The first run's record has record.tile_previews tile thumbnails; mosaic_preview.tif is the model's input."""
    from mcap.reader import make_reader

    root, _ = case
    with open(root / "out/run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()}
    assert counts["/infer/tile_preview"] == 4
    with rasterio.open(root / "scene/image.tif") as src, rasterio.open(root / "out/mosaic_preview.tif") as prev:
        assert prev.crs == src.crs and prev.transform == src.transform  # small mosaic: decimation 1
        np.testing.assert_array_equal(prev.read(), src.read([1, 2, 3]))


def test_rasters_are_georeferenced_cogs(case):
    root, _ = case
    with rasterio.open(root / "scene/image.tif") as src:
        crs, transform = src.crs, src.transform
    for name in RASTERS:
        with rasterio.open(root / "out" / name) as ds:
            assert ds.crs == crs and ds.transform == transform, name
            assert ds.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG", name
            assert ds.overviews(1) or max(ds.width, ds.height) <= 512, name
    with rasterio.open(root / "out/label.tif") as ds:
        assert ds.nodata == 255 and ds.colormap(1)[0][:3] == (128, 64, 128)
        assert ds.read(1).max() < 12
    with rasterio.open(root / "out/samples.tif") as ds:
        assert ds.count == 4


def test_manifest_records_peak_memory_per_stage(case):
    """Each stage's end records the process's peak RSS so far: positive, never decreasing along the run."""
    root, _ = case
    stages = json.loads((root / "out/manifest.json").read_text())["stages"]
    order = ["infer", "cost", "plan", "sample", "assign", "evaluate", "report"]
    peaks = [stages[s]["peak_rss_mb"] for s in order]
    assert all(p > 50 for p in peaks), peaks  # python + numpy + torch alone are more than 50 MB
    assert peaks == sorted(peaks)


def _channel_counts(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    return {summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()}


def test_rerun_skips_every_stage_and_keeps_the_record(case, capsys):
    """A no-op rerun rewrites run.mcap with the same channels and at least as many messages (tile previews,
    stage events, warnings republished from the run folder); its stage events say skipped, with the original time."""
    root, job = case
    before = json.loads((root / "out/manifest.json").read_text())["stages"]
    counts = _channel_counts(root / "out/run.mcap")
    assert main(["run", str(job)]) == 0
    out, err = capsys.readouterr()
    for stage in ("infer", "cost", "plan", "sample", "assign", "evaluate", "report"):
        assert f"{stage}: up to date, skipped" in err
        assert f"{stage} {before[stage]['seconds']:.1f} s (skipped now: up to date)" in out
    after = json.loads((root / "out/manifest.json").read_text())["stages"]
    assert {k: v["finished"] for k, v in before.items()} == {k: v["finished"] for k, v in after.items()}
    again = _channel_counts(root / "out/run.mcap")
    assert set(again) == set(counts) and all(again[t] >= n for t, n in counts.items()), (counts, again)
    assert again["/infer/tile_preview"] == counts["/infer/tile_preview"] == 4
    assert main(["inspect", str(root / "out/run.mcap")]) == 0
    table = capsys.readouterr().out
    for stage in ("infer", "report"):
        line = next(ln for ln in table.splitlines() if ln.startswith(f"{stage} "))
        assert f"{before[stage]['seconds']:.3f}" in line and "skipped (up to date)" in line


def _log_times(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(c.topic, m.log_time) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def test_no_op_rerun_keeps_every_message_log_time(case, capsys):
    """A rerun that skips every stage rebuilds run.mcap on the run's timeline: the same topics with the
    same log times, message by message, spanning the run's real duration (inspect's time line)."""
    root, job = case
    assert main(["run", str(job), "--quiet"]) == 0  # whatever an earlier test changed is recomputed (and timed) here
    ran = _log_times(root / "out/run.mcap")
    assert main(["run", str(job), "--quiet"]) == 0
    again = _log_times(root / "out/run.mcap")
    assert len(again) == len(ran) > 50
    assert again == ran
    assert main(["inspect", str(root / "out/run.mcap")]) == 0
    span = float(next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("time")).split("(")[1].split()[0])
    assert span == pytest.approx((max(t for _, t in ran) - min(t for _, t in ran)) / 1e9, abs=1e-3)


def test_changed_setting_reruns_from_that_stage(case, tmp_path):
    root, _ = case
    job = write_job(root, "job_alpha.yaml", assignment={"alphas": [0.1, 0.5, 1.0]})
    assert main(["run", str(job), "--quiet"]) == 0
    stages = json.loads((root / "out/manifest.json").read_text())["stages"]
    log = [json.loads(line) for line in (root / "out/run.log").read_text().splitlines()]
    last = log[[i for i, e in enumerate(log) if e.get("event") == "skip" and e["stage"] == "infer"][-1] :]
    skipped = {e["stage"] for e in last if e.get("event") == "skip"}
    started = {e["stage"] for e in last if e.get("event") == "start"}
    assert {"infer", "cost", "plan", "sample"} <= skipped and {"assign", "evaluate", "report"} <= started
    assert len(json.loads((root / "out/assignment.json").read_text())["alphas"]) == 3
    assert stages["assign"]["alphas"] == [0.1, 0.5, 1.0]


def test_geojson_is_rfc7946_with_paths_where_planned(case):
    root, _ = case
    fc = json.loads((root / "out/paths.geojson").read_text())
    check_geojson(fc)
    cands = json.loads((root / "out/plan/candidates.json").read_text())["candidates"]
    lines = [f for f in fc["features"] if f["geometry"]["type"] == "LineString"]
    assert len(lines) == len(cands) > 0
    # The first vertex of each route is its vehicle's start, in WGS84 (UTM 33N, near 42°N 15°E).
    lon, lat = lines[0]["geometry"]["coordinates"][0]
    assert 14 < lon < 16 and 41 < lat < 43
    props = lines[0]["properties"]
    assert {"vehicle", "demand", "lambdas", "p_blocked", "efficiency_mean", "efficiency_cvar_a0_1", "assigned_alphas"} <= set(props)


def test_assignment_recomputes_from_saved_samples(case):
    from riskflow.assignment import exact_cvar

    root, _ = case
    a = json.loads((root / "out/assignment.json").read_text())
    cands = json.loads((root / "out/plan/candidates.json").read_text())["candidates"]
    with np.load(root / "out/plan/samples.npz") as z:
        E = z["efficiency"]
    ids = {c["id"]: i for i, c in enumerate(cands)}
    demands = ["d1", "d2"]
    for r in a["alphas"]:
        best = np.zeros((len(demands), E.shape[1]))
        for s in r["assignment"]:
            j = demands.index(s["demand"])
            best[j] = np.maximum(best[j], E[ids[s["path"]]])
        f = best.sum(0)
        assert np.allclose(f, r["f_samples"])
        assert np.isclose(exact_cvar(f, r["alpha"]), r["cvar"])
        assert len({s["vehicle"] for s in r["assignment"]}) == len(r["assignment"]) == 3


def test_mcap_reads_back_with_every_stage(case):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    root, _ = case
    with open(root / "out/run.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 0
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        expected = {
            "/log": "foxglove.Log", "/stages": "riskflow.StageEvent", "/input/mosaic": "foxglove.CompressedImage",
            "/maps/label": "foxglove.Grid", "/maps/variance": "foxglove.Grid", "/maps/entropy": "foxglove.Grid",
            "/maps/cost_lambda_50": "foxglove.Grid", "/plan/scene": "foxglove.SceneUpdate", "/plan/geojson": "foxglove.GeoJSON",
            "/sample/path_efficiency": "riskflow.PathEfficiency", "/assign/assignment": "riskflow.Assignment",
            "/evaluate/report": "riskflow.Evaluation",
        }
        for topic, schema in expected.items():
            assert topics.get(topic) == schema, topic
        decoded = {}
        factory = DecoderFactory()
        for schema, channel, message in reader.iter_messages():
            if channel.topic not in decoded:
                if channel.message_encoding == "protobuf":
                    decoded[channel.topic] = factory.decoder_for("protobuf", schema)(message.data)
                else:
                    decoded[channel.topic] = json.loads(message.data)
            assert message.log_time > 1_700_000_000 * 10**9
        assert set(decoded) == set(topics)
        grid = decoded["/maps/label"]
        assert [f.name for f in grid.fields] == ["red", "green", "blue", "alpha"]
        assert grid.column_count == 128 and abs(grid.cell_size.x - 1.0) < 1e-9
        attachments = {a.name for a in reader.iter_attachments()}
        assert {"job.yaml", "job.resolved.json", "manifest.json"} <= attachments
    # stage start/end for every stage that ran
    stages = [json.loads(m.data) for _, c, m in make_reader(open(root / "out/run.mcap", "rb")).iter_messages(topics=["/stages"])]
    assert {s["stage"] for s in stages if s["event"] == "end"} >= {"report"}


def test_inspect_prints_table(case, capsys):
    root, _ = case
    assert main(["inspect", str(root / "out/run.mcap")]) == 0
    out = capsys.readouterr().out
    assert "/maps/label" in out and "foxglove.Grid" in out


def test_report_regenerates_from_run_folder(case):
    root, _ = case
    (root / "out/summary.md").unlink()
    (root / "out/figures/paths.png").unlink()
    assert main(["report", str(root / "out")]) == 0
    assert (root / "out/summary.md").exists() and (root / "out/figures/paths.png").exists()


@pytest.mark.parametrize("scheduler", ["synchronous", "processes"])
def test_schedulers_give_identical_rasters(case, scheduler):
    root, _ = case
    job = write_job(root, f"job_{scheduler}.yaml", scheduler=scheduler, output=f"out_{scheduler}")
    assert main(["infer", str(job), "--quiet"]) == 0
    for name in RASTERS:
        assert_same_raster(root / "out" / name, root / f"out_{scheduler}" / name)


def test_bad_job_fails_before_work(case, tmp_path):
    root, _ = case
    for override, words in [
        ({"model": {"checkpoint": "missing.pt"}}, "missing.pt"),
        ({"assignment": {"alphas": [2]}}, "assignment.alphas.0"),
        ({"points": {"frame": "pixel", "vehicles": {"v1": [10, 10]}, "demands": {"d1": [10, 999]}}}, "demand 'd1'"),
    ]:
        job = write_job(root, "bad.yaml", output=str(tmp_path / "bad"), **override)
        r = subprocess.run([sys.executable, "-m", "workflow.cli", "run", str(job)], capture_output=True, text=True)
        assert r.returncode == 2, r.stderr
        assert words in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not (tmp_path / "bad").exists() or not any((tmp_path / "bad").iterdir())


def test_plan_runs_from_existing_inference_rasters(case):
    root, _ = case
    job = write_job(root, "job_plan.yaml", output="out_plan")
    assert main(["plan", str(job), "--quiet"]) == 2  # no inference rasters yet: a clear error, no work
    assert main(["infer", str(job), "--quiet"]) == 0
    assert main(["plan", str(job), "--quiet"]) == 0
    out = root / "out_plan"
    for name in ("plan/candidates.json", "plan/samples.npz", "assignment.json", "assignment.csv", "plan.mcap"):
        assert (out / name).exists(), name
    # the same rasters and settings as the full run give the same candidate paths
    assert json.loads((out / "plan/candidates.json").read_text()) == json.loads((root / "out/plan/candidates.json").read_text())


def test_every_raster_is_a_valid_cog(case):
    """rio-cogeo's validator (strict: warnings fail too) over every GeoTIFF of the run folder, the preview included."""
    from rio_cogeo.cogeo import cog_validate

    root, _ = case
    tifs = sorted((root / "out").rglob("*.tif"))
    assert {"mosaic_preview.tif", "label.tif", "cost_lambda_0.tif"} <= {p.name for p in tifs}
    for path in tifs:
        valid, errors, warnings = cog_validate(str(path), strict=True)
        assert valid, (path.name, errors, warnings)


def test_cost_maps_declare_impassable_as_nodata_and_have_finite_statistics(case):
    root, _ = case
    for path in (root / "out/cost").glob("*.tif"):
        with rasterio.open(path) as ds:
            assert np.isnan(ds.nodata) and "nodata" in ds.tags()["riskflow_impassable"]
            a = ds.read(1, masked=True)
            assert not np.isinf(a.data).any() and a.mask.sum() == np.isnan(a.data).sum()  # walls are NaN
            (stats,) = ds.stats(approx=False)
            assert np.isfinite([stats.min, stats.max, stats.mean, stats.std]).all(), stats
            assert stats.mean == pytest.approx(float(a.mean()), rel=1e-5)


def test_label_raster_has_category_names_and_a_qgis_style(case):
    import xml.etree.ElementTree as ET

    from helpers import TEST_CLASSES

    root, _ = case
    names = [c["name"] for c in TEST_CLASSES]
    pam = ET.parse(root / "out/label.tif.aux.xml").getroot()
    assert [c.text for c in pam.iter("Category")] == names
    qml = ET.parse(root / "out/label.qml").getroot()
    entries = qml.find("pipe/rasterrenderer/colorPalette")
    assert [e.get("label").split(" (")[0] for e in entries] == names and entries[0].get("color") == TEST_CLASSES[0]["color"]
    gdalinfo = shutil.which("gdalinfo")
    if gdalinfo:  # GDAL itself reads the names (where its command-line tools are installed)
        info = json.loads(subprocess.run([gdalinfo, "-json", str(root / "out/label.tif")], capture_output=True, check=True).stdout)
        assert info["bands"][0]["categories"] == names


def test_routes_geopackage_has_typed_route_and_point_layers(case):
    import pyogrio

    root, _ = case
    gpkg = root / "out/routes.gpkg"
    assert [name for name, _ in pyogrio.list_layers(gpkg)] == ["routes", "points", "layer_styles"]  # the styles: an attribute table
    cands = json.loads((root / "out/plan/candidates.json").read_text())["candidates"]
    info = pyogrio.read_info(gpkg, layer="routes")
    types = dict(zip(info["fields"], info["dtypes"]))
    assert info["features"] == len(cands) and info["geometry_type"] == "LineString"
    assert types["vehicle"] == "object" and types["lambda"] == "float64" and types["p_blocked"] == "float64"
    assert types["assigned"] == "bool" and types["assigned_a0_1"] == "bool" and types["efficiency_cvar_a0_1"] == "float64"
    with rasterio.open(root / "scene/image.tif") as src:
        assert rasterio.crs.CRS.from_user_input(info["crs"]) == src.crs
    _, _, geoms, fields = pyogrio.raw.read(gpkg, layer="routes")
    assigned = fields[info["fields"].tolist().index("assigned")]
    assert assigned.any()
    pts = pyogrio.read_info(gpkg, layer="points")
    assert pts["features"] == 5 and pts["geometry_type"] == "Point" and "kind" in pts["fields"]


def test_geojson_attributes_are_flat_and_routes_simplified(case):
    root, _ = case
    fc = json.loads((root / "out/paths.geojson").read_text())
    cands = {c["id"]: c for c in json.loads((root / "out/plan/candidates.json").read_text())["candidates"]}
    for f in fc["features"]:
        assert all(v is None or isinstance(v, (str, int, float, bool)) for v in f["properties"].values()), f["properties"]
    lines = [f for f in fc["features"] if f["geometry"]["type"] == "LineString"]
    assert sum(len(f["geometry"]["coordinates"]) for f in lines) < 0.5 * sum(len(cands[f["id"]]["rows"]) for f in lines)
    assert {f["properties"]["colour"] for f in lines if f["properties"]["assigned"]} and fc["riskflow"]["simplify_m"] == 0.5


def test_foxglove_layout_matches_the_layout_format_and_the_record(case):
    """run.layout.json has the shape of a layout Foxglove exports (and so imports): configById, globalVariables,
    userNodes, playbackConfig and a tree of row/column splits whose leaves are "<panel type>!<name>" ids of
    Foxglove's built-in panels; and every topic it names is in run.mcap with the schema its panel draws."""
    from mcap.reader import make_reader

    from riskflow.recording import PANEL_TYPES, leaves

    root, _ = case
    lay = json.loads((root / "out/run.layout.json").read_text())
    assert set(lay) >= {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    assert isinstance(lay["playbackConfig"]["speed"], (int, float)) and lay["playbackConfig"]["messageOrder"] == "receiveTime"

    def check(node):
        if isinstance(node, str):
            return
        assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
        check(node["first"]), check(node["second"])

    check(lay["layout"])
    ids = leaves(lay["layout"])
    assert sorted(ids) == sorted(lay["configById"]) and all(i.split("!")[0] in PANEL_TYPES for i in ids)
    assert "map!routes" in ids  # a real grid: the Map panel shows the GeoJSON routes
    with open(root / "out/run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schema = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        first = {}
        for _, channel, message in reader.iter_messages(topics=["/sample/path_efficiency", "/assign/assignment"]):
            first.setdefault(channel.topic, json.loads(message.data))
    cfg = lay["configById"]
    three = cfg["3D!riskflow"]["topics"]
    assert three["/maps/label"]["colorMode"] == "rgba-fields" and three["/maps/variance"]["colorField"] == "variance"
    assert {schema[t] for t in three} == {"foxglove.Grid", "foxglove.SceneUpdate"}
    assert schema[cfg["Image!mosaic"]["imageMode"]["imageTopic"]] == "foxglove.CompressedImage"
    assert schema[cfg["RosOut!log"]["topicToRender"]] == "foxglove.Log"
    topic, field = cfg["Plot!efficiency"]["paths"][0]["value"].removesuffix("[:]").split(".")
    assert isinstance(first[topic][field], list)
    topic, field = cfg["Table!assignment"]["topicPath"].split(".")
    assert first[topic][field] and "vehicle" in first[topic][field][0]


def test_map_html_renders_offline_in_headless_chromium(case):
    """map.html in a real browser (Debian's chromium, headless, no network needed): no console message at all,
    no error caught by the page, the route layers per λ and per α present; a screenshot is kept for people."""
    root, _ = case
    page = root / "out/map.html"
    text = page.read_text()
    assert "<script src=" not in text and "<link rel=\"stylesheet\"" not in text  # everything inlined
    status = open_in_chromium(page, SCREENSHOTS / "map.png")
    assert {"mosaic", "predicted labels", "perception variance", "candidates, λ = 0", "candidates, λ = 50",
            "assigned at α = 0.1", "assigned at α = 1", "vehicles and demands"} <= set(status["layers"])  # fmt: skip
