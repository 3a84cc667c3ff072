"""The truth stage: a colour-mask ground truth decoded into a label GeoTIFF on the mosaic's grid (unknown colours → 255)."""

from __future__ import annotations

import numpy as np
import rasterio

from riskflow.classes import NODATA_LABEL, colormap, parse_color
from riskflow.perception import decode_color_mask
from riskflow.raster import atomic_path, gtiff_options, read_checked

from ..artefacts import blocks
from ..run import Run, Stage, grid_tags

LABELS = "truth/labels.tif"


def run(run: Run) -> tuple[list[str], dict]:
    job, grid = run.job, run.grid
    names = [c.name for c in job.classes]
    table = {parse_color(c): names.index(n) for c, n in job.input.label_colors.items()}
    out = run.dir.file(LABELS)
    out.parent.mkdir(parents=True, exist_ok=True)
    unknown = 0
    with atomic_path(out) as tmp, rasterio.open(job.input.labels) as src:
        with rasterio.open(tmp, "w", width=grid.width, height=grid.height, count=1, nodata=NODATA_LABEL, crs=grid.crs,
                           transform=grid.transform, **gtiff_options("uint8")) as dst:  # fmt: skip
            for win in blocks(grid):
                labels, n = decode_color_mask(np.moveaxis(read_checked(src, job.input.labels, [1, 2, 3], win), 0, -1), table)
                unknown += n
                dst.write(labels[None], window=win)
            dst.write_colormap(1, colormap(job.class_specs))
            dst.update_tags(**grid_tags(grid), riskflow_source=str(job.input.labels))
    warn(run, unknown)
    return [LABELS], {"unknown_color_pixels": unknown}


def warn(run: Run, unknown: int) -> None:
    if unknown:
        run.rec.log("truth", "warning", f"{unknown} ground-truth pixels of undocumented colours are ignored")


def settings(run: Run) -> tuple:
    job = run.job
    return (run.input_hash(job.input.labels), job.input.label_colors, [c.name for c in job.classes])


STAGE = Stage("truth", run, settings, applies=lambda job: bool(job.input.label_colors) and job.input.labels is not None,
              replay=lambda run: warn(run, run.dir.manifest["stages"]["truth"]["unknown_color_pixels"]))  # fmt: skip
