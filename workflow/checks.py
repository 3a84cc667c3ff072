"""Checks a job against its inputs before any long work starts.

Everything that can be known without running the model is checked here: the
job's sections, the mosaic (a complete raster, georeferenced in metres, RGB or
RGBA, 8-bit or with an `input.scale` rule, not all nodata), the ground-truth
grid and values, the checkpoint (its classes and input bands), every start and
demand (inside the raster, not on nodata, not on one another, with a name safe
in file names, not walled in by impassable ground truth) and the τ grid of the
assignment. Errors are one line that names the file, key or point at fault.
docs/bad-inputs.md lists every case with its message.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
from rasterio.enums import ColorInterp
from rasterio.windows import Window, subdivide

from riskflow.classes import NODATA_LABEL
from riskflow.raster import GeoError, Grid, local_file, points_to_pixels, read_checked, read_grid

from .job import Job, JobError, require
from .schedulers import check_reachable, remote_address

SAMPLE_WINDOWS = 16  # auto scale: a SAMPLE_WINDOWS² grid of windows spread over the mosaic
SAMPLE_PX = 64  # pixels a side of each sample window
FOOTPRINT_BYTES = 16  # per cell and sample of a footprint window: labels, blocked, distances, components


@dataclass
class Checked:
    """What the checks learnt: the mosaic grid, the pixel of every point and the resolved input.scale."""

    grid: Grid | None = None
    vehicles: dict[str, tuple[int, int]] | None = None
    demands: dict[str, tuple[int, int]] | None = None
    scale: tuple[float, float] | None = None
    sparse_labels: object | None = None  # riskflow.raster.SparseLabels of input.sparse_labels, burnt onto the grid


def _sample(ds) -> np.ndarray:
    """Valid RGB values (3, N) of a regular grid of windows over the mosaic (all of a small one)."""
    step_r = max(ds.height / SAMPLE_WINDOWS, SAMPLE_PX)
    step_c = max(ds.width / SAMPLE_WINDOWS, SAMPLE_PX)
    values = []
    for r0 in np.arange(0, ds.height, step_r).astype(int):
        for c0 in np.arange(0, ds.width, step_c).astype(int):
            win = Window(c0, r0, min(SAMPLE_PX, ds.width - c0), min(SAMPLE_PX, ds.height - r0))
            a = ds.read([1, 2, 3], window=win).astype(np.float64)
            ok = (ds.dataset_mask(window=win) > 0) & np.isfinite(a).all(axis=0)
            values.append(a[:, ok])
    return np.concatenate(values, axis=1)


def _check_mosaic(path: Path, scale) -> tuple[float, float] | None:
    """RGB or RGBA, 8-bit or scaled by a rule, not all nodata; returns the (min, max) scale to apply."""
    with rasterio.open(path) as ds:
        if ds.count not in (3, 4):
            raise GeoError(
                f"{path}: mosaic has {ds.count} band(s); riskflow needs RGB (3 bands) or RGBA (4 bands, alpha = nodata mask)"
            )
        if ds.count == 4 and ds.colorinterp[3] != ColorInterp.alpha:
            raise GeoError(
                f"{path}: mosaic band 4 is {ds.colorinterp[3].name}, not alpha; riskflow reads 4 bands as RGBA: "
                f"mark it (gdal_edit.py -colorinterp_4 alpha {Path(path).name}) or keep RGB (gdal_translate -b 1 -b 2 -b 3)"
            )
        step = max(1, max(ds.width, ds.height) // 512)
        shape = (max(1, ds.height // step), max(1, ds.width // step))
        mask = ds.dataset_mask(out_shape=shape) > 0
        if not mask.any():
            raise GeoError(f"{path}: mosaic is entirely nodata")
        dtype = ds.dtypes[0]
        if np.dtype(dtype).kind == "f" and not (mask & np.isfinite(ds.read([1, 2, 3], out_shape=(3, *shape))).all(axis=0)).any():
            raise GeoError(f"{path}: mosaic has no valid pixel: every one is nodata or NaN (read decimated to {shape[1]}×{shape[0]})")
        if scale is None and dtype == "uint8":
            return None
        if scale is not None and scale != "auto":
            return (scale.min, scale.max)
        values = _sample(ds)
    if values.size == 0:
        raise GeoError(f"{path}: no valid pixel in the sample that input.scale needs; give input.scale: {{min, max}}")
    if scale is None:
        lo, hi = values.min(), values.max()
        raise GeoError(
            f"{path}: mosaic is {dtype} (values {lo:g}–{hi:g} in a sample); the model takes 8-bit RGB: set "
            f"input.scale: {{min: {lo:g}, max: {hi:g}}} (the values that become 0 and 255) or input.scale: auto "
            "(2nd–98th percentile)"
        )
    lo, hi = (float(v) for v in np.percentile(values, [2, 98]))
    if not hi > lo:
        raise GeoError(f"{path}: input.scale: auto: the 2nd and 98th percentiles are both {lo:g}; give input.scale: {{min, max}}")
    return (lo, hi)


def _point_nodata(path: Path, pts: dict[str, tuple[int, int]], what: str) -> None:
    with rasterio.open(path) as ds:
        for name, (r, c) in pts.items():
            m = ds.dataset_mask(window=Window(c, r, 1, 1))
            if not m.any():
                raise GeoError(f"{what} {name!r} at pixel (row {r}, col {c}) lies on nodata in {path}")


def _point_names(job: Job, path) -> None:
    """Point names become file names (figures/efficiency_<demand>.png): no folders, no hidden files."""
    for what, pts in (("vehicle", job.points.vehicles), ("demand", job.points.demands)):
        for name in pts:
            if not name or name.startswith(".") or any(ch in name for ch in "/\\") or not name.isprintable():
                raise JobError(
                    f"{path}: points: {what} name {name!r} is not allowed: names are used in file names, so no "
                    "'/' or '\\', no control characters and no leading '.'"
                )


def _truth_walls(job: Job, labels: Path, grid: Grid, points: dict[str, dict[str, tuple[int, int]]]) -> None:
    """A point on impassable ground truth needs a passable truth cell within points.snap_radius_m."""
    from riskflow.planning import snap_in_raster

    specs = job.class_specs
    impassable = np.zeros(256, bool)  # unlabelled truth (255) says nothing
    impassable[: len(specs)] = [math.isinf(c.cost) for c in specs]
    radius_px = job.points.snap_radius_m / grid.pixel_size
    with rasterio.open(labels) as ds:
        def read(win: Window) -> np.ndarray:
            return np.where(impassable[ds.read(1, window=win, boundless=True, fill_value=NODATA_LABEL)], np.inf, 1.0)

        for what, pts in points.items():
            for name, (r, c) in pts.items():
                try:
                    snap_in_raster(read, (r, c), radius_px, name=name)
                except ValueError:
                    label = ds.read(1, window=Window(c, r, 1, 1))[0, 0]
                    raise GeoError(
                        f"{what} {name!r} at pixel (row {r}, col {c}) is on impassable ground-truth class "
                        f"{specs[label].name!r} in {labels} with no passable cell within points.snap_radius_m = "
                        f"{job.points.snap_radius_m:g} m; move the point or raise points.snap_radius_m"
                    ) from None


def check_sizes(job: Job, path, grid: Grid) -> None:
    """Sizes in metres against the mosaic: a vehicle or snap radius no larger than the mosaic, and the windows the
    footprint rule reads around routes (riskflow.planning.blocking.window_margin, at most the mosaic's longer side
    each way) within this machine's memory; JobError naming the key."""
    from riskflow.planning import window_margin

    longest = max(grid.shape)
    extent = f"{grid.width * grid.pixel_size:g} × {grid.height * grid.pixel_size:g} m"
    sizes = [("points.snap_radius_m", job.points.snap_radius_m if job.points else 0.0),
             ("planning.vehicle_radius_m", job.planning.vehicle_radius_m if job.planning else 0.0)]
    for key, metres in sizes:
        if metres > longest * grid.pixel_size:
            raise JobError(f"{path}: {key}: {metres:g} m is larger than the mosaic ({extent})")
    radius_px = sizes[1][1] / grid.pixel_size
    if job.planning is None or radius_px == 0 or job.sampling.blocking == "any_pixel":
        return
    margin = window_margin(radius_px, longest)
    side = min(job.inference.tile, longest) + 2 * margin
    samples = job.sampling.passes or job.inference.samples
    need = side * side * samples * FOOTPRINT_BYTES
    have = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    if need > have:
        raise JobError(
            f"{path}: planning.vehicle_radius_m: {sizes[1][1]:g} m makes the footprint rule read windows of {side:,}² cells "
            f"× {samples} samples around routes, about {need / 2**30:,.1f} GiB, more than this machine's "
            f"{have / 2**30:,.1f} GiB; lower it or use sampling.blocking: any_pixel"
        )


