"""Every row of docs/bad-inputs.md through the real CLI: exit 2, the row's one line on stderr, no output.

The table is the specification: each row's case id names a factory here that
writes the bad input (real rasters, checkpoints and YAML in tmp_path), and the
row's message, with {job}, {mosaic}, {labels}, {model} for the files and … for
any text, must be the whole stderr line after `riskflow run: error: `. Rows
under "Found after inference" fail in the plan stage: inference outputs exist,
plan outputs do not. Inputs that are accepted under a rule (RGBA, 16-bit and
float imagery, geographic CRS, snapping) are tested at the end.
"""

from __future__ import annotations

import copy
import json
import re
import time
from pathlib import Path

import numpy as np
import pytest
import rasterio
import torch
import yaml
from helpers import TEST_CLASSES, make_model, make_scene, read_all
from rasterio.transform import Affine

from riskflow.checkpoint import save_checkpoint
from riskflow.efficient_unet import EfficientUNet
from riskflow.model import BayesianSegNet
from riskflow.synth import SYNTH_CLASSES
from workflow.cli import main

TABLE = Path(__file__).resolve().parents[1] / "docs" / "bad-inputs.md"
SIZE = 128
POINTS = {"frame": "pixel", "vehicles": {"v1": [5, 5], "v2": [5, 120], "v3": [120, 5]},
          "demands": {"d1": [120, 120], "d2": [64, 64]}}
JOB = {
    "name": "bad", "seed": 0,
    "model": {"precision": "fp32"},
    "inference": {"tile": 64, "halo": 16, "samples": 2, "chunk": 2},
    "classes": TEST_CLASSES,
    "points": POINTS,
    "planning": {"lambdas": [0]},
    "assignment": {"alphas": [0.5]},
    "scheduler": "synchronous",
    "output": "out",
    "record": {"mcap": False},
}


def read_table() -> list[tuple[str, str, bool]]:
    """(case id, expected message, found after inference) for every row of docs/bad-inputs.md."""
    rows, after = [], False
    for line in TABLE.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            after = line.startswith("## Found after inference")
        m = re.fullmatch(r"\| `([a-z0-9-]+)` \| .+ \| (`+) ?(.+?) ?\2 \|", line.strip())
        if m:
            rows.append((m[1], m[3], after))
    return rows


ROWS = read_table()


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A real 128² scene (RGB mosaic and ground truth, UTM 33N, 0.5 m) and an untrained model."""
    root = tmp_path_factory.mktemp("bad")
    make_scene(root / "scene", size=SIZE)
    make_model(root / "model.pt")
    return root


class Case:
    """One bad input being built in its own folder: files, then the job that names them."""

    def __init__(self, root: Path, base: Path, predicted: np.ndarray | None = None):
        self.root, self.base, self.predicted = root, base, predicted
        self.paths = {"mosaic": base / "scene/image.tif", "labels": base / "scene/labels.tif", "model": base / "model.pt"}
        with rasterio.open(self.paths["mosaic"]) as ds:
            self.rgb, self.profile = ds.read(), ds.profile

    def raster(self, name: str, data: np.ndarray, **profile) -> Path:
        """Write a GeoTIFF like the scene's mosaic, with `profile` changes (crs=None drops georeferencing)."""
        p = {**self.profile, "count": data.shape[0], "dtype": data.dtype.name, **profile}
        if p.get("crs") is None:
            p.pop("crs", None)
            p.pop("transform", None)
        path = self.root / name
        with rasterio.open(path, "w", **p) as ds:
            ds.write(data)
        return path

    def job(self, text: str | bytes | None = None, **override) -> Path:
        """Write job.yaml: the base job with `override` per section (a dict merges, None removes), or raw text."""
        path = self.root / "job.yaml"
        self.paths["job"] = path
        if text is not None:
            path.write_bytes(text.encode() if isinstance(text, str) else text)
            return path
        job = copy.deepcopy(JOB)
        job["input"] = {"mosaic": str(self.paths["mosaic"]), "labels": str(self.paths["labels"])}
        job["model"]["checkpoint"] = str(self.paths["model"])
        for key, value in override.items():
            if value is None:
                job.pop(key)
            elif isinstance(value, dict) and isinstance(job.get(key), dict):
                job[key] = {**job[key], **value}
            else:
                job[key] = value
        job["input"] = {k: v for k, v in job["input"].items() if v is not None}
        path.write_text(yaml.safe_dump(job, sort_keys=False))
        return path

    def mosaic(self, data: np.ndarray, **profile) -> Path:
        self.paths["mosaic"] = self.raster("mosaic.tif", data, **profile)
        return self.job()

    def labels(self, data: np.ndarray, **profile) -> Path:
        self.paths["labels"] = self.raster("labels.tif", data, **profile)
        return self.job()

    def model_file(self, payload=None, *, model: BayesianSegNet | None = None, classes=None) -> Path:
        """A checkpoint: a raw torch.save'd payload, or a riskflow checkpoint of `model` for `classes`."""
        path = self.paths["model"] = self.root / "model.pt"
        if payload is not None:
            torch.save(payload, path)
        else:
            names = classes or [c.name for c in SYNTH_CLASSES]
            save_checkpoint(path, model, {"classes": [{"name": n, "color": [0, 0, 0]} for n in names]})
        return self.job()

    def points(self, vehicles=None, demands=None, **more) -> Path:
        given = {"vehicles": vehicles, "demands": demands}
        return self.job(points={**POINTS, **{k: v for k, v in given.items() if v is not None}, **more})


