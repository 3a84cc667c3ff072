"""Training data sources, colour masks, the image split, metrics, and a short training run that learns."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import rasterio
import scipy.ndimage as ndi
import torch
from rasterio.transform import Affine

from riskflow.perception import (
    APPEARANCE_EFFECTS,
    GeoTiffPair,
    MaskFolder,
    RandomWindows,
    ValidationTiles,
    decode_color_mask,
    file_sha256,
    labelled_images,
    load_checkpoint,
    median_frequency_weights,
    pixel_statistics,
    segmentation_metrics,
    shift_appearance,
    split_by_image,
    train,
)

torch.set_num_threads(1)
COLOURS = [(90, 140, 60), (150, 120, 100), (80, 80, 160)]


def write_scene(folder, size: int = 192, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 3-class GeoTIFF pair: smooth random regions, class colours under heavy per-pixel noise."""
    rng = np.random.default_rng(seed)
    field = ndi.gaussian_filter(rng.normal(size=(2, size, size)), (0, 8, 8))
    labels = (field[0] > 0.02).astype(np.uint8)
    labels[field[1] > 0.04] = 2
    image = np.array(COLOURS, float)[labels].transpose(2, 0, 1) + rng.normal(0, 45, (3, size, size))
    image = np.clip(image, 0, 255).astype(np.uint8)
    labels[:3] = 255
    profile = dict(driver="GTiff", width=size, height=size, crs="EPSG:32633", transform=Affine(1, 0, 0, 0, -1, size))
    with rasterio.open(folder / "image.tif", "w", count=3, dtype="uint8", **profile) as d:
        d.write(image)
    with rasterio.open(folder / "labels.tif", "w", count=1, dtype="uint8", nodata=255, **profile) as d:
        d.write(labels, 1)
    return image, labels


def test_decode_color_mask_unknown_colours_are_ignored_and_counted():
    table = {(255, 0, 0): 0, (0, 255, 0): 1, (0, 0, 255): 2}
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[0] = (255, 0, 0)
    rgb[1] = (0, 255, 0)
    rgb[2] = (0, 0, 255)
    rgb[3, :2] = (9, 9, 9)  # undocumented; row 3's other pixels are black, also undocumented
    labels, unknown = decode_color_mask(rgb, table)
    assert labels.dtype == np.uint8
    np.testing.assert_array_equal(labels[:3], np.repeat([[0], [1], [2]], 5, axis=1))
    np.testing.assert_array_equal(labels[3], 255)
    assert unknown == 5


