"""Every row of docs/bad-inputs.md through the real CLI: exit 2, the row's one line on stderr, no output.

The table is the specification: each row's case id names a factory here that
writes the bad input (real rasters, checkpoints and YAML in tmp_path), and the
row's message, with {job}, {mosaic}, {labels}, {model} for the files and … for
any text, must be the whole stderr line after `riskflow run: error: `. Rows
under "Found after inference" fail in the plan stage: inference outputs exist,
plan outputs do not; rows under "Found while reading" fail in the stage that reads the damaged block: no tile
and no raster of that stage is kept. Inputs that are accepted under a rule (RGBA, 16-bit and
float imagery, geographic CRS, snapping) are tested at the end.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import bad_input_edges  # noqa: F401  (registers the factories of the edge cases in FACTORIES)
from bad_input_case import POINTS, SIZE, Case, impassable_classes, rare_class
from bad_input_factories import FACTORIES as COMMON, checkpoint_runs_code, yaml_billion_laughs
from bad_input_sparse import FACTORIES as SPARSE
from helpers import REPO, read_all
from rasterio.transform import Affine

from workflow.cli import main

TABLE = REPO / "docs" / "bad-inputs.md"
FACTORIES = {**COMMON, **SPARSE}

AFTER, READING = "## Found after inference", "## Found while reading"


def read_table() -> list[tuple[str, str, str | None]]:
    """(case id, expected message, its section if found after work started) for every row of docs/bad-inputs.md."""
    rows, after = [], None
    for line in TABLE.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            after = next((s for s in (AFTER, READING) if line.startswith(s)), None)
        m = re.fullmatch(r"\| `([a-z0-9-]+)` \| .+ \| (`+) ?(.+?) ?\2 \|", line.strip())
        if m:
            rows.append((m[1], m[3], after))
    return rows


ROWS = read_table()


@pytest.fixture(scope="module")
def base(inputs):
    """A real 128² scene (RGB mosaic and ground truth, UTM 33N, 0.5 m) and an untrained model."""
    return inputs(SIZE, "bad")


def _pattern(message: str, paths: dict[str, Path]) -> re.Pattern:
    """The row's message as a regex: {name} → that file's path, … → anything."""
    parts = re.split(r"(\{[a-z]+\}|…)", message)
    out = []
    for p in parts:
        if p == "…":
            out.append(".*")
        elif re.fullmatch(r"\{[a-z]+\}", p):
            out.append(re.escape(str(paths[p[1:-1]])))
        else:
            out.append(re.escape(p))
    return re.compile("".join(out))


def test_table_and_factories_agree():
    ids = [r[0] for r in ROWS]
    assert len(ids) == len(set(ids)), "each case once"
    assert set(ids) == set(FACTORIES), f"rows without a test: {set(ids) - set(FACTORIES)}; tests without a row: {set(FACTORIES) - set(ids)}"


@pytest.mark.parametrize("case_id,message,after", ROWS, ids=[r[0] for r in ROWS])
def test_bad_input(case_id, message, after, base, rgb_run, tmp_path, capfd):
    case = Case(tmp_path, base, read_all(rgb_run / "label.tif")[0])
    job = FACTORIES[case_id](case)
    inputs = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file() and "out" not in p.relative_to(tmp_path).parts}
    code = main(["run", str(job), "--quiet"])
    err = capfd.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1, err
    prefix = "riskflow run: error: "
    assert lines[0].startswith(prefix), lines[0]
    assert _pattern(message, case.paths).fullmatch(lines[0][len(prefix):]), f"\n got: {lines[0][len(prefix):]}\nwant: {message}"
    run = tmp_path / "out"
    if after == AFTER:
        assert (run / "label.tif").exists() and not (run / "plan/candidates.json").exists()
    elif after == READING:
        assert not (run / "label.tif").exists() and not list(run.rglob("*.npz")), sorted(run.rglob("*"))
    else:
        assert not run.exists() or not any(run.iterdir()), sorted(run.rglob("*"))
    assert not (tmp_path / "code-ran").exists(), "loading the input ran code"
    assert all(p.read_bytes() == data for p, data in inputs.items()), "an input was changed"


def test_refused_pickle_really_runs_code(base, tmp_path):
    """The checkpoint the table refuses is live: an unsafe load would have run its code."""
    case = Case(tmp_path, base)
    checkpoint_runs_code(case)
    torch.load(case.paths["model"], weights_only=False)
    assert (tmp_path / "code-ran").exists()


def test_billion_laughs_is_refused_at_once(base, tmp_path):
    """The alias is refused while composing: nothing expands (9^10 strings would need gigabytes)."""
    case = Case(tmp_path, base)
    job = yaml_billion_laughs(case)
    t0 = time.perf_counter()
    assert main(["validate", str(job)]) == 2
    assert time.perf_counter() - t0 < 1.0


# --- inputs accepted under a rule -------------------------------------------------------------------

RASTERS = ["label.tif", "variance.tif", "samples.tif", "entropy.tif", "mutual_info.tif", "confidence.tif"]


def _infer(case: Case, out: str, **override) -> Path:
    job = case.job(output=str(case.root / out), record={"mcap": True, "preview_max_px": 64, "tile_previews": 0}, **override)
    assert main(["infer", str(job), "--quiet"]) == 0
    return case.root / out


def _mosaic_preview(run: Path) -> bytes:
    """The mosaic image the run recorded (what Foxglove shows)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(run / "infer.mcap", "rb") as f:
        for schema, _, message in make_reader(f).iter_messages(topics=["/input/mosaic"]):
            return DecoderFactory().decoder_for("protobuf", schema)(message.data).data
    raise AssertionError("no /input/mosaic message")


