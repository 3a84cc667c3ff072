"""Tiled MC-dropout inference over a mosaic of any size, stitched into COG rasters.

Each task reads its own core + halo window from the mosaic by path (boundless,
nodata filled and masked), runs T MC-dropout passes, keeps the centre crop and
writes it atomically as one small file per tile: those files are the durable
record a resumed run starts from. Assembly then writes the tiles window by
window into tiled GeoTIFFs and finishes them as Cloud-Optimized GeoTIFFs, so
peak memory depends on the tile size and worker count, never on the mosaic.
"""

from __future__ import annotations

import math
import os
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
import rasterio.shutil
from affine import Affine
from rasterio.windows import Window

from riskflow.classes import NODATA_LABEL, ClassSpec, colormap
from riskflow.raster import (
    Tile,
    atomic_path,
    cog_options,
    gtiff_options,
    read_checked,
    thumbnail_factor,
    thumbnail_slices,
    writing,
)
from riskflow.seeding import derive_seed

from .artefacts import ALL_CORES, GDAL_ENV, MOSAIC_PREVIEW
from .run import Run, section

# name -> (dtype, nodata, overview resampling)
RASTERS = {
    "label": ("uint8", NODATA_LABEL, "nearest"),
    "variance": ("float32", np.nan, "average"),
    "samples": ("uint8", NODATA_LABEL, "nearest"),
    "entropy": ("float32", np.nan, "average"),
    "mutual_info": ("float32", np.nan, "average"),
    "confidence": ("float32", np.nan, "average"),
    "p_impassable": ("float32", np.nan, "average"),  # only when the job names impassable classes
    "nll": ("float32", np.nan, "average"),
    "novelty": ("float32", np.nan, "average"),  # only from a checkpoint with novelty statistics
}
ASSEMBLE = ".assemble"  # the stitching's work folder in the run folder: never reused, removed at the start of a run
# The stitching's working GeoTIFFs, read once by the COG copy and deleted: ZSTD level 1 instead of deflate (the
# final COGs keep cog_options). 1536² Dubai run's 8 rasters, write + COG copy: 3.75 → 2.99 CPU s, work files
# 32.3 → 32.9 MB (benchmarks/README.md, issue 28).
WORK_COMPRESSION = {"compress": "zstd", "zstd_level": 1}
PREVIEW_PX = 64  # a side of the tile thumbnails on /infer/tile_preview
MOSAIC_PREVIEW_PX = 2048  # longer side of mosaic_preview.tif, enough for the record and the figures


@dataclass(frozen=True)
class InferSpec:
    """Everything one tile task needs, as picklable values (paths, not pixels)."""

    mosaic: str
    labels: str | None
    checkpoint: str
    class_names: tuple[str, ...]
    samples: int
    chunk: int
    seed: int
    device: str
    precision: str
    tile_dir: str
    height: int  # of the mosaic
    width: int
    preview_px: int
    thumb_factor: int  # each tile keeps its share of the mosaic decimated by this (mosaic_preview.tif)
    scale: tuple[float, float] | None = None  # input.scale resolved by the checks: (value → 0, value → 255)
    uncertainty: str = "mc_dropout"  # inference.uncertainty: what varies between the T passes
    impassable: tuple[int, ...] = ()  # class indices of infinite cost: their mean mass is p_impassable.tif
    colour_lut: tuple[tuple[int, ...], ...] | None = None  # inference.adapt: colour, per band 256 values (colour_table)
    novelty: bool = False  # add novelty.tif's tiles where the checkpoint holds novelty statistics


_MODELS: dict[tuple, object] = {}
_LOADING = threading.Lock()  # the threads scheduler's workers load (and probe) the model once between them


def resolve_device(device: str) -> str:
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("model.device: cuda requested but no CUDA device is available")
    return device


def novelty_within(model, image: np.ndarray, valid: np.ndarray, stats) -> np.ndarray:
    """riskflow.perception.novelty_map over the bounding box of a tile's valid pixels, NaN outside it: the boundless
    read's fill beyond the mosaic is not imagery, and its features would read as novel well into the tile."""
    from riskflow.perception import novelty_map

    out = np.full(valid.shape, np.nan, np.float32)
    box = valid_box(valid)
    if box is not None:
        out[box] = novelty_map(model, image[(slice(None), *box)], stats)
    return out


def valid_box(valid: np.ndarray) -> tuple[slice, slice] | None:
    """The bounding box of a tile's valid pixels (None when it has none)."""
    rows, cols = np.flatnonzero(valid.any(axis=1)), np.flatnonzero(valid.any(axis=0))
    return (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)) if rows.size else None


