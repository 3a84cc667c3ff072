"""The cost stage: one cost map per λ in the job's cost mode, obstacles inflated by the vehicle radius, as float32 COGs.

cost.mode variance is the paper's C(label) + λ·Var; p_impassable uses p_impassable.tif (the
inference's mean impassable probability mass) where the job has impassable classes, expected the
share of the T MC samples whose label is each class (samples.tif), see riskflow.planning.cost.
Under sampling.blocking footprint (or probability), impassable specks smaller than the vehicle are
dropped from the map before inflation, as the per-sample rule drops them
(riskflow.planning.blocking.footprint_cost), so planner and samples agree on what blocks.

Impassable cells hold NaN, the rasters' nodata value (riskflow.planning.stored_cost): GDAL, rasterio and QGIS
3.22 statistics and colour stretches skip them and stay finite (QGIS does not skip a nodata of +inf), and the
planner reads them as +inf walls (riskflow.planning.read_cost), as it reads the +inf of older cost maps.
"""

from __future__ import annotations

import numpy as np
import rasterio
from rasterio.windows import Window

from riskflow.classes import class_costs
from riskflow.planning import cost_block, crossing_cost, footprint_area, mode_cost, novelty_cost, stored_cost

from ..artefacts import FALLBACK_COST, NOVELTY, P_IMPASSABLE, decimated, write_float_cog
from ..run import Run, Stage, cost_map_name, grid_tags

# GDAL's statistics and QGIS's stretch skip nodata, so an impassable cell (+inf to the planner) is the nodata value.
IMPASSABLE = "NaN, which is also the nodata value (the planner reads it as +inf)"


def read(run: Run, name: str, win: Window, fill) -> np.ndarray:
    """A boundless read of every band of a run-folder raster (fill outside it)."""
    with rasterio.open(run.dir.file(name)) as ds:
        return ds.read(window=win, boundless=True, fill_value=fill)


def pricer(run: Run, lam: float):
    """price(window) → the cell costs of the job's cost mode at λ, before inflation (riskflow.planning.mode_cost)."""
    job = run.job
    lut = class_costs(job.class_specs)
    own_p = run.dir.file(P_IMPASSABLE).exists()
    fills = {"label": 255, "variance": np.nan, "samples": 255, "p_impassable": np.nan}

    def price(win: Window) -> np.ndarray:
        def raster(name: str) -> np.ndarray | None:
            if name == "p_impassable" and not own_p:
                return None
            a = read(run, f"{name}.tif", win, fills[name])
            return a if name == "samples" else a[0]

        return mode_cost(job.cost.mode, raster, lut, len(job.class_specs), lam, job.cost.impassable_penalty)

    return priced_novelty(run, price)


def priced_novelty(run: Run, price):
    """price plus cost.novelty_weight · (novelty − report.novelty_threshold)⁺ (riskflow.planning.novelty_cost) where
    the weight is > 0 and the run has novelty.tif; else price."""
    weight, threshold = run.job.cost.novelty_weight, run.job.report.novelty_threshold
    if not (weight > 0 and run.dir.file(NOVELTY).exists()):
        return price
    return lambda win: novelty_cost(price(win), read(run, NOVELTY, win, np.nan)[0], weight, threshold)


def fallback_pricer(run: Run):
    """price(window) → the fallback map's cell costs (riskflow.planning.fallback), before inflation."""
    p = run.job.planning
    lut = class_costs(run.job.class_specs)
    return priced_novelty(run, lambda win: crossing_cost(read(run, "label.tif", win, 255)[0], read(run, P_IMPASSABLE, win, np.nan)[0],
                                                         lut, p.fallback_penalty, p.fallback_sure))  # fmt: skip


def has_fallback(run: Run) -> bool:
    """Whether the job plans fallback routes: planning.fallback on and impassable classes (p_impassable.tif) to cross."""
    return run.job.planning.fallback != "none" and run.dir.file(P_IMPASSABLE).exists()


def run(run: Run) -> tuple[list[str], dict]:
    job, grid = run.job, run.grid
    finish, halo = run.blocking.map_finish()
    outs = []
    for lam in job.planning.lambdas:
        name = cost_map_name(lam)
        price = pricer(run, lam)
        write_float_cog(run.dir.file(name), grid, lambda win, price=price: stored_cost(cost_block(price, win, grid.shape, finish, halo)),
                        nodata=np.nan, tags={**grid_tags(grid), "riskflow_raster": f"cost_lambda_{lam:g}", "riskflow_impassable": IMPASSABLE})  # fmt: skip
        outs.append(name)
    if has_fallback(run):
        price = fallback_pricer(run)
        write_float_cog(run.dir.file(FALLBACK_COST), grid, lambda win: stored_cost(cost_block(price, win, grid.shape, finish, halo)),
                        nodata=np.nan, tags={**grid_tags(grid), "riskflow_raster": "cost_fallback", "riskflow_impassable": IMPASSABLE})  # fmt: skip
        outs.append(FALLBACK_COST)
    else:
        run.dir.file(FALLBACK_COST).unlink(missing_ok=True)
    novelty = job.cost.novelty_weight if job.cost.novelty_weight > 0 and run.dir.file(NOVELTY).exists() else None
    if job.cost.novelty_weight > 0 and novelty is None:
        run.rec.log("cost", "warning", "cost.novelty_weight is set but the model's checkpoint has no novelty statistics: not priced")
    return outs, {"lambdas": job.planning.lambdas, "vehicle_radius_px": run.radius_px, "mode": job.cost.mode, "novelty_weight": novelty}


def settings(run: Run) -> tuple:
    """The map's settings; those added since a job without them enter only off their neutral value,
    so run folders whose maps would not change keep their fingerprints."""
    job = run.job
    p = job.planning
    out = ([c.cost for c in job.class_specs], p.lambdas, p.vehicle_radius_m)
    if job.cost.mode != "variance":
        out += (job.cost.mode, job.cost.impassable_penalty if job.cost.mode == "expected" else None)
    if run.blocking.footprint and footprint_area(run.radius_px) > 1:
        out += ("footprint specks dropped",)
    if p.fallback != "none":
        out += ((p.fallback, p.fallback_penalty, p.fallback_sure),)
    if job.cost.novelty_weight > 0:
        out += (("novelty", job.cost.novelty_weight, job.report.novelty_threshold),)
    return out


def record(run: Run) -> None:
    max_px = run.job.record.preview_max_px
    for lam in run.job.planning.lambdas:
        a, t = decimated(run.dir.file(cost_map_name(lam)), max_px)
        a[~np.isfinite(a)] = np.nan
        run.rec.float_grid(f"/maps/cost_lambda_{lam:g}".replace(".", "_"), a, t, max_px=max_px, field="cost")


STAGE = Stage("cost", run, settings, record=record)