@pytest.fixture(scope="module")
def rgb_run(base, tmp_path_factory):
    """Inference on the plain 8-bit RGB mosaic: what scaled inputs must reproduce exactly."""
    case = Case(tmp_path_factory.mktemp("rgb"), base)
    return _infer(case, "rgb", input={"labels": None})


@pytest.mark.parametrize("dtype,scale", [("uint16", {"min": 0, "max": 65535}), ("float32", {"min": 0.0, "max": 1.0})])
def test_scaled_mosaic_equals_8bit(base, tmp_path, rgb_run, dtype, scale):
    """uint8 × 257 as uint16 (or / 255 as float) with the matching input.scale: the same model input, bit for bit."""
    case = Case(tmp_path, base)
    data = case.rgb.astype(np.uint16) * 257 if dtype == "uint16" else case.rgb.astype(np.float32) / 255
    case.paths["mosaic"] = case.raster("mosaic.tif", data, predictor=1)
    run = _infer(case, "scaled", input={"labels": None, "scale": scale})
    for name in RASTERS:
        assert np.array_equal(read_all(rgb_run / name), read_all(run / name), equal_nan=True), name
    assert _mosaic_preview(run) == _mosaic_preview(rgb_run), "the recorded mosaic is the scaled one"


def test_auto_scale_is_the_2nd_to_98th_percentile(base, tmp_path, capsys):
    case = Case(tmp_path, base)
    data = (case.rgb.astype(np.uint16) * 16 + 100)
    data[:, :10, :10] = 4095  # outliers that a min–max rule would let wash the image out
    case.paths["mosaic"] = case.raster("mosaic.tif", data)
    lo, hi = np.percentile(data, [2, 98])
    auto = _infer(case, "auto", input={"labels": None, "scale": "auto"})
    fixed = _infer(case, "fixed", input={"labels": None, "scale": {"min": float(lo), "max": float(hi)}})
    for name in RASTERS:
        assert np.array_equal(read_all(auto / name), read_all(fixed / name), equal_nan=True), name
    capsys.readouterr()
    assert main(["validate", str(case.job(input={"labels": None, "scale": "auto"}))]) == 0
    assert f"pixel values {lo:g}–{hi:g} scaled to 0–255" in capsys.readouterr().out


