"""One factory per row of docs/bad-inputs.md, registered under the row's case id: each writes the bad input
through a `Case` and returns the job file to run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import rasterio
import torch
from bad_input_case import (
    JOB,
    POINTS,
    SIZE,
    Case,
    impassable_classes,
    rare_class,
    walled_truth,
)
from helpers import novelty_meta
from rasterio.transform import Affine

from riskflow.perception import BayesianSegNet, EfficientUNet, save_checkpoint
from riskflow.synth import SYNTH_CLASSES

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
    cls, (r, col) = walled_truth(c)
    return c.job(classes=impassable_classes(cls), points={**POINTS, "demands": {"d1": [120, 120], "d2": [r, col]}})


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
def fallback_penalty_below_dearest_class(c: Case):
    return c.job(planning={"fallback_penalty": 0.5})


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
    cls, (r, col) = rare_class(c.predicted)
    return c.job(input={"labels": None}, classes=impassable_classes(cls),
                 points={**POINTS, "snap_radius_m": 0, "demands": {"d1": [120, 120], "d2": [r, col]}})


def novelty_checkpoint(c: Case, **change) -> Path:
    """A checkpoint with novelty statistics (identity Gaussians), `change` replacing some of their values."""
    model = BayesianSegNet(len(SYNTH_CLASSES), width=8, depth=2)
    meta = {"classes": [{"name": s.name, "color": [0, 0, 0]} for s in SYNTH_CLASSES],
            "novelty": {**novelty_meta(len(SYNTH_CLASSES), 8), **change}}  # fmt: skip
    path = c.paths["model"] = c.root / "model.pt"
    save_checkpoint(path, model, meta)
    return c.job()


@bad
def checkpoint_novelty_nan(c: Case):
    return novelty_checkpoint(c, means=np.where(np.arange(8) == 5, np.nan, np.zeros((len(SYNTH_CLASSES), 8))).tolist())


@bad
def checkpoint_novelty_threshold_zero(c: Case):
    return novelty_checkpoint(c, threshold=0.0)


@bad
def novelty_threshold_zero(c: Case):
    return c.job(report={"novelty_threshold": 0})