def _walled_truth(case: Case) -> tuple[int, tuple[int, int]]:
    """A ground-truth class no base point lies on, and a pixel of it over 8 px (4 m) from any other class."""
    from scipy.ndimage import binary_erosion

    with rasterio.open(case.paths["labels"]) as ds:
        t = ds.read(1)
    taken = {int(t[r, c]) for pts in (POINTS["vehicles"], POINTS["demands"]) for r, c in pts.values()}
    for cls in np.unique(t):
        inner = binary_erosion(t == cls, iterations=8)
        if cls not in taken and inner.any():
            r, c = np.argwhere(inner)[0]
            return int(cls), (int(r), int(c))
    raise AssertionError("the scene has no wide patch of a class free of base points")


def _rare_class(predicted: np.ndarray) -> tuple[int, tuple[int, int]]:
    """The least frequent predicted class that no base point lies on, and one of its pixels next to another class."""
    taken = {int(predicted[r, c]) for pts in (POINTS["vehicles"], POINTS["demands"]) for r, c in pts.values()}
    counts = np.bincount(predicted.ravel(), minlength=256)[:255]
    cls = min((k for k in np.flatnonzero(counts) if k not in taken), key=lambda k: counts[k])
    edge = (predicted == cls) & (np.roll(predicted, 1, axis=1) != cls)
    r, c = np.argwhere(edge[1:-1, 1:-1])[0] + 1
    return int(cls), (int(r), int(c))


def _impassable_classes(cls: int) -> list[dict]:
    return [{**c, "cost": "inf"} if i == cls else c for i, c in enumerate(TEST_CLASSES)]


# --- the bad inputs, one factory per table row ------------------------------------------------------

FACTORIES = {}


def bad(factory):
    """Register a factory under its table case id (underscores → dashes)."""
    FACTORIES[factory.__name__.replace("_", "-")] = factory
    return factory


@bad
def mosaic_missing(c: Case):
    c.paths["mosaic"] = c.root / "missing.tif"
    return c.job()


@bad
def mosaic_truncated(c: Case):
    path = c.raster("mosaic.tif", c.rgb)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    c.paths["mosaic"] = path
    return c.job()


@bad
def mosaic_damaged(c: Case):
    path = c.raster("mosaic.tif", c.rgb)
    data = bytearray(path.read_bytes())
    data[:16] = bytes(16)
    path.write_bytes(bytes(data))
    c.paths["mosaic"] = path
    return c.job()


@bad
def mosaic_text(c: Case):
    c.paths["mosaic"] = c.root / "mosaic.tif"
    c.paths["mosaic"].write_text("this is not a raster\n")
    return c.job()


@bad
def mosaic_empty(c: Case):
    c.paths["mosaic"] = c.root / "mosaic.tif"
    c.paths["mosaic"].touch()
    return c.job()


@bad
def mosaic_no_crs(c: Case):
    return c.mosaic(c.rgb, crs=None)