def test_rgba_alpha_is_the_nodata_mask(base, tmp_path):
    """Through inference: label and samples are 255, variance NaN exactly where alpha is 0."""
    case = Case(tmp_path, base)
    alpha = np.full((1, SIZE, SIZE), 255, np.uint8)
    alpha[0, 20:50, 30:90] = 0  # clear of every point: a point on nodata is refused
    alpha[0, 100:, 30:60] = 0
    case.paths["mosaic"] = case.raster("mosaic.tif", np.concatenate([case.rgb, alpha]))
    run = _infer(case, "rgba")
    hidden = alpha[0] == 0
    label, samples, variance = (read_all(run / n) for n in ("label.tif", "samples.tif", "variance.tif"))
    assert (label[0][hidden] == 255).all() and (label[0][~hidden] < 255).all()
    assert (samples[:, hidden] == 255).all() and (samples[:, ~hidden] < 255).all()
    assert np.isnan(variance[0][hidden]).all() and np.isfinite(variance[0][~hidden]).all()


def test_geographic_crs_with_square_ground_pixels_plans_in_metres(base, tmp_path, capsys):
    """A lon/lat mosaic whose pixels are square on the ground runs at its geodesic pixel size, planning in metres."""
    from pyproj import Geod

    case = Case(tmp_path, base)
    geod = Geod(ellps="WGS84")
    lon0, lat0 = 15.0, 42.0
    dx = geod.fwd(lon0, lat0, 90, 0.5)[0] - lon0  # 0.5 m east and north at the mosaic's corner
    dy = geod.fwd(lon0, lat0, 0, 0.5)[1] - lat0
    case.paths["mosaic"] = case.raster("mosaic.tif", case.rgb, crs="EPSG:4326", transform=Affine(dx, 0, lon0, 0, -dy, lat0))
    job = case.job(input={"labels": None}, output=str(tmp_path / "geo"))
    assert main(["validate", str(job)]) == 0
    size = float(re.search(r", ([0-9.]+) m/px, CRS EPSG:4326", capsys.readouterr().out)[1])
    assert size == pytest.approx(0.5, rel=1e-4)
    assert main(["run", str(job), "--quiet"]) == 0
    cands = json.loads((tmp_path / "geo/plan/candidates.json").read_text())["candidates"]
    assert cands
    for c in cands:
        px = np.hypot(np.diff(c["rows"]), np.diff(c["cols"])).sum()
        assert c["length_m"] == pytest.approx(size * px, rel=1e-5)  # size as printed, to 6 digits
    fc = json.loads((tmp_path / "geo/paths.geojson").read_text())
    lon, lat = np.array([f["geometry"]["coordinates"][0] for f in fc["features"] if f["geometry"]["type"] == "LineString"]).T
    assert (abs(lon - lon0) < 1e-3).all() and (abs(lat - lat0) < 1e-3).all()


def test_point_on_impassable_cell_is_snapped_and_reported(base, tmp_path, rgb_run):
    """After inference the plan stage moves a start off an impassable cell within points.snap_radius_m."""
    case = Case(tmp_path, base)
    label = read_all(rgb_run / "label.tif")[0]
    cls, (r, col) = rare_class(label)
    job = case.job(input={"labels": None}, output=str(tmp_path / "snap"), classes=impassable_classes(cls),
                   points={**POINTS, "vehicles": {**POINTS["vehicles"], "v1": [r, col]}})
    assert main(["run", str(job), "--quiet"]) == 0
    plan = json.loads((tmp_path / "snap/plan/candidates.json").read_text())
    assert list(plan["snapped"]) == ["v1"]
    moved = plan["snapped"]["v1"]
    assert moved["from"] == [r, col] and label[tuple(moved["to"])] != cls and 0 < moved["moved_m"] <= 2.0
    assert plan["points"]["vehicles"]["v1"] == moved["to"]
    assert any(c["vehicle"] == "v1" and [c["rows"][0], c["cols"][0]] == moved["to"] for c in plan["candidates"])


