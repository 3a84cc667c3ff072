"""The sample stage: each candidate path's cost and efficiency under every MC sample (sample s = MC pass s everywhere).

A route is blocked in a sample by the job's rule (sampling.blocking, riskflow.planning.blocking; rules detour
and probability_detour re-route a blocked sample within sampling.detour_m of the route, riskflow.planning.detour). With
sampling.passes S above the inference's T, the tiles the routes cross are rerun with S passes
(workflow.resample), the first T of them samples.tif's; otherwise samples.tif is the sample.
"""

from __future__ import annotations

import time

import numpy as np
import rasterio
from rasterio.windows import Window

from riskflow.assignment import cvar
from riskflow.classes import class_costs
from riskflow.planning import (
    blocked_at,
    detour_costs,
    efficiency,
    footprint_obstacles,
    impassable_probability,
    independent_sample_costs,
    p_blocked,
    probability_obstacles,
    sample_costs,
    sample_field,
    sample_frequencies,
    sample_levels,
    window_margin,
)
from riskflow.seeding import numpy_rng

from ..artefacts import (
    P_IMPASSABLE,
    SAMPLES_TIF,
    PathSamples,
    labels_at,
    load_candidates,
    load_samples,
    path_matrix,
    write_samples,
)
from ..resample import PassWindows, resample
from ..run import Run, Stage


def samples_tif_reader(run: Run, fill: int):
    """read(window) → (T, h, w) labels of samples.tif, `fill` outside the raster."""

    def read(win: Window) -> np.ndarray:
        with rasterio.open(run.dir.file(SAMPLES_TIF)) as ds:
            return ds.read(window=win, boundless=True, fill_value=fill)

    return read


def p_impassable_reader(run: Run):
    """read(window) → (h, w) mean impassable probability: p_impassable.tif where the inference wrote one, else the
    share of the T samples (samples.tif) whose label is impassable; 0 outside the raster."""
    lut = class_costs(run.job.class_specs)
    n = len(run.job.class_specs)
    own = run.dir.file(P_IMPASSABLE)

    def read(win: Window) -> np.ndarray:
        if own.exists():
            with rasterio.open(own) as ds:
                return ds.read(1, window=win, boundless=True, fill_value=0.0)
        with rasterio.open(run.dir.file(SAMPLES_TIF)) as ds:
            p = impassable_probability(sample_frequencies(ds.read(window=win, boundless=True, fill_value=255), n), lut)
        rows = np.arange(win.row_off, win.row_off + win.height)
        cols = np.arange(win.col_off, win.col_off + win.width)
        p[~((rows >= 0) & (rows < ds.height))[:, None] | ~((cols >= 0) & (cols < ds.width))[None, :]] = 0.0
        return p

    return read


def detour_window(read, lut: np.ndarray, radius_px: float, read_p_impassable=None, levels=None, *, shape=None):
    """cost_window(window, samples) → (k, h, w) costs of those samples, +inf where blocked by the footprint rule
    (or, given read_p_impassable and levels, the probability rule), the rule seen with its margin around the
    window (riskflow.planning.detour.detour_costs), at most the raster's `shape`."""
    m = window_margin(radius_px, None if shape is None else max(shape))

    def cost_window(win: Window, idx: np.ndarray) -> np.ndarray:
        grown = Window(win.col_off - m, win.row_off - m, win.width + 2 * m, win.height + 2 * m)
        labels = read(grown)[idx]
        if read_p_impassable is None:
            blocked = footprint_obstacles(labels, lut, radius_px)
        else:
            blocked = probability_obstacles(read_p_impassable(grown), np.asarray(levels)[idx], radius_px)
        inner = (slice(None), slice(m, m + win.height), slice(m, m + win.width))
        return sample_field(labels[inner], blocked[inner], lut)

    return cost_window