def test_mask_folder_pairs_by_stem_and_reports_unknown_pixels(tmp_path):
    (tmp_path / "images").mkdir()
    (tmp_path / "masks").mkdir()
    table = {(132, 41, 246): 0, (226, 169, 41): 1}
    rng = np.random.default_rng(0)
    for k, (h, w) in enumerate([(40, 50), (30, 20)]):
        mask = np.zeros((h, w, 3), np.uint8)
        mask[:, : w // 2] = (132, 41, 246)
        mask[:, w // 2 :] = (226, 169, 41)
        mask[0, 0] = (0, 0, 0)
        image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        cv2.imwrite(str(tmp_path / "images" / f"image_part_{k:03d}.png"), image[..., ::-1])  # cv2 writes BGR
        cv2.imwrite(str(tmp_path / "masks" / f"image_part_{k:03d}.png"), mask[..., ::-1])
        if k == 0:
            first = image
    folder = MaskFolder(tmp_path / "images", tmp_path / "masks", table)
    assert [im.name for im in folder.images] == ["image_part_000.png", "image_part_001.png"]
    assert folder.unknown_pixels == 2
    pixels, labels = folder.images[0].read(0, 0, 40, 50)
    np.testing.assert_array_equal(pixels, first.transpose(2, 0, 1))
    assert labels[0, 0] == 255 and labels[5, 0] == 0 and labels[5, 49] == 1
    # a window larger than a small image is padded with ignore labels
    windows = RandomWindows(folder.images, window=64, windows_per_epoch=4, seed=0)
    x, y = windows[0]
    assert x.shape == (3, 64, 64) and y.shape == (64, 64) and (y == 255).sum() >= 64 * 64 - 40 * 50
    (tmp_path / "images" / "extra.jpg").write_bytes(b"")
    with pytest.raises(ValueError, match="no mask for extra.jpg"):
        MaskFolder(tmp_path / "images", tmp_path / "masks", table)


def test_random_windows_are_seeded_per_epoch_and_index(tmp_path):
    write_scene(tmp_path, size=64)
    pair = GeoTiffPair(tmp_path / "image.tif", tmp_path / "labels.tif")
    ds = RandomWindows([pair], window=32, windows_per_epoch=6, seed=1)
    a = [ds[i] for i in (3, 0)]
    ds.set_epoch(0)
    b = [ds[i] for i in (0, 3)]  # another order: the same items
    assert torch.equal(a[0][0], b[1][0]) and torch.equal(a[1][1], b[0][1])
    ds.set_epoch(1)
    assert not torch.equal(ds[0][0], b[0][0])
    # windows are pieces of the raster, possibly flipped/rotated: their pixel multiset is one of the raster's windows
    image, _ = pair.read(0, 0, 64, 64)
    x = ds[2][0].numpy().astype(np.uint8)
    assert any(
        np.array_equal(np.sort(x.ravel()), np.sort(image[:, r : r + 32, c : c + 32].ravel()))
        for r in range(33)
        for c in range(33)
    )


def test_split_by_image_keeps_images_whole(tmp_path):
    write_scene(tmp_path, size=64)
    regions = GeoTiffPair(tmp_path / "image.tif", tmp_path / "labels.tif").regions(3, 3)
    assert sum(r.shape[0] * r.shape[1] for r in regions) == 64 * 64
    train_set, val_set = split_by_image(regions, 0.3, seed=4)
    assert len(val_set) == 3 and len(train_set) == 6
    assert not {r.region for r in train_set} & {r.region for r in val_set}
    assert split_by_image(regions, 0.3, seed=4) == (train_set, val_set)
    tiles = ValidationTiles(val_set, tile=16)
    assert sum(y.numel() for _, y in tiles) == sum(r.shape[0] * r.shape[1] for r in val_set)


def test_metrics_and_median_frequency_weights():
    target = np.array([[0, 0, 1, 1], [2, 2, 255, 255]], np.uint8)
    pred = np.array([[0, 1, 1, 1], [2, 0, 0, 2]], np.uint8)
    m = segmentation_metrics(pred, target, 3)
    assert m["pixel_accuracy"] == pytest.approx(4 / 6)
    np.testing.assert_allclose(m["per_class_iou"], [1 / 3, 2 / 3, 1 / 2])
    assert m["miou"] == pytest.approx(np.mean([1 / 3, 2 / 3, 1 / 2]))
    # class 1 in one image of 100 pixels (10 px), class 0 everywhere, class 2 never
    counts = np.array([[90, 10, 0], [100, 0, 0]])
    w = median_frequency_weights(counts)
    freq = np.array([190 / 200, 10 / 100])
    np.testing.assert_allclose(w[:2], np.median(freq) / freq)
    assert w[2] == 0 and w[1] > w[0]


def test_short_training_run_learns(tmp_path):
    image, labels = write_scene(tmp_path)
    regions = GeoTiffPair(tmp_path / "image.tif", tmp_path / "labels.tif").regions(2, 2)
    train_set, val_set = regions[:3], regions[3:]
    records = []
    out = tmp_path / "model.pt"
    metrics = train(
        train_set, val_set, ["grass", "soil", "water"], COLOURS,
        arch={"width": 8, "depth": 3, "dropout": 0.2}, epochs=5, batch_size=4, window=48, lr=1e-2, seed=0,
        out_path=out, windows_per_epoch=64, precision="fp32", progress=False, log=records.append,
    )  # fmt: skip
    history = metrics["history"]
    assert len(history) == len(records) == 5
    assert history[-1]["train_loss"] < 0.8 * history[0]["train_loss"]
    _, val_labels = val_set[0].read(0, 0, *val_set[0].shape)
    counts = np.bincount(val_labels[val_labels != 255], minlength=3)
    majority = counts.max() / counts.sum()
    assert metrics["best"]["pixel_accuracy"] > majority + 0.05
    model, meta = load_checkpoint(out, classes=["grass", "soil", "water"])
    assert meta["metrics"]["best_epoch"] == metrics["best_epoch"]
    assert meta["metrics"]["val"]["miou"] == pytest.approx(max(r["val"]["miou"] for r in history))
    train_stats = pixel_statistics(train_set, 3)
    np.testing.assert_allclose(model.arch["mean"], train_stats["mean"])
    assert meta["normalisation"]["std"] == pytest.approx(train_stats["std"])
    assert meta["input_colour"] == {"mean": pytest.approx(train_stats["mean"]), "std": pytest.approx(train_stats["std"])}
    assert meta["classes"][2] == {"name": "water", "color": list(COLOURS[2])}
    assert meta["training"]["val_images"] == [r.name for r in val_set]


def test_a_second_stage_starts_from_the_first_stage_checkpoint(tmp_path):
    write_scene(tmp_path, size=96)
    regions = GeoTiffPair(tmp_path / "image.tif", tmp_path / "labels.tif").regions(1, 2)
    names, arch = ["grass", "soil", "water"], {"width": 8, "depth": 2}
    common = dict(batch_size=4, window=32, seed=0, windows_per_epoch=16, precision="fp32", progress=False)
    first = train(regions[:1], regions[1:], names, COLOURS, arch=arch, epochs=3, lr=1e-2, out_path=tmp_path / "a.pt", **common)
    second = train(
        regions[:1], regions[1:], names, COLOURS, arch=arch, epochs=1, lr=1e-7, out_path=tmp_path / "b.pt",
        init=tmp_path / "a.pt", **common,
    )  # fmt: skip
    assert second["best"]["miou"] == pytest.approx(first["best"]["miou"], abs=0.02)  # tiny lr: stage 1's network
    _, meta = load_checkpoint(tmp_path / "b.pt")
    assert meta["training"]["init"] == {"file": "a.pt", "sha256": file_sha256(tmp_path / "a.pt")}
    with pytest.raises(ValueError, match="is not the job's"):
        train(
            regions[:1], regions[1:], names, COLOURS, arch={"width": 4, "depth": 2}, epochs=1, lr=1e-3,
            out_path=tmp_path / "c.pt", init=tmp_path / "a.pt", **common,
        )  # fmt: skip


def test_training_rejects_labels_outside_the_class_table(tmp_path):
    write_scene(tmp_path, size=48)
    pair = GeoTiffPair(tmp_path / "image.tif", tmp_path / "labels.tif")
    with pytest.raises(ValueError, match="label 2 is not one of the 2 classes"):
        train(
            [pair], [pair], ["a", "b"], COLOURS[:2], arch={"width": 4, "depth": 2}, epochs=1, batch_size=2,
            window=16, lr=1e-3, seed=0, out_path=tmp_path / "m.pt", windows_per_epoch=2, progress=False,
        )  # fmt: skip
    assert not (tmp_path / "m.pt").exists()
    assert labelled_images([pair]) == [pair]


def test_scale_and_colour_augmentation(tmp_path):
    write_scene(tmp_path, size=96)
    pair = GeoTiffPair(tmp_path / "image.tif", tmp_path / "labels.tif")
    plain = RandomWindows([pair], 32, 4, seed=1)
    zoomed = RandomWindows([pair], 32, 4, seed=1, scale=(2.0, 2.0))
    jittered = RandomWindows([pair], 32, 4, seed=1, jitter=0.5)
    p0, l0 = plain[0]
    pz, lz = zoomed[0]
    pj, lj = jittered[0]
    assert pz.shape == (3, 32, 32) and lz.shape == (32, 32)
    # a 16-px window blown up 2×: labels come in 2×2 blocks
    assert (lz.view(16, 2, 16, 2) == lz.view(16, 2, 16, 2)[:, :1, :, :1]).float().mean() > 0.99
    assert torch.equal(lj, l0) and not torch.equal(pj, p0) and 0 <= pj.min() and pj.max() <= 255
    assert torch.equal(zoomed[0][0], pz)  # seeded per (epoch, index)
    with pytest.raises(ValueError, match="scale must be"):
        RandomWindows([pair], 32, 4, seed=1, scale=(2.0, 1.0))


def test_appearance_shift_changes_hue_and_sharpness_not_labels(tmp_path):
    write_scene(tmp_path, size=96)
    pair = GeoTiffPair(tmp_path / "image.tif", tmp_path / "labels.tif")
    p0, l0 = RandomWindows([pair], 32, 8, seed=1)[3]
    shifted = RandomWindows([pair], 32, 8, seed=1, appearance=0.6)
    p1, l1 = shifted[3]
    assert torch.equal(l1, l0) and not torch.equal(p1, p0) and 0 <= p1.min() and p1.max() <= 255
    assert torch.equal(shifted[3][0], p1)  # seeded per (epoch, index)
    grey = np.full((3, 8, 8), 128, np.uint8)
    rng = np.random.default_rng(0)
    assert np.abs(shift_appearance(grey, 0.0, rng) - 128).max() < 1e-3  # strength 0: unchanged
    red = np.zeros((3, 16, 16), np.uint8)
    red[0] = 200
    hues = [shift_appearance(red, 0.9, np.random.default_rng(s)).mean((1, 2)) for s in range(20)]
    assert np.ptp([h[1] - h[2] for h in hues]) > 20  # the hue turns both ways, green against blue
    with pytest.raises(ValueError, match="appearance in"):
        RandomWindows([pair], 32, 4, seed=1, appearance=1.0)


def test_appearance_effects_without_hue_and_gain_keep_colour(tmp_path):
    grey = np.full((3, 24, 24), 90, np.uint8)
    grey[:, :12] = 200
    for s in range(10):  # gamma and blur act on every channel alike: grey stays grey, brightness and edges change
        out = shift_appearance(grey, 0.9, np.random.default_rng(s), ("gamma", "blur"))
        assert np.abs(out - out[0]).max() < 1e-3
    changed = [np.abs(shift_appearance(grey, 0.9, np.random.default_rng(s), ("gamma", "blur")) - grey).max() for s in range(10)]
    assert max(changed) > 20
    tinted = [shift_appearance(grey, 0.9, np.random.default_rng(s), ("gain",)) for s in range(10)]
    assert max(np.abs(t - t[0]).max() for t in tinted) > 20  # per-channel gains tint it
    noisy = shift_appearance(grey, 0.9, np.random.default_rng(0), ("noise",))
    assert 0 < np.abs(noisy - grey).mean() < 12  # σ ≤ 12·s grey levels
    # all five effects are the default
    assert np.array_equal(shift_appearance(grey, 0.5, np.random.default_rng(3)),
                          shift_appearance(grey, 0.5, np.random.default_rng(3), APPEARANCE_EFFECTS))
    write_scene(tmp_path, size=64)
    pair = GeoTiffPair(tmp_path / "image.tif", tmp_path / "labels.tif")
    with pytest.raises(ValueError, match=r"unknown appearance effects \['sepia'\]"):
        RandomWindows([pair], 32, 4, seed=1, appearance=0.3, appearance_effects=("gamma", "sepia"))


def test_train_job_refuses_an_unknown_appearance_effect(tmp_path):
    import yaml

    from workflow.job import JobError, load_job

    job = {"name": "t", "classes": [{"name": "a", "color": "#000000", "cost": 1}, {"name": "b", "color": "#ffffff", "cost": 2}],
           "train": {"data": [{"image": "x.tif", "labels": "y.tif"}], "validation": [{"image": "x.tif", "labels": "y.tif"}],
                     "appearance": 0.3, "appearance_effects": ["gamma", "sepia"]}}  # fmt: skip
    (tmp_path / "job.yaml").write_text(yaml.safe_dump(job))
    with pytest.raises(JobError, match=r"train.appearance_effects.1: input should be 'hue', 'gain', 'gamma'"):
        load_job(tmp_path / "job.yaml")
    # the job's choices are shift_appearance's effects (named twice: job validation does not import torch)
    from typing import get_args

    from workflow.job import Train

    (choices,) = get_args(get_args(Train.model_fields["appearance_effects"].annotation)[0])
    assert get_args(choices) == APPEARANCE_EFFECTS


def test_pretrained_unet_fine_tunes_above_a_frozen_stem_and_stops_early(tmp_path):
    from riskflow.perception import (
        EfficientNetLite,
        EfficientUNet,
        imagenet_encoder_state,
    )

    write_scene(tmp_path, size=128)
    regions = GeoTiffPair(tmp_path / "image.tif", tmp_path / "labels.tif").regions(1, 2)
    out = tmp_path / "model.pt"
    metrics = train(
        regions[:1], regions[1:], ["grass", "soil", "water"], COLOURS, arch={"decoder": [16, 12, 8, 8]},
        arch_name="efficientnet_lite0_unet", pretrained=True, freeze_blocks=3, epochs=6, patience=1,
        batch_size=2, window=64, lr=1e-3, seed=0, out_path=out, windows_per_epoch=4, precision="fp32",
        progress=False, class_weighting="sqrt_median_frequency", half=True,
    )  # fmt: skip
    mious = [r["val"]["miou"] for r in metrics["history"]]
    assert all(a < b for a, b in zip(mious[:-2], mious[1:-1]))  # patience 1: every epoch but the last improved
    assert metrics["stopped_early"] == (len(mious) < 6) and (len(mious) == 6 or mious[-1] <= max(mious[:-1]))
    model, meta = load_checkpoint(out, classes=["grass", "soil", "water"])
    assert isinstance(model, EfficientUNet) and meta["training"]["freeze_blocks"] == 3
    imagenet = imagenet_encoder_state(EfficientNetLite())
    tuned = model.encoder.state_dict()
    for key in ("stem.conv.weight", "blocks.2.depthwise.bn.running_mean", "stem.bn.running_var"):
        torch.testing.assert_close(tuned[key], imagenet[key].half().float())  # frozen; fp16 storage
    assert not torch.allclose(tuned["blocks.15.project.conv.weight"], imagenet["blocks.15.project.conv.weight"].half().float())
    sqrt = np.sqrt(median_frequency_weights(pixel_statistics(regions[:1], 3)["class_counts"], 10.0))
    np.testing.assert_allclose(meta["training"]["class_weights"], sqrt)


def test_train_calibrate_refuses_unlabelled_validation_before_training(tmp_path, capfd):
    """train.calibrate with validation labels that are all 255: exit 2 naming the validation files, before any
    epoch (no model.pt, no metrics.json)."""
    import yaml

    from workflow.cli import main

    write_scene(tmp_path)
    with rasterio.open(tmp_path / "labels.tif") as ds:
        profile = ds.profile
    with rasterio.open(tmp_path / "empty.tif", "w", **profile) as d:
        d.write(np.full((1, profile["height"], profile["width"]), 255, np.uint8))
    classes = [{"name": n, "color": "#%02x%02x%02x" % tuple(c), "cost": 1} for n, c in zip("abc", COLOURS)]
    job = {"name": "t", "classes": classes, "train": {
        "data": [{"image": "image.tif", "labels": "labels.tif"}], "validation": [{"image": "image.tif", "labels": "empty.tif"}],
        "epochs": 50, "calibrate": ["mc_dropout"]}}
    (tmp_path / "job.yaml").write_text(yaml.safe_dump(job))
    assert main(["train", str(tmp_path / "job.yaml"), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert err == [f"riskflow train: error: {tmp_path / 'job.yaml'}: train.calibrate: the validation labels ({tmp_path / 'empty.tif'}) "
                   "have no labelled pixel (all 255 or colours outside train.mask_colors) to fit a temperature on; label some or "
                   "drop train.calibrate"], err
    assert not (tmp_path / "out").exists()
