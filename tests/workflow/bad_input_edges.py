"""Factories of the bad inputs at the edges (issue 29): damaged data that GDAL or torch would read without a word,
a checkpoint's own metadata, sizes beyond the mosaic, paths that are not regular files, numbers at their limits.
Registered in bad_input_factories.FACTORIES under their table case ids, like the others."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np
import rasterio
import torch
from bad_input_case import JOB, Case
from bad_input_factories import bad

BLOCK = 64  # the damaged mosaics' block size: block (row 1, col 1) is pixels 64..127 × 64..127


def _damage_block(c: Case, compress: str, damage, key: str = "mosaic") -> object:
    """A tiled copy of the mosaic (or the ground truth) compressed by `compress` whose block (row 1, col 1) of band 1
    gets `damage(bytearray)`."""
    if key == "mosaic":
        data = c.rgb
    else:
        with rasterio.open(c.paths[key]) as ds:
            data = ds.read()
    path = c.raster(f"{key}.tif", data, tiled=True, blockxsize=BLOCK, blockysize=BLOCK, compress=compress)
    with rasterio.open(path) as ds:
        offset = int(ds.get_tag_item("BLOCK_OFFSET_1_1", "TIFF", bidx=1))
        size = int(ds.get_tag_item("BLOCK_SIZE_1_1", "TIFF", bidx=1))
    data = bytearray(path.read_bytes())
    block = data[offset : offset + size]
    damage(block)
    data[offset : offset + size] = block
    path.write_bytes(bytes(data))
    c.paths[key] = path
    return c.job()


@bad
def mosaic_deflate_block_damaged(c: Case):
    """1 KiB zeroed inside a DEFLATE block: GDAL decodes it to garbage without an error or a warning."""

    return _damage_block(c, "deflate", _zero_kib)


def _zero_kib(block: bytearray):
    """Up to 1 KiB zeroed from a quarter in (never past the block's last 4 bytes)."""
    start = len(block) // 4
    end = min(start + 1024, len(block) - 4)
    block[start:end] = bytes(end - start)


@bad
def truth_deflate_block_damaged(c: Case):
    """The ground truth's DEFLATE block damaged: found by the checks, which read every truth block."""
    return _damage_block(c, "deflate", _zero_kib, key="labels")


@bad
def mosaic_jpeg_block_noise(c: Case):
    """A JPEG block whose last two thirds are noise: GDAL decodes it with only a warning."""

    def noise(block: bytearray):
        start = len(block) // 3
        block[start:] = np.random.default_rng(0).integers(0, 256, len(block) - start, dtype=np.uint8).tobytes()

    return _damage_block(c, "jpeg", noise)


@bad
def checkpoint_damaged_data(c: Case):
    """2 KiB zeroed inside the largest tensor of an fp16 checkpoint: torch.load reads it as other weights."""
    from riskflow.perception import BayesianSegNet, save_checkpoint
    from riskflow.synth import SYNTH_CLASSES

    path = c.paths["model"] = c.root / "model.pt"
    save_checkpoint(path, BayesianSegNet(len(SYNTH_CLASSES), width=16, depth=2),
                    {"classes": [{"name": k.name, "color": list(k.color)} for k in SYNTH_CLASSES]}, half=True)
    with zipfile.ZipFile(path) as z:
        big = max(z.infolist(), key=lambda i: i.file_size)
    data = bytearray(path.read_bytes())
    start = big.header_offset + 30 + len(big.filename.encode()) + 256  # inside the data: past the local header
    start += int.from_bytes(data[big.header_offset + 28 : big.header_offset + 30], "little")  # its extra field
    data[start : start + 2048] = bytes(2048)
    path.write_bytes(bytes(data))
    torch.load(path, weights_only=True)  # what today's riskflow read: it loads
    return c.job()


# --- paths that are no file to read: refused from os.stat, never opened ------------------------------


@bad
def mosaic_fifo(c: Case):
    """A named pipe: opening it would wait forever for a writer."""
    path = c.paths["mosaic"] = c.root / "mosaic.tif"
    os.mkfifo(path)
    return c.job()


@bad
def mosaic_device(c: Case):
    c.paths["mosaic"] = Path("/dev/zero")
    return c.job()


@bad
def mosaic_symlink_loop(c: Case):
    path = c.paths["mosaic"] = c.root / "mosaic.tif"
    (c.root / "other.tif").symlink_to(path)
    path.symlink_to(c.root / "other.tif")
    return c.job()


@bad
def checkpoint_fifo(c: Case):
    path = c.paths["model"] = c.root / "model.pt"
    os.mkfifo(path)
    return c.job()


# --- a checkpoint's own metadata ---------------------------------------------------------------------


def _model_with_meta(c: Case, **meta) -> Path:
    from riskflow.perception import BayesianSegNet, save_checkpoint
    from riskflow.synth import SYNTH_CLASSES

    path = c.paths["model"] = c.root / "model.pt"
    classes = [{"name": k.name, "color": list(k.color)} for k in SYNTH_CLASSES]
    save_checkpoint(path, BayesianSegNet(len(SYNTH_CLASSES), width=8, depth=2), {"classes": classes, **meta})
    return path


@bad
def checkpoint_temperature_zero(c: Case):
    _model_with_meta(c, temperature={"mc_dropout": 0.0})
    return c.job()


@bad
def checkpoint_temperature_nan(c: Case):
    _model_with_meta(c, temperature={"tta": float("nan")})
    return c.job()


@bad
def checkpoint_input_colour_missing(c: Case):
    """Colour statistics without their std: adapt: colour would fail in the infer stage's first tile."""
    _model_with_meta(c, input_colour={"mean": [120.0, 118.0, 101.0]})
    return c.job()


@bad
def checkpoint_input_colour_infinite(c: Case):
    _model_with_meta(c, input_colour={"mean": [120.0, 118.0, 101.0], "std": [40.0, float("inf"), 38.0]})
    return c.job()


@bad
def tta_samples_over_views(c: Case):
    """One network under TTA has 8 distinct passes (an ensemble of M has 8 × M: test_tta_passes_count_ensemble_members)."""
    return c.job(inference={**JOB["inference"], "uncertainty": "tta", "samples": 9})


# --- sizes in metres beyond the mosaic ---------------------------------------------------------------


@bad
def vehicle_radius_beyond_mosaic(c: Case):
    """Today: a footprint margin of π·r² cells, windows of petabytes ("Unable to allocate 2.24 PiB") after inference."""
    return c.job(planning={"lambdas": [0], "vehicle_radius_m": 1000})


@bad
def snap_radius_beyond_mosaic(c: Case):
    return c.points(snap_radius_m=1e9)


# --- sizes the assignment cannot answer in bounded time ----------------------------------------------


@bad
def vehicles_over_assignment_limit(c: Case):
    """500 vehicles on the 128² mosaic: today the assign stage is still busy after minutes."""
    cells = np.random.default_rng(0).choice(128 * 128, 502, replace=False)
    vehicles = {f"v{i}": [int(k // 128), int(k % 128)] for i, k in enumerate(cells[:500])}
    return c.points(vehicles=vehicles, demands={"d1": [int(cells[500] // 128), int(cells[500] % 128)],
                                                "d2": [int(cells[501] // 128), int(cells[501] % 128)]})