def run(run: Run) -> tuple[list[str], dict]:
    job, grid = run.job, run.grid
    cands = load_candidates(run.dir.path).candidates
    lut = class_costs(job.class_specs)
    W, pixels = path_matrix(grid, cands)
    T, S = job.inference.samples, job.sampling.passes or job.inference.samples
    info = {"paths": len(cands), "pixels": int(pixels.size), "blocking": job.sampling.blocking, "resampled_tiles": 0}
    if not cands:
        costs = np.zeros((0, S))
    elif job.planning.path_sampling == "independent":
        at = labels_at(run.dir.file(SAMPLES_TIF), pixels, grid.width)
        rng = numpy_rng(job.seed, "sample", "independent")
        costs = independent_sample_costs(W, at, lut, grid.pixel_size, job.planning.independent_samples, rng)
        info["blocking"] = "any_pixel (independent pixels)"
    else:
        rule, radius_px = run.blocking, run.radius_px
        fill = int(np.argmin(lut))  # the cheapest class: outside the raster is no obstacle
        read = samples_tif_reader(run, fill)
        if S > T:
            t0 = time.perf_counter()
            folder, tiles, computed = resample(run, pixels, S, rule.margin())
            read = PassWindows(folder, tiles, S, fill).read
            info.update(resampled_tiles=len(tiles), resample_seconds=round(time.perf_counter() - t0, 2), tiles_computed=computed)
        extra = {}
        if rule.uses_probability:
            levels = sample_levels(S, numpy_rng(job.seed, "sample", "levels"))
            extra = {"read_p_impassable": p_impassable_reader(run), "levels": levels}
            info["p_impassable"] = P_IMPASSABLE if run.dir.file(P_IMPASSABLE).exists() else f"{SAMPLES_TIF} votes"
        labels, blocked = blocked_at(read, pixels, grid.shape, lut, radius_px, rule.obstacles, block=job.inference.tile, **extra)
        costs = sample_costs(W, labels, lut, grid.pixel_size, blocked)
        if rule.detours:
            t0, searched = time.perf_counter(), int(np.isinf(costs).sum())
            costs = detour_costs(costs, cands, detour_window(read, lut, radius_px, shape=grid.shape, **extra), grid.shape, rule.detour_px,
                                 grid.pixel_size)
            info.update(detour_m=job.sampling.detour_m, detour_searches=searched, detour_seconds=round(time.perf_counter() - t0, 2))
    out = write_samples(run.dir.path, PathSamples(costs, efficiency(costs), p_blocked(costs) if len(cands) else np.zeros(0)))
    return [out], {**info, "samples": int(costs.shape[1])}


def settings(run: Run) -> tuple:
    """The sampling settings; blocking and passes enter only off their neutral value (any_pixel or a zero
    radius; S = T), so run folders whose samples would not change keep their fingerprints."""
    job = run.job
    p = job.planning
    out = (p.path_sampling, p.independent_samples, job.seed)
    if p.path_sampling == "joint" and (job.sampling.blocking == "probability" or (job.sampling.blocking == "footprint" and p.vehicle_radius_m > 0)):
        out += (job.sampling.blocking,)
    if p.path_sampling == "joint" and run.blocking.detours:
        out += (job.sampling.blocking, job.sampling.detour_m)
    if (job.sampling.passes or job.inference.samples) > job.inference.samples:
        out += (job.sampling.passes,)
    return out


def record(run: Run) -> None:
    cands = load_candidates(run.dir.path).candidates
    s = load_samples(run.dir.path)
    for i, c in enumerate(cands):
        e = s.efficiency[i]
        run.rec.json(
            "/sample/path_efficiency",
            {
                "path": c.id, "vehicle": c.vehicle, "demand": c.demand, "lambdas": c.lambdas,
                "p_blocked": float(s.p_blocked[i]), "mean": float(np.mean(e)),
                "cvar": {f"{a:g}": float(cvar(e, a)) for a in run.job.assignment.alphas},
                "efficiency": e.tolist(),
            },
            "riskflow.PathEfficiency",
        )


STAGE = Stage("sample", run, settings, record=record)