def _describe(grid: Grid) -> str:
    t = grid.transform
    return f"{grid.height}×{grid.width} px, pixel {abs(t.a):.12g}, corner ({t.c:.12g}, {t.f:.12g}), {grid.crs}"


def _check_points(job: Job, path, out: Checked) -> None:
    p = job.points
    _point_names(job, path)
    out.vehicles = points_to_pixels(p.vehicles, p.frame, out.grid, what="vehicle")
    out.demands = points_to_pixels(p.demands, p.frame, out.grid, what="demand")
    seen: dict[tuple[int, int], str] = {}
    for name, rc in out.vehicles.items():
        if rc in seen:
            raise GeoError(f"vehicle {name!r} starts on the same pixel {rc} as vehicle {seen[rc]!r}")
        seen[rc] = name
    at: dict[tuple[int, int], str] = {}
    for name, rc in out.demands.items():
        if rc in seen:
            raise GeoError(f"demand {name!r} is on the start pixel {rc} of vehicle {seen[rc]!r}: it is already served")
        if rc in at:
            raise GeoError(f"demand {name!r} is on the same pixel {rc} as demand {at[rc]!r}")
        at[rc] = name
    for what, pts in (("vehicle", out.vehicles), ("demand", out.demands)):
        _point_nodata(job.input.mosaic, pts, what)
    n = len(out.vehicles)
    if len(out.demands) > n:
        raise JobError(
            f"{path}: points: {len(out.demands)} demands but only {n} vehicle{'s' if n > 1 else ''}; each vehicle "
            "serves at most one demand, so a demand would go unserved (add vehicles or remove demands)"
        )
    if job.input.labels is not None and not job.input.label_colors and job.classes:
        _truth_walls(job, job.input.labels, out.grid, {"vehicle": out.vehicles, "demand": out.demands})