@bad
def mosaic_rotated(c: Case):
    t = c.profile["transform"]
    return c.mosaic(c.rgb, transform=Affine(t.a, 0.1, t.c, 0.1, t.e, t.f))


@bad
def mosaic_geographic(c: Case):
    return c.mosaic(c.rgb, crs="EPSG:4326", transform=Affine(5e-6, 0, 15.0, 0, -5e-6, 42.0))


@bad
def mosaic_local_crs(c: Case):
    return c.mosaic(c.rgb, crs='LOCAL_CS["site grid",UNIT["metre",1]]')


@bad
def mosaic_one_band(c: Case):
    return c.mosaic(c.rgb[:1])


@bad
def mosaic_band4_not_alpha(c: Case):
    return c.mosaic(np.concatenate([c.rgb, c.rgb[:1]]), photometric="RGB")


@bad
def mosaic_16bit(c: Case):
    return c.mosaic(c.rgb.astype(np.uint16) * 16)


@bad
def mosaic_float(c: Case):
    return c.mosaic(c.rgb.astype(np.float32) / 255, predictor=1)


@bad
def mosaic_all_nodata(c: Case):
    return c.mosaic(np.concatenate([c.rgb, np.zeros_like(c.rgb[:1])]))


@bad
def scale_reversed(c: Case):
    return c.job(input={"scale": {"min": 100, "max": 10}})


@bad
def truth_other_grid(c: Case):
    with rasterio.open(c.paths["labels"]) as ds:
        t = ds.read()
    return c.labels(t, transform=c.profile["transform"] @ Affine.translation(3, 0))


@bad
def truth_other_values(c: Case):
    with rasterio.open(c.paths["labels"]) as ds:
        t = ds.read()
    t[0, 101, 37] = 77  # one pixel: a decimated read could miss it
    return c.labels(t)


@bad
def truth_fractional(c: Case):
    with rasterio.open(c.paths["labels"]) as ds:
        t = ds.read().astype(np.float32)
    t[0, 2, 3] = 3.5
    return c.labels(t, predictor=1)


@bad
def mosaic_all_nan(c: Case):
    return c.mosaic(np.full(c.rgb.shape, np.nan, np.float32), predictor=1)


@bad
def point_outside(c: Case):
    return c.points(demands={"d1": [120, 120], "d2": [64, 300]})


@bad
def point_on_nodata(c: Case):
    alpha = np.full((1, SIZE, SIZE), 255, np.uint8)
    alpha[0, 60:70, 60:70] = 0
    return c.mosaic(np.concatenate([c.rgb, alpha]))


@bad
def point_on_impassable_truth(c: Case):
    cls, (r, col) = _walled_truth(c)
    return c.job(classes=_impassable_classes(cls), points={**POINTS, "demands": {"d1": [120, 120], "d2": [r, col]}})


@bad
def vehicles_same_start(c: Case):
    return c.points(vehicles={"v1": [5, 5], "v2": [5.4, 5.6], "v3": [120, 5]})


@bad
def demand_on_start(c: Case):
    return c.points(demands={"d1": [120, 120], "d2": [5, 120]})


@bad
def demands_same_pixel(c: Case):
    return c.points(demands={"d1": [120, 120], "d2": [120, 120]})


@bad
def more_demands_than_vehicles(c: Case):
    return c.points(vehicles={"v1": [5, 5]}, demands={"d1": [120, 120], "d2": [64, 64]})


@bad
def no_vehicles(c: Case):
    return c.points(vehicles={})


@bad
def no_points(c: Case):
    return c.job(points=None)


@bad
def point_name_path(c: Case):
    return c.points(demands={"d1": [120, 120], "../../escape": [64, 64]})


@bad
def lonlat_nominal(c: Case):
    return c.job(input={"nominal_grid": {"pixel_size": 0.5}}, points={**POINTS, "frame": "lonlat"})


@bad
def alpha_nan(c: Case):
    return c.job(assignment={"alphas": [float("nan")]})


@bad
def delta_over_gamma(c: Case):
    return c.job(assignment={"alphas": [0.5], "delta": 0.5, "gamma": 0.2})


@bad
def tau_grid_too_fine(c: Case):
    return c.job(assignment={"alphas": [0.5], "delta": 1e-6, "gamma": 10})