def worker_model(spec: InferSpec):
    """(inference-ready model, its temperature for spec.uncertainty, its novelty statistics or None), loaded once per
    worker process."""
    from riskflow.perception import inference_model, load_checkpoint, stored_novelty, stored_temperature

    key = (spec.checkpoint, os.path.getmtime(spec.checkpoint), spec.device, spec.precision, spec.uncertainty)
    with _LOADING:
        if key not in _MODELS:
            model, meta = load_checkpoint(spec.checkpoint, classes=list(spec.class_names), device=spec.device)
            _MODELS.clear()
            novelty = stored_novelty(meta, model)
            _MODELS[key] = inference_model(model, spec.device, spec.precision), stored_temperature(meta, spec.uncertainty), novelty
        return _MODELS[key]


def scale_to_byte(data: np.ndarray, scale: tuple[float, float] | None) -> np.ndarray:
    """Pixel values as the model's 8-bit input: (x − min)·255/(max − min), clipped and rounded; NaN → 0.

    Without a scale the data passes unchanged (the checks refuse a mosaic that is not 8-bit without one).
    """
    if scale is None:
        return data
    lo, hi = scale
    x = (np.asarray(data, np.float64) - lo) * (255.0 / (hi - lo))
    return np.rint(np.clip(np.nan_to_num(x, nan=0.0), 0, 255)).astype(np.uint8)


def read_window(path: str, window: Window, bands: list[int] | None = None, fill: int = 0, scale=None):
    """Boundless read of `window`: (pixels (B, h, w), valid mask (h, w) bool).

    Damaged data under the window (a GDAL warning, a DEFLATE block failing its checksum) is a GeoError naming
    the file and block, so the tile that reads it is never written. The mask is GDAL's dataset mask (an RGBA mosaic's alpha band, a nodata value or a mask band),
    less any NaN pixel; `scale` maps 16-bit or float pixels to 0..255 (:func:`scale_to_byte`).
    """
    with rasterio.open(path) as ds:
        bands = bands or list(range(1, min(ds.count, 3) + 1))
        data = read_checked(ds, path, bands, window, boundless=True, fill_value=fill)
        mask = ds.dataset_mask(window=window, boundless=True) > 0
    if data.dtype.kind == "f":
        mask &= np.isfinite(data).all(axis=0)
    return scale_to_byte(data, scale), mask


def colour_table(mosaic: str, scale, height: int, width: int, reference: dict, weight: float) -> tuple[tuple[int, ...], ...]:
    """inference.adapt: colour — per-band tables that move the mosaic's channel mean and std `weight` of the way to
    the training images' (`reference`, the checkpoint's meta 'input_colour').

    The statistics are those of the valid pixels of riskflow.perception.adaptation.window_grid's windows, fixed by the
    mosaic's size alone: the same for any tiling, scheduler or worker count, and computed once, by the driver.
    """
    from riskflow.perception import moments_lut, window_grid

    side = min(256, height, width)
    pixels = []
    with rasterio.Env(**GDAL_ENV):
        for r, c in window_grid((height, width), side):
            image, valid = read_window(mosaic, Window(c, r, side, side), scale=scale)
            pixels.append(image[:3, valid])
    pixels = np.concatenate(pixels, 1)
    if pixels.shape[1] == 0:
        raise ValueError(f"{mosaic}: inference.adapt: colour found no valid pixel in its sample windows")
    lut = moments_lut(pixels, reference["mean"], reference["std"], weight)
    return tuple(tuple(row) for row in lut.tolist())


def tile_path(tile_dir: str | Path, tile: Tile) -> Path:
    return Path(tile_dir) / f"{tile.key}.npz"