def _check_assignment(job: Job, path) -> None:
    """At most MAX_VEHICLES vehicles to assign; a fixed Γ must leave the SGA a τ grid of 2 to MAX_TAUS values
    (Γ = auto is only known after sampling)."""
    from riskflow.assignment import MAX_TAUS, MAX_VEHICLES, tau_count

    a = job.assignment
    n = len(job.points.vehicles) if job.points else 0
    if n > MAX_VEHICLES:
        raise JobError(f"{path}: points.vehicles: {n} vehicles, over the assignment's limit of {MAX_VEHICLES} (its greedy "
                       f"runs once per vehicle for each τ value: minutes beyond it); split them into jobs of at most {MAX_VEHICLES}")
    if a.gamma == "auto":
        return
    if a.delta > a.gamma:
        raise JobError(f"{path}: assignment.delta: {a.delta:g} is larger than assignment.gamma {a.gamma:g}: the τ grid would be just τ = 0")
    n = tau_count(a.delta, a.gamma)
    if n > MAX_TAUS:
        raise JobError(
            f"{path}: assignment.delta: Γ/Δ = {a.gamma:g}/{a.delta:g} gives {n:,} τ values, over the limit of "
            f"{MAX_TAUS:,}; raise assignment.delta"
        )


def check_assignment_samples(job: Job, path, efficiency, vehicle, demand) -> None:
    """Checks that need the sampled efficiencies (run before solving): Γ against the largest reachable f, τ count.

    JobError naming assignment.gamma or assignment.delta; what riskflow.assignment would refuse later.
    """
    from riskflow.assignment import (
        MAX_TAUS,
        Problem,
        check_gamma,
        gamma_auto,
        tau_count,
    )

    a = job.assignment
    p = Problem(efficiency, vehicle, demand, len(job.points.vehicles), len(job.points.demands), a.rounds)
    try:
        check_gamma(p, a.gamma)
    except ValueError as e:
        raise JobError(f"{path}: assignment.{e}") from None
    gamma = gamma_auto(p.E, p.demand, p.n_demands) if a.gamma == "auto" else a.gamma
    n = tau_count(a.delta, gamma)
    if a.solver in ("sga", "heuristic", "default") and n > MAX_TAUS:
        raise JobError(f"{path}: assignment.delta: Γ/Δ = {gamma:g}/{a.delta:g} (Γ from the samples) gives {n:,} τ "
                       f"values, over the limit of {MAX_TAUS:,}; raise assignment.delta")