@bad
def tile_string(c: Case):
    return c.job(inference={**JOB["inference"], "tile": "64"})


@bad
def halo_too_big(c: Case):
    return c.job(inference={**JOB["inference"], "halo": 2048})


@bad
def samples_bool(c: Case):
    return c.job(inference={**JOB["inference"], "samples": True})


@bad
def adapt_unknown(c: Case):
    return c.job(inference={**JOB["inference"], "adapt": "adabn"})


@bad
def lambda_nan(c: Case):
    return c.job(planning={"lambdas": [0, float("nan")]})


@bad
def snap_radius_inf(c: Case):
    return c.points(snap_radius_m=float("inf"))


@bad
def checkpoint_missing(c: Case):
    c.paths["model"] = c.root / "missing.pt"
    return c.job()


@bad
def checkpoint_truncated(c: Case):
    data = (c.base / "model.pt").read_bytes()
    c.paths["model"] = c.root / "model.pt"
    c.paths["model"].write_bytes(data[: len(data) // 2])
    return c.job()


class _RunsCode:
    """Unpickling this creates a file: proof that loading ran code."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@bad
def checkpoint_runs_code(c: Case):
    return c.model_file({"format": "riskflow-checkpoint", "version": 1, "payload": _RunsCode(c.root / "code-ran")})


@bad
def checkpoint_plain_state_dict(c: Case):
    return c.model_file(BayesianSegNet(len(SYNTH_CLASSES), width=8, depth=2).state_dict())


@bad
def checkpoint_other_shapes(c: Case):
    payload = torch.load(c.base / "model.pt", weights_only=True)
    payload["arch"] = json.dumps({**json.loads(payload["arch"]), "width": 16})
    return c.model_file(payload)


@bad
def checkpoint_four_bands(c: Case):
    n = len(SYNTH_CLASSES)
    return c.model_file(model=BayesianSegNet(n, in_channels=4, width=8, depth=2, mean=[100] * 4, std=[50] * 4))


@bad
def checkpoint_other_classes(c: Case):
    names = [c.name for c in SYNTH_CLASSES]
    return c.model_file(model=BayesianSegNet(len(names), width=8, depth=2), classes=names[1:] + names[:1])


@bad
def output_holds_input(c: Case):
    (c.root / "inputs").mkdir()
    c.paths["mosaic"] = c.raster("inputs/mosaic.tif", c.rgb)
    return c.job(output=str(c.root / "inputs"))


@bad
def output_is_a_file(c: Case):
    (c.root / "taken").write_text("not a folder\n")
    return c.job(output=str(c.root / "taken"))


@bad
def checkpoint_nan_weights(c: Case):
    model = BayesianSegNet(len(SYNTH_CLASSES), width=8, depth=2)
    with torch.no_grad():
        next(model.parameters())[0, 0, 0, 0] = float("nan")
    return c.model_file(model=model)


@bad
def checkpoint_absurd_size(c: Case):
    """An architecture of width 100 000 whose weights are stored as stride-0 views: a small file, 360+ GB as tensors."""
    payload = torch.load(c.base / "model.pt", weights_only=True)
    arch = {**json.loads(payload["arch"]), "width": 100_000}
    with torch.device("meta"):
        net = BayesianSegNet(**{k: v for k, v in arch.items() if k != "name"})  # the checkpoint names its architecture
        shapes = {k: (v.shape, v.dtype) for k, v in net.state_dict().items()}
    payload["arch"] = json.dumps(arch)
    payload["state_dict"] = {k: torch.zeros(1, dtype=dt).reshape(()).expand(shape) for k, (shape, dt) in shapes.items()}
    return c.model_file(payload)


@bad
def device_cuda_without_gpu(c: Case):
    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA device")
    return c.job(model={"device": "cuda"})


@bad
def scheduler_unreachable(c: Case):
    return c.job(scheduler={"address": "tcp://127.0.0.1:9", "connect_timeout_s": 0.5})


@bad
def lambdas_too_many(c: Case):
    return c.job(planning={"lambdas": list(range(10_000))})


@bad
def passes_below_samples(c: Case):
    return c.job(sampling={"passes": 1})


@bad
def passes_fewer_than_samples(c: Case):
    return c.job(inference={**JOB["inference"], "samples": 4}, sampling={"passes": 3})


@bad
def passes_without_stochastic_method(c: Case):
    return c.job(inference={**JOB["inference"], "samples": 8, "uncertainty": "tta"}, sampling={"passes": 40})


@bad
def detour_m_not_positive(c: Case):
    return c.job(sampling={"blocking": "detour", "detour_m": 0})


@bad
def penalty_below_dearest_class(c: Case):
    return c.job(cost={"mode": "expected", "impassable_penalty": 0.5})


@bad
def coordinate_huge(c: Case):
    return c.points(frame="crs", demands={"d1": [500060.0, 4649940.0], "d2": [1e300, 4649970.0]})


@bad
def checkpoint_unet_other_classes(c: Case):
    names = ["land", "water", "building", "vegetation", "road"]
    return c.model_file(model=EfficientUNet(len(names), decoder=(8, 8, 8, 8)), classes=names)


@bad
def checkpoint_unet_encoder_keys(c: Case):
    c.model_file(model=EfficientUNet(len(SYNTH_CLASSES), decoder=(8, 8, 8, 8)))
    payload = torch.load(c.paths["model"], weights_only=True)
    sd = payload["state_dict"]
    sd["encoder.blocks.3.dw.weight"] = sd.pop("encoder.blocks.3.depthwise.conv.weight")
    return c.model_file(payload)


@bad
def checkpoint_no_colour_statistics(c: Case):
    return c.job(inference={**JOB["inference"], "adapt": "colour"})



GOOD_YAML = "name: bad\nseed: 0\n"


@bad
def yaml_integer_huge(c: Case):
    return c.job(GOOD_YAML + "inference: {tile: " + "9" * 5000 + "}\n")


@bad
def yaml_nested_deep(c: Case):
    return c.job(GOOD_YAML + "input: " + "[" * 1000 + "]" * 1000 + "\n")


@bad
def yaml_complex_key(c: Case):
    return c.job(GOOD_YAML + "? [a, b]\n: 1\n")


@bad
def yaml_unknown_key(c: Case):
    return c.job(inference={**JOB["inference"], "tiles": 64})


@bad
def yaml_duplicate_key(c: Case):
    return c.job(GOOD_YAML + "seed: 1\n")


@bad
def yaml_tab(c: Case):
    return c.job(GOOD_YAML + "input:\n\tmosaic: a.tif\n")


@bad
def yaml_billion_laughs(c: Case):
    lines = ['l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 9)}]" for i in range(1, 10)]
    return c.job(GOOD_YAML + "\n".join(lines) + "\n")


@bad
def yaml_python_tag(c: Case):
    marker = c.root / "code-ran"
    return c.job(GOOD_YAML + f"input: !!python/object/apply:os.system [\"touch {marker}\"]\n")


@bad
def yaml_not_utf8(c: Case):
    return c.job(GOOD_YAML.encode() + b"name: caf\xe9\n")


@bad
def point_walled_in(c: Case):
    """No ground truth, no snap radius: d2 is on a predicted class made impassable; found by the plan stage."""
    cls, (r, col) = _rare_class(c.predicted)
    return c.job(input={"labels": None}, classes=_impassable_classes(cls),
                 points={**POINTS, "snap_radius_m": 0, "demands": {"d1": [120, 120], "d2": [r, col]}})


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
    code = main(["run", str(job), "--quiet"])
    err = capfd.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1, err
    prefix = "riskflow run: error: "
    assert lines[0].startswith(prefix), lines[0]
    assert _pattern(message, case.paths).fullmatch(lines[0][len(prefix):]), f"\n got: {lines[0][len(prefix):]}\nwant: {message}"
    run = tmp_path / "out"
    if after:
        assert (run / "label.tif").exists() and not (run / "plan/candidates.json").exists()
    else:
        assert not run.exists() or not any(run.iterdir()), sorted(run.rglob("*"))
    assert not (tmp_path / "code-ran").exists(), "loading the input ran code"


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
    cls, (r, col) = _rare_class(label)
    job = case.job(input={"labels": None}, output=str(tmp_path / "snap"), classes=_impassable_classes(cls),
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