def test_gdal_virtual_paths_pass_unchanged_and_a_zipped_mosaic_runs_as_the_file(base, tmp_path, rgb_run, capfd):
    """/vsizip/ (relative to the job file, or absolute with GDAL's '//') reads the zipped mosaic: same rasters."""
    import zipfile

    from workflow.job import load_job

    case = Case(tmp_path, base)
    with zipfile.ZipFile(tmp_path / "mosaic.zip", "w") as z:
        z.write(case.paths["mosaic"], "scene/image.tif")
    remote = "/vsicurl/https://example.org/data//ortho.tif"
    assert load_job(case.job(input={"mosaic": remote, "labels": None})).input.mosaic == remote
    case.paths["mosaic"] = "/vsizip/mosaic.zip/scene/image.tif"  # relative to the job's folder
    job = case.job(input={"labels": None})
    assert load_job(job).input.mosaic == f"/vsizip//{tmp_path.relative_to('/')}/mosaic.zip/scene/image.tif"
    run = _infer(case, "zipped", input={"labels": None})
    for name in RASTERS:
        assert np.array_equal(read_all(rgb_run / name), read_all(run / name), equal_nan=True), name
    case.paths["mosaic"] = f"/vsizip/{tmp_path}/mosaic.zip/scene/missing.tif"
    assert main(["validate", str(case.job(input={"labels": None}))]) == 2
    err = capfd.readouterr().err
    assert err.startswith(f"riskflow validate: error: {case.paths['mosaic']}: not a readable raster (") and err.count("\n") == 1, err


def test_a_remote_virtual_input_is_fingerprinted_by_its_path_and_metadata(base):
    """A /vsimem/ file stands in for a remote one: hashed without reading its bytes, stable, and changed by its metadata."""
    from rasterio.io import MemoryFile

    from workflow.rundir import input_hash

    data = (base / "scene/image.tif").read_bytes()
    with MemoryFile(data) as a, MemoryFile(data) as b:
        assert input_hash(a.name) == input_hash(a.name) != input_hash(b.name)  # another path, another input
        before = input_hash(a.name)
        with a.open() as ds:
            profile = ds.profile
        with MemoryFile() as c:
            with c.open(**{**profile, "width": profile["width"] // 2}) as ds:
                ds.write(np.zeros((3, profile["height"], profile["width"] // 2), np.uint8))
            assert input_hash(c.name) != before


def test_tta_passes_count_ensemble_members(base, tmp_path, capfd):
    """TTA has 8 distinct passes per ensemble member (the README's promise): a two-member ensemble takes samples: 16
    and is refused at 17, naming inference.samples and the checkpoint."""
    from riskflow.perception import BayesianSegNet, ensemble_of, save_checkpoint
    from riskflow.synth import SYNTH_CLASSES

    case = Case(tmp_path, base)
    case.paths["model"] = tmp_path / "ensemble.pt"
    nets = [BayesianSegNet(len(SYNTH_CLASSES), width=8, depth=2) for _ in range(2)]
    save_checkpoint(case.paths["model"], ensemble_of(nets), {"classes": [{"name": k.name, "color": list(k.color)} for k in SYNTH_CLASSES]})
    capfd.readouterr()
    assert main(["validate", str(case.job(inference={"uncertainty": "tta", "samples": 16}))]) == 0, capfd.readouterr().err
    assert main(["validate", str(case.job(inference={"uncertainty": "tta", "samples": 17}))]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert err == [f"riskflow validate: error: {case.paths['job']}: inference.samples: 17, but tta has 16 distinct passes "
                   f"(the 8 flips/rotations × 2 ensemble members of {case.paths['model']})"], err


def test_footprint_windows_beyond_memory_are_refused(base, tmp_path):
    """A 200 km mosaic at 0.5 m and a 50 m vehicle: the footprint rule's margin, 31 517 cells, is within the mosaic,
    but its windows × 20 samples are terabytes: refused with the job, naming the key; 1 m is fine."""
    from affine import Affine

    from riskflow.raster import Grid
    from workflow.checks import check_sizes
    from workflow.job import JobError, load_job

    grid = Grid(400_000, 400_000, Affine(0.5, 0, 0, 0, -0.5, 0), None)
    case = Case(tmp_path, base)
    job = load_job(case.job(planning={"lambdas": [0], "vehicle_radius_m": 50}, inference={"samples": 20}))
    with pytest.raises(JobError, match=r"planning.vehicle_radius_m: 50 m makes the footprint rule read windows of 63,098² cells "
                                       r"× 20 samples around routes, about [\d,.]+ GiB, more than this machine's"):
        check_sizes(job, case.paths["job"], grid)
    check_sizes(load_job(case.job(planning={"lambdas": [0], "vehicle_radius_m": 1})), case.paths["job"], grid)