def check_job(job: Job, path: str | Path, command: str) -> Checked:
    """Run every check that applies to `command`; raise JobError/GeoError/CheckpointError on the first failure."""
    require(job, command, path)
    out = Checked()
    inp = job.input
    if inp is not None and inp.mosaic is not None:
        ng = inp.nominal_grid
        out.grid = read_grid(inp.mosaic, nominal_crs=ng.crs if ng else None, nominal_pixel=ng.pixel_size if ng else None)
        out.scale = _check_mosaic(inp.mosaic, inp.scale)
        if inp.labels is not None:
            truth = read_grid(inp.labels, nominal_crs=ng.crs if ng else None, nominal_pixel=ng.pixel_size if ng else None)
            if truth.shape != out.grid.shape or (not ng and (truth.transform != out.grid.transform or truth.crs != out.grid.crs)):
                raise GeoError(f"{inp.labels}: ground-truth grid ({_describe(truth)}) does not match the mosaic's ({_describe(out.grid)})")
            if inp.label_colors:
                with rasterio.open(inp.labels) as ds:
                    if ds.count < 3:
                        raise GeoError(f"{inp.labels}: input.label_colors needs an RGB colour mask, this has {ds.count} band(s)")
            elif job.classes:
                check_labels_against_classes(inp.labels, len(job.classes))
    if out.grid is not None:
        check_sizes(job, path, out.grid)
    if inp is not None and inp.sparse_labels is not None and out.grid is not None and job.classes:
        out.sparse_labels = check_sparse_labels(job, out.grid)
    if job.points is not None and out.grid is not None:
        _check_points(job, path, out)
    if job.assignment is not None:
        _check_assignment(job, path)
    if (job.sampling.passes or 0) > job.inference.samples and job.inference.uncertainty not in ("mc_dropout", "tta_mc_dropout"):
        raise JobError(f"{path}: sampling.passes: {job.sampling.passes} passes need a stochastic method (inference.uncertainty "
                       f"mc_dropout or tta_mc_dropout); {job.inference.uncertainty} has at most {job.inference.samples} distinct passes")
    if job.model is not None and command in ("infer", "run", "validate"):
        from .model_checks import check_checkpoint, check_device, check_passes

        meta, members = check_checkpoint(job.model.checkpoint, [c.name for c in job.classes] if job.classes else None)
        check_passes(job, path, members)
        if job.inference.adapt == "colour" and job.inference.colour_reference(meta) is None:
            raise JobError(f"{job.model.checkpoint}: inference.adapt: colour needs the training images' colour statistics "
                           "(checkpoint meta 'input_colour' or inference.adapt_reference), which neither gives; "
                           "retrain the model, set inference.adapt_reference or set inference.adapt: none")
        if remote_address(job.scheduler) is None:
            check_device(job, path)
    check_reachable(job.scheduler, path)
    return out


