"""Test-time adaptation (riskflow.perception.adaptation): AdaBN statistics, colour matching, the window grid."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from riskflow.perception import (
    EfficientUNet,
    adapt_batchnorm,
    apply_lut,
    channel_quantiles,
    colour_lut,
    grid_windows,
    mc_dropout,
    moments_lut,
    window_grid,
)

torch.set_num_threads(1)


def tiny() -> nn.Sequential:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(3, 4, 3, padding=1), nn.BatchNorm2d(4), nn.ReLU(), nn.Conv2d(4, 5, 1), nn.BatchNorm2d(5))
    for bn in (net[1], net[4]):
        bn.running_mean.uniform_(-1, 1)
        bn.running_var.uniform_(0.5, 2)
    return net.eval()


def windows(n: int = 6, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, 3, 8, 8)).astype(np.uint8)


def batch_normalised(h: np.ndarray) -> np.ndarray:
    return (h - h.mean((0, 2, 3), keepdims=True)) / np.sqrt(h.var((0, 2, 3), keepdims=True) + 1e-5)


def test_adapted_statistics_are_the_mean_and_variance_of_each_layers_inputs():
    net, w = tiny(), windows()
    x = torch.from_numpy(w.astype(np.float32))
    with torch.no_grad():
        h1 = net[0](x).double().numpy()  # the first batch norm's inputs
        h2 = net[3](torch.from_numpy(np.maximum(batch_normalised(h1), 0)).float()).double().numpy()
    m = adapt_batchnorm(net, w)
    for bn, h in ((m[1], h1), (m[4], h2)):
        np.testing.assert_allclose(bn.running_mean.numpy(), h.mean((0, 2, 3)), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(bn.running_var.numpy(), h.var((0, 2, 3)), rtol=1e-4)
    assert not m.training and not m[1].training
    with torch.no_grad():  # in eval mode the adapted network normalises as one batch of the windows did
        np.testing.assert_allclose(m(x).numpy(), batch_normalised(h2), atol=1e-3)
    assert not torch.equal(net[1].running_mean, m[1].running_mean)  # a copy: the model itself is untouched


def test_statistics_pool_over_batches_and_only_the_named_layers_change():
    net, w = tiny(), windows(7)
    x = torch.from_numpy(w.astype(np.float32))
    m = adapt_batchnorm(net, w, modules=["1"], batch=3)  # batches of 3, 3 and 1 windows
    with torch.no_grad():
        h1 = net[0](x).double().numpy()
    np.testing.assert_allclose(m[1].running_mean.numpy(), h1.mean((0, 2, 3)), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(m[1].running_var.numpy(), h1.var((0, 2, 3)), rtol=1e-4)
    assert torch.equal(m[4].running_mean, net[4].running_mean) and torch.equal(m[4].running_var, net[4].running_var)
    half = adapt_batchnorm(net, w, modules=["1"], weight=0.25)
    blend = 0.75 * net[1].running_mean.numpy() + 0.25 * h1.mean((0, 2, 3))
    np.testing.assert_allclose(half[1].running_mean.numpy(), blend, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="no submodule 'nope'"):
        adapt_batchnorm(net, w, modules=["nope"])


def test_adapting_a_unet_ignores_dropout_and_is_deterministic():
    torch.manual_seed(0)
    net = EfficientUNet(3, decoder=(16, 12, 8, 8), dropout=0.5).eval()
    image = np.random.default_rng(2).integers(0, 256, (3, 96, 128)).astype(np.uint8)
    w = grid_windows(image, size=64, count=4)
    a, b = adapt_batchnorm(net, w, ["encoder.stem", "decoder"]), adapt_batchnorm(net, w, ["encoder.stem", "decoder"])
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k
    assert not torch.equal(a.encoder.stem.bn.running_var, net.encoder.stem.bn.running_var)
    assert torch.equal(a.encoder.blocks[0].depthwise.bn.running_var, net.encoder.blocks[0].depthwise.bn.running_var)
    s1, s2 = (mc_dropout(m, image, 4, 7, method="tta", precision="fp32") for m in (a, b))
    assert np.array_equal(s1.label, s2.label) and np.array_equal(s1.variance, s2.variance)


def test_window_grid_is_fixed_spread_and_inside_the_image():
    corners = window_grid((1000, 700), 256, 16)
    assert corners == window_grid((1000, 700), 256, 16) and len(corners) == 16
    assert {r for r, _ in corners} == {0, 248, 496, 744} and max(c for _, c in corners) == 700 - 256
    assert window_grid((100, 300), 256, 16) == [(0, 0), (0, 15), (0, 29), (0, 44)]
    assert grid_windows(np.zeros((3, 100, 300), np.uint8)).shape == (16, 3, 96, 96)


def test_colour_matching_maps_a_shifted_image_back_to_the_reference_quantiles():
    rng = np.random.default_rng(3)
    reference = rng.normal([120, 110, 100], [40, 35, 30], (200_000, 3)).T.clip(0, 255).round().astype(np.uint8)
    ref_q = channel_quantiles(reference)
    shifted = (reference.astype(np.float64) * [[0.6], [0.7], [0.5]] + [[10], [25], [5]]).round().astype(np.uint8)
    matched = apply_lut(shifted, colour_lut(shifted, ref_q))
    inner = slice(8, -8)  # the quantiles in the tails rest on few pixels
    assert np.abs(channel_quantiles(matched)[:, inner] - ref_q[:, inner]).max() <= 2.0
    assert np.abs(channel_quantiles(shifted)[:, inner] - ref_q[:, inner]).max() > 20  # it was off before
    m = apply_lut(shifted, moments_lut(shifted, reference.mean(1), reference.std(1)))
    np.testing.assert_allclose(m.mean(1), reference.mean(1), atol=1.0)
    np.testing.assert_allclose(m.std(1), reference.std(1), rtol=0.03)
    part = moments_lut(shifted, reference.mean(1), reference.std(1), weight=0.2)
    full = moments_lut(shifted, reference.mean(1), reference.std(1)).astype(float)
    inside = (full > 0) & (full < 255)  # where the full map is not clipped
    assert np.abs(part - (0.8 * np.arange(256) + 0.2 * full))[inside].max() <= 1.0  # a fifth of the way


def test_apply_lut_maps_each_channel_through_its_own_table():
    lut = np.stack([np.arange(256), 255 - np.arange(256), np.full(256, 7)]).astype(np.uint8)
    image = np.array([[[0, 10]], [[0, 10]], [[0, 10]]], np.uint8)
    assert apply_lut(image, lut).tolist() == [[[0, 10]], [[255, 245]], [[7, 7]]]


def test_infer_with_colour_adaptation_is_inference_on_the_mapped_mosaic_whatever_the_tiling(tmp_path):
    """`inference.adapt: colour`: one table from the mosaic's window grid, applied to every tile's input: the
    rasters equal those of `adapt: none` on the mosaic mapped by that table, under two tilings."""
    import rasterio
    from helpers import make_scene, read_all, write_job

    from riskflow.perception import save_checkpoint
    from riskflow.synth import SYNTH_CLASSES
    from workflow.cli import main

    make_scene(tmp_path / "scene", size=320)
    torch.manual_seed(0)
    net = EfficientUNet(len(SYNTH_CLASSES), decoder=(16, 12, 8, 8), dropout=0.0).eval()
    reference = {"mean": [60.0, 140.0, 200.0], "std": [30.0, 40.0, 20.0]}
    classes = [{"name": c.name, "color": list(c.color)} for c in SYNTH_CLASSES]
    save_checkpoint(tmp_path / "model.pt", net, {"classes": classes, "input_colour": reference})
    with rasterio.open(tmp_path / "scene/image.tif") as ds:
        image, profile = ds.read(), ds.profile
    pixels = np.concatenate([image[:, r : r + 256, c : c + 256].reshape(3, -1) for r, c in window_grid((320, 320), 256)], 1)
    with rasterio.open(tmp_path / "scene/mapped.tif", "w", **profile) as ds:
        ds.write(apply_lut(image, moments_lut(pixels, reference["mean"], reference["std"], 0.5)))
    runs = {}
    for tile in (64, 128):
        for adapt, mosaic in (("colour", "scene/image.tif"), ("none", "scene/mapped.tif")):
            out = f"out_{tile}_{adapt}"
            inference = {"tile": tile, "halo": 32, "samples": 2, "chunk": 2, "adapt": adapt, "adapt_weight": 0.5}
            job = write_job(tmp_path, f"{out}.yaml", inference=inference, output=out, scheduler="synchronous",
                            input={"mosaic": mosaic, "labels": "scene/labels.tif"})  # fmt: skip
            assert main(["infer", str(job), "--quiet"]) == 0
            runs[tile, adapt] = {n: read_all(tmp_path / out / f"{n}.tif") for n in ("label", "confidence")}
    for tile in (64, 128):
        for n in ("label", "confidence"):
            assert np.array_equal(runs[tile, "colour"][n], runs[tile, "none"][n]), (tile, n)
    unmapped = mc_dropout(net, image, 1, seed=0, method="none", precision="fp32").confidence
    assert np.abs(runs[64, "colour"]["confidence"][0] - unmapped).max() > 1e-4  # the table changed what the model saw


def test_colour_table_uses_the_valid_pixels_of_the_window_grid(tmp_path):
    """The driver's table: mean/std of the grid windows' valid pixels only (nodata left out), then moments_lut."""
    import rasterio
    from rasterio.transform import from_origin

    from workflow.infer import colour_table

    rng = np.random.default_rng(4)
    image = rng.integers(1, 256, (3, 300, 280)).astype(np.uint8)
    image[:, :120, :] = 0  # nodata: the top rows
    with rasterio.open(tmp_path / "m.tif", "w", driver="GTiff", width=280, height=300, count=3, dtype="uint8", nodata=0,
                       crs="EPSG:32633", transform=from_origin(500000, 4650000, 0.5, 0.5)) as ds:  # fmt: skip
        ds.write(image)
    reference = {"mean": [100.0, 110.0, 120.0], "std": [50.0, 40.0, 30.0]}
    table = np.array(colour_table(str(tmp_path / "m.tif"), None, 300, 280, reference, 0.2), np.uint8)
    pixels = [image[:, r : r + 256, c : c + 256].reshape(3, -1) for r, c in window_grid((300, 280), 256)]
    pixels = np.concatenate(pixels, 1)
    expected = moments_lut(pixels[:, (pixels > 0).all(0)], reference["mean"], reference["std"], 0.2)
    assert np.array_equal(table, expected)
    assert not np.array_equal(table, moments_lut(pixels, reference["mean"], reference["std"], 0.2))


def test_the_infer_fingerprint_follows_the_adaptation_and_ignores_it_when_off(tmp_path):
    from helpers import make_model, make_scene, write_job

    from riskflow.perception import load_checkpoint, save_checkpoint
    from workflow.checks import check_job
    from workflow.job import load_job
    from workflow.pipeline import planned_stages, stage_fingerprints
    from workflow.progress import Progress
    from workflow.run import NullRecorder, Run
    from workflow.rundir import RunDir

    make_scene(tmp_path / "scene", size=64)
    model, meta = load_checkpoint(make_model(tmp_path / "model.pt"))
    save_checkpoint(tmp_path / "model.pt", model, {**meta, "input_colour": {"mean": [1.0] * 3, "std": [1.0] * 3}})

    def fingerprint(**inference) -> str:
        path = write_job(tmp_path, points={"vehicles": {"v1": [2, 2]}, "demands": {"d1": [60, 60]}},
                         inference={"tile": 64, "halo": 16, "samples": 4, "chunk": 2, **inference})  # fmt: skip
        job = load_job(path)
        rd = RunDir(tmp_path / "out")
        run = Run(job, path, rd, None, Progress(rd.file("run.log"), quiet=True), NullRecorder(), check_job(job, path, "run"))
        stage_fingerprints(run, planned_stages(job, "run"))
        return run.fps["infer"]

    off = fingerprint()
    assert fingerprint(adapt="none", adapt_weight=0.7) == off  # the weight of an adaptation that is off changes nothing
    on = fingerprint(adapt="colour")
    assert on != off and fingerprint(adapt="colour", adapt_weight=0.5) not in (on, off)
    reference = {"mean": [2.0] * 3, "std": [1.0] * 3}  # the job's reference, over the checkpoint's
    assert fingerprint(adapt="colour", adapt_reference=reference) not in (on, off)
    assert fingerprint(adapt_reference=reference) == off


def test_a_job_colour_reference_serves_a_checkpoint_without_one(tmp_path):
    """adapt: colour needs the training colours: from the checkpoint's meta, or inference.adapt_reference; neither is refused."""
    from helpers import make_model, make_scene, write_job

    from workflow.checks import check_job
    from workflow.job import JobError, load_job

    make_scene(tmp_path / "scene", size=64)
    make_model(tmp_path / "model.pt")  # its meta has no input_colour
    base = {"tile": 64, "halo": 16, "samples": 4, "chunk": 2, "adapt": "colour"}
    points = {"vehicles": {"v1": [2, 2]}, "demands": {"d1": [60, 60]}}
    path = write_job(tmp_path, "a.yaml", points=points, inference={**base, "adapt_reference": {"mean": [90.0] * 3, "std": [40.0] * 3}})
    job = load_job(path)
    check_job(job, path, "run")
    assert job.inference.colour_reference({}) == {"mean": [90.0] * 3, "std": [40.0] * 3}
    path = write_job(tmp_path, "b.yaml", points=points, inference=base)
    with pytest.raises(JobError, match="inference.adapt_reference"):
        check_job(load_job(path), path, "run")