def infer_tile(spec: InferSpec, tile: Tile, preview: bool = False) -> dict:
    """Run MC dropout on one tile and write its core as `tiles/<row>_<col>.npz`; return what the driver logs.

    The result is a few numbers (and, when `preview`, a copied label thumbnail of spec.preview_px a side):
    the driver holds every tile's result until the stage ends, so nothing in it may grow with the tile.
    """
    import torch

    from riskflow.perception import CLASSIFIER, apply_lut, mc_dropout, novelty_from_features

    out = tile_path(spec.tile_dir, tile)
    if out.exists():
        return {"key": tile.key, "row": tile.row, "col": tile.col, "cached": True}
    t0 = time.perf_counter()
    torch.set_num_threads(1)
    with rasterio.Env(**GDAL_ENV):
        image, valid = read_window(spec.mosaic, tile.read, scale=spec.scale)
        target = None
        if spec.labels:
            target = read_window(spec.labels, tile.read, [1], fill=NODATA_LABEL)[0][0]
    model, temperature, novelty = worker_model(spec)
    rs, cs = tile.crop
    seen = image  # the model's input; the thumbnail keeps the mosaic's own colours
    if spec.colour_lut is not None:  # valid pixels only: the boundless fill stays what it is without adaptation
        seen = np.where(valid, apply_lut(image, np.asarray(spec.colour_lut, np.uint8)), image)
    extra = {}
    # where the valid box is the whole tile, the identity view's pass serves novelty too
    whole = (slice(0, valid.shape[0]), slice(0, valid.shape[1]))
    shared = spec.novelty and novelty is not None and novelty.layer == CLASSIFIER and valid_box(valid) == whole

    def novelty_of_pass(net, z):
        extra["novelty"] = novelty_from_features(net, z, image.shape[1:], novelty)[rs, cs]

    stats = mc_dropout(
        model,
        seen,
        spec.samples,
        derive_seed(spec.seed, "infer", tile.row, tile.col),
        chunk=spec.chunk,
        device=spec.device,
        precision=spec.precision,
        target=target,
        window=(rs, cs),  # statistics, and the decoder work they need, for the core only
        method=spec.uncertainty,
        temperature=temperature,
        impassable=spec.impassable or None,
        on_features=novelty_of_pass if shared else None,
    )
    if spec.novelty and novelty is not None and "novelty" not in extra:  # smoothed over the whole tile, kept for the core
        extra["novelty"] = novelty_within(model, seen, valid, novelty)[rs, cs]
    valid = valid[rs, cs]
    (tr, tc), _ = thumbnail_slices(tile.core, spec.height, spec.width, spec.thumb_factor)
    arrays = {"thumb": image[:3, rs, cs][:, tr, tc].copy()}
    for name in RASTERS:
        a = extra[name] if name in extra else getattr(stats, name, None)
        if a is None:
            continue
        nodata = RASTERS[name][1]
        a[..., ~valid] = nodata
        arrays[name] = a
    with atomic_path(out) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
    result = {
        "key": tile.key,
        "row": tile.row,
        "col": tile.col,
        "cached": False,
        "seconds": time.perf_counter() - t0,
        "mean_variance": float(np.nanmean(arrays["variance"])) if valid.any() else float("nan"),
    }
    if preview:
        step = max(1, max(arrays["label"].shape) // spec.preview_px)
        result["preview"] = arrays["label"][::step, ::step].copy()  # a view would keep the whole tile alive
    return result


def assemble(
    tiles: list[Tile],
    tile_dir: Path,
    out_dir: Path,
    *,
    mosaic: str | Path,
    grid_crs,
    grid_transform,
    samples: int,
    classes: list[ClassSpec],
    with_nll: bool,
    thumb_factor: int,
    extra_tags: dict[str, str] | None = None,
    on_step: Callable[[], None] = lambda: None,
) -> list[str]:
    """Stitch per-tile results into tiled GeoTIFFs, then finish each as a COG with overviews.

    The tiles' thumbnails become mosaic_preview.tif, the model's RGB input decimated by
    thumb_factor, which the record and the figures show instead of re-reading the mosaic.
    Returns the raster file names written into `out_dir` (each appears atomically). on_step is called after
    each tile is written and after each COG is finished: len(tiles) + 1 + number of rasters steps in all.
    """
    with rasterio.open(mosaic) as ds:
        width, height = ds.width, ds.height
    with np.load(tile_path(tile_dir, tiles[0])) as z:
        present = set(z.files)  # p_impassable only where the job names impassable classes
    names = [n for n in RASTERS if (n != "nll" or with_nll) and n in present]
    work = out_dir / ASSEMBLE
    work.mkdir(parents=True, exist_ok=True)
    tags = {"riskflow_classes": ",".join(c.name for c in classes), **(extra_tags or {})}
    with rasterio.Env(**GDAL_ENV), writing(work):
        dsts = {}
        for n in names:
            dtype, nodata, _ = RASTERS[n]
            dsts[n] = rasterio.open(
                work / f"{n}.tif", "w", width=width, height=height, count=samples if n == "samples" else 1, nodata=nodata,
                crs=grid_crs, transform=grid_transform, **{**gtiff_options(dtype), **WORK_COMPRESSION}, **ALL_CORES,
            )
        f = thumb_factor
        thumb = np.zeros((3, height // f, width // f), np.uint8)
        try:
            for tile in tiles:
                with np.load(tile_path(tile_dir, tile)) as z:
                    for n in names:
                        a = z[n]
                        dsts[n].write(a if a.ndim == 3 else a[None], window=tile.core)
                    _, (dr, dc) = thumbnail_slices(tile.core, height, width, f)
                    thumb[:, dr, dc] = z["thumb"]
                on_step()
            for n, d in dsts.items():
                d.update_tags(**tags, riskflow_raster=n)
                if n == "label":
                    d.write_colormap(1, colormap(classes))
                if n == "samples":
                    for b in range(samples):
                        d.set_band_description(b + 1, f"mc_sample_{b}")
        finally:
            for d in dsts.values():
                d.close()
        with rasterio.open(
            work / MOSAIC_PREVIEW, "w", width=thumb.shape[2], height=thumb.shape[1], count=3, crs=grid_crs,
            transform=grid_transform * Affine.scale(f), photometric="RGB", **{**gtiff_options("uint8"), **WORK_COMPRESSION},
        ) as d:
            d.write(thumb)
            d.update_tags(**tags, riskflow_raster="mosaic_preview", riskflow_decimation=str(f))
        with atomic_path(out_dir / MOSAIC_PREVIEW) as tmp:  # a COG like every raster of the run folder
            rasterio.shutil.copy(work / MOSAIC_PREVIEW, tmp, **cog_options("average"))
        on_step()
        written = [MOSAIC_PREVIEW]
        for n in names:
            final = out_dir / f"{n}.tif"
            with atomic_path(final) as tmp:
                rasterio.shutil.copy(work / f"{n}.tif", tmp, **cog_options(RASTERS[n][2]), **ALL_CORES)
            written.append(final.name)
            on_step()
    shutil.rmtree(work, ignore_errors=True)
    return written


def impassable_classes(job) -> tuple[int, ...]:
    """Label values of the classes of infinite cost: their mean probability mass is p_impassable.tif."""
    return tuple(i for i, c in enumerate(job.class_specs) if not math.isfinite(c.cost))


def inference_settings(run: Run) -> tuple:
    """What the inference's results depend on: the infer stage's fingerprint settings, and the key of the passes the
    sample stage reruns (workflow.resample)."""
    job = run.job
    inference = section(job.inference)
    if job.inference.adapt == "none":  # as before the adapt keys existed: those run folders stay up to date
        del inference["adapt"], inference["adapt_weight"], inference["adapt_reference"]
    return (
        run.input_hash(run.mosaic),
        run.input_hash(run.labels),
        run.input_hash(job.model.checkpoint),
        inference,
        job.seed,
        [c.name for c in job.classes],
        resolve_device(job.model.device),
        job.model.precision,
        section(job.input.nominal_grid),
        run.checked.scale,
        impassable_classes(job),  # what p_impassable.tif sums
    )


def infer_spec(run: Run, samples: int, tile_dir, with_labels: bool) -> InferSpec:
    """What a tile task of this run needs for `samples` MC passes into tile_dir (the sample stage reruns tiles with it)."""
    job, grid = run.job, run.grid
    device = resolve_device(job.model.device)
    lut = None
    if job.inference.adapt == "colour":
        from riskflow.perception import load_checkpoint

        reference = job.inference.colour_reference(load_checkpoint(job.model.checkpoint)[1])
        lut = colour_table(str(run.mosaic), run.checked.scale, grid.height, grid.width, reference, job.inference.adapt_weight)
    return InferSpec(
        mosaic=str(run.mosaic),
        labels=str(run.labels) if run.labels and with_labels else None,
        checkpoint=str(run.checkpoint),  # the adapt stage's when the job gives sparse labels
        class_names=tuple(c.name for c in job.classes),
        samples=samples,
        chunk=samples if device == "cuda" else job.inference.chunk,
        seed=job.seed,
        device=device,
        precision=job.model.precision,
        tile_dir=str(tile_dir),
        height=grid.height,
        width=grid.width,
        preview_px=PREVIEW_PX,
        thumb_factor=thumbnail_factor(grid.height, grid.width, MOSAIC_PREVIEW_PX),
        scale=run.checked.scale,
        uncertainty=job.inference.uncertainty,
        impassable=impassable_classes(job),
        colour_lut=lut,
    )