def check_labels_against_classes(path: Path | str, n_classes: int, block: int = 1024) -> None:
    """Ground-truth labels must use only class values of the table (or 255 nodata): every pixel, read block by block.

    The first offending value is named with its pixel; a fractional value (a float raster) is reported as it is,
    not as its truncation.
    """
    allowed = np.zeros(256, bool)
    allowed[:n_classes] = allowed[NODATA_LABEL] = True
    with rasterio.open(path) as ds:
        for win in subdivide(Window(0, 0, ds.width, ds.height), block, block):
            a = read_checked(ds, path, [1], win)[0]  # damaged truth is refused here, before work
            if a.dtype == np.uint8:
                bad = ~allowed[a]
            else:
                whole = np.isfinite(a) & (a == np.round(a)) & (a >= 0) & (a <= 255)
                bad = ~whole
                bad[whole] = ~allowed[a[whole].astype(np.int64)]
            if bad.any():
                r, c = np.argwhere(bad)[0]
                v = a[r, c]
                shown = f"{int(v)}" if np.isfinite(v) and v == np.round(v) else f"{float(v):g}"
                raise GeoError(
                    f"{path}: ground-truth label value {shown} at pixel (row {win.row_off + r}, col {win.col_off + c}) is not in "
                    f"the class table (0..{n_classes - 1}, 255 = nodata)"
                )


def check_sparse_labels(job: Job, grid: Grid):
    """input.sparse_labels burnt onto the mosaic's grid (riskflow.raster.read_sparse_labels refuses what is unusable)."""
    from riskflow.classes import parse_color
    from riskflow.raster import read_sparse_labels

    inp, names = job.input, [c.name for c in job.classes]
    colors = {parse_color(c): names.index(n) for c, n in (inp.label_colors or {}).items()}
    return read_sparse_labels(
        inp.sparse_labels, grid, names, attribute=inp.sparse_labels_attribute, line_width_m=inp.sparse_labels_line_width_m,
        point_radius_m=inp.sparse_labels_point_radius_m, colors=colors or None, min_pixels=job.adapt.min_pixels,
    )  # fmt: skip


def job_inputs(job: Job) -> dict[str, Path | str]:
    """The job's input files by key (what a run only ever reads)."""
    inp, found = job.input, {}
    if inp is not None:
        found.update({"input.mosaic": inp.mosaic, "input.labels": inp.labels, "input.sparse_labels": inp.sparse_labels})
    if job.model is not None:
        found["model.checkpoint"] = job.model.checkpoint
    return {k: v for k, v in found.items() if v is not None}


def folder_owner(out: Path) -> tuple[str, str] | None:
    """(name, job file) of the job whose outputs a run folder holds, from its manifest; None if none says."""
    try:
        manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
        return str(manifest["job"]["name"]), str(manifest.get("job_file", "?"))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def check_run_folder(job: Job, out: Path, force: bool = False) -> None:
    """Inputs are never outputs: no input file may lie inside the run folder, where a run's writes could replace it.
    A run folder holds one job's outputs: one whose manifest names another job is refused (--force replaces them).

    The run writes names that come from the job (figures named after demands, cost maps after λ), so any
    input inside the folder is refused, not only one whose name an output has today.
    """
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise JobError(f"{out}: the run folder (output, or --out) is a file, not a folder")
    owner = folder_owner(out)
    if owner is not None and owner[0] != job.name and not force:
        raise JobError(f"{out}: run folder holds the outputs of another job, {owner[0]!r} ({owner[1]}); give this job "
                       "another output (or --out), or --force to replace them")
    for key, path in job_inputs(job).items():
        local = local_file(path)  # a GDAL archive path reads its local archive; a remote path nothing here
        real = local.resolve() if local is not None else None
        if real is not None and (real == out or out in real.parents):
            raise JobError(
                f"{path}: {key} lies inside the run folder {out}, where the run writes its outputs; "
                "give the job another output (or --out) outside the inputs' folders"
            )
