"""The cost stage: Ĉ = C(label) + λ·Var per λ, obstacles inflated by the vehicle radius, as float32 COGs.

Impassable cells hold +inf, declared as the rasters' nodata value: the planner reads +inf as a wall as it
always did, while GDAL statistics (gdalinfo -stats) and GIS colour stretches skip those cells and stay finite.
"""

from __future__ import annotations

import numpy as np
import rasterio
from rasterio.windows import Window

from riskflow.classes import class_costs
from riskflow.cost import cost_block

from ..artefacts import decimated, write_float_cog
from ..run import Run, Stage, cost_map_name, grid_tags

# GDAL's statistics and QGIS's stretch skip nodata, so an impassable cell (+inf, as the planner reads it) is the nodata value.
IMPASSABLE = "+inf, which is also the nodata value"


def run(run: Run) -> tuple[list[str], dict]:
    job, grid = run.job, run.grid
    lut = class_costs(job.class_specs)
    radius_px = job.planning.vehicle_radius_m / grid.pixel_size

    def read(big: Window) -> tuple[np.ndarray, np.ndarray]:
        with rasterio.open(run.dir.file("label.tif")) as ds:
            label = ds.read(1, window=big, boundless=True, fill_value=255)
        with rasterio.open(run.dir.file("variance.tif")) as ds:
            var = ds.read(1, window=big, boundless=True, fill_value=np.nan)
        return label, var

    outs = []
    for lam in job.planning.lambdas:
        name = cost_map_name(lam)
        write_float_cog(run.dir.file(name), grid, lambda win, lam=lam: cost_block(read, win, grid.shape, lut, lam, radius_px),
                        nodata=np.inf, tags={**grid_tags(grid), "riskflow_raster": f"cost_lambda_{lam:g}", "riskflow_impassable": IMPASSABLE})  # fmt: skip
        outs.append(name)
    return outs, {"lambdas": job.planning.lambdas, "vehicle_radius_px": radius_px}


def settings(run: Run) -> tuple:
    p = run.job.planning
    return ([c.cost for c in run.job.class_specs], p.lambdas, p.vehicle_radius_m)


def record(run: Run) -> None:
    max_px = run.job.record.preview_max_px
    for lam in run.job.planning.lambdas:
        a, t = decimated(run.dir.file(cost_map_name(lam)), max_px)
        a[~np.isfinite(a)] = np.nan
        run.rec.float_grid(f"/maps/cost_lambda_{lam:g}".replace(".", "_"), a, t, max_px=max_px, field="cost")


STAGE = Stage("cost", run, settings, commands=frozenset({"run", "plan"}), record=record)
