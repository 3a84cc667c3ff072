"""`riskflow run`: synth → truth → infer → cost → plan → sample → assign → evaluate → report.

The driver owns the run folder, the MCAP recorder and progress; each stage's
fan-out (one task per tile, one search per (demand, λ)) is a dask graph run on
the job's scheduler. Stages run in order because each needs all of the one
before it (no cost map before every tile is stitched); a stage is skipped when
manifest.json records the same fingerprint (settings, input hashes, upstream
stages) and its outputs exist.
"""

from __future__ import annotations

import functools
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from rasterio.windows import Window

from riskflow import __version__
from riskflow.classes import class_costs, palette
from riskflow.geo import GeoError, Grid
from riskflow.tiling import thumbnail_factor, tile_grid

from . import infer as infer_mod
from .checks import Checked, check_job
from .job import Job, JobError
from .memory import peak_rss_mb, release_free_heap
from .progress import Progress
from .rundir import RunDir, file_hash, fingerprint, write_json
from .schedulers import Scheduler

STAGES = ["synth", "truth", "infer", "cost", "plan", "sample", "assign", "evaluate", "report"]
BLOCK = 1024  # pixels a side of the windows that whole-raster stages work through (memory ∝ BLOCK², not mosaic)


def blocks(grid: Grid, size: int = BLOCK):
    """Windows of at most size × size covering the grid, row-major."""
    for r0 in range(0, grid.height, size):
        for c0 in range(0, grid.width, size):
            yield Window(c0, r0, min(size, grid.width - c0), min(size, grid.height - r0))


class _NoRecord:
    """Stands in for the recorder when the job turns MCAP off: every call does nothing."""

    def __getattr__(self, name):
        return lambda *a, **k: None


@dataclass
class Run:
    """The state the driver threads through the stages of one run."""

    job: Job
    job_path: Path
    dir: RunDir
    sched: Scheduler
    progress: Progress
    rec: Any
    checked: Checked = field(default_factory=Checked)
    fps: dict[str, str] = field(default_factory=dict)
    hashes: dict[str, str] = field(default_factory=dict)

    @property
    def mosaic(self) -> Path:
        if self.job.input.synth is not None:
            return self.dir.file("scene/image.tif")
        return self.job.input.mosaic

    @property
    def labels(self) -> Path | None:
        if self.job.input.synth is not None:
            return self.dir.file("scene/labels.tif")
        if self.job.input.label_colors:
            return self.dir.file("truth/labels.tif")
        return self.job.input.labels

    @property
    def grid(self) -> Grid:
        return self.checked.grid

    def lam_name(self, lam: float) -> str:
        return f"cost/cost_lambda_{lam:g}.tif"


# --- helpers -----------------------------------------------------------------


def scene_job(job: Job, run_dir: RunDir) -> Job:
    """The job with a synthetic input replaced by the scene files its synth stage writes in the run folder."""
    if job.input is None or job.input.synth is None:
        return job
    scene = {"mosaic": run_dir.file("scene/image.tif"), "labels": run_dir.file("scene/labels.tif"), "synth": None}
    return job.model_copy(update={"input": job.input.model_copy(update=scene)})


def _hash(run: Run, path: Path | None) -> str | None:
    if path is None:
        return None
    key = str(path)
    if key not in run.hashes:
        run.hashes[key] = file_hash(path)
    return run.hashes[key]


def _section(obj) -> Any:
    return obj.model_dump(mode="json") if obj is not None else None


# --- stages ------------------------------------------------------------------


def stage_synth(run: Run) -> tuple[list[str], dict]:
    from riskflow.synth import write_scene

    s = run.job.input.synth
    files = write_scene(run.dir.file("scene"), s.width, s.height, s.seed, shift=s.shift)
    outs = ["scene/image.tif", "scene/labels.tif"] + (["scene/shift_mask.tif"] if files.shift_mask else [])
    return outs, {"width": s.width, "height": s.height}


def stage_truth(run: Run) -> tuple[list[str], dict]:
    """Decode a colour-mask ground truth into a label GeoTIFF on the mosaic's grid (unknown colours → 255)."""
    from riskflow.classes import colormap, parse_color
    from riskflow.datasets import decode_color_mask

    from .rundir import atomic_path

    job, grid = run.job, run.grid
    names = [c.name for c in job.classes]
    table = {parse_color(c): names.index(n) for c, n in job.input.label_colors.items()}
    out = run.dir.file("truth/labels.tif")
    out.parent.mkdir(parents=True, exist_ok=True)
    unknown = 0
    with atomic_path(out) as tmp, rasterio.open(job.input.labels) as src:
        with rasterio.open(
            tmp, "w", driver="GTiff", width=grid.width, height=grid.height, count=1, dtype="uint8", nodata=255,
            crs=grid.crs, transform=grid.transform, tiled=True, compress="deflate",
        ) as dst:
            for win in blocks(grid):
                labels, n = decode_color_mask(np.moveaxis(src.read([1, 2, 3], window=win), 0, -1), table)
                unknown += n
                dst.write(labels[None], window=win)
            dst.write_colormap(1, colormap(job.class_specs))
            dst.update_tags(**_grid_tags(run), riskflow_source=str(job.input.labels))
    if unknown:
        run.rec.log("truth", "warning", f"{unknown} ground-truth pixels of undocumented colours are ignored")
    return ["truth/labels.tif"], {"unknown_color_pixels": unknown}


def stage_infer(run: Run) -> tuple[list[str], dict]:
    job, grid = run.job, run.grid
    inf = job.inference
    tiles = tile_grid(grid.height, grid.width, inf.tile, inf.halo)
    tile_dir = run.dir.file("tiles")
    stamp = tile_dir / "FINGERPRINT"
    if stamp.exists() and stamp.read_text() != run.fps["infer"]:
        for p in tile_dir.glob("*.npz"):
            p.unlink()
    tile_dir.mkdir(parents=True, exist_ok=True)
    stamp.write_text(run.fps["infer"])
    device = infer_mod.resolve_device(job.model.device)
    chunk = inf.samples if device == "cuda" else inf.chunk
    spec = infer_mod.InferSpec(
        mosaic=str(run.mosaic),
        labels=str(run.labels) if run.labels else None,
        checkpoint=str(job.model.checkpoint),
        class_names=tuple(c.name for c in job.classes),
        samples=inf.samples,
        chunk=chunk,
        seed=job.seed,
        device=device,
        precision=job.model.precision,
        tile_dir=str(tile_dir),
        height=grid.height,
        width=grid.width,
        preview_px=64,
        thumb_factor=thumbnail_factor(grid.height, grid.width, infer_mod.MOSAIC_PREVIEW_PX),
        scale=run.checked.scale,
    )
    done = [t for t in tiles if infer_mod.tile_path(tile_dir, t).exists()]
    todo = [t for t in tiles if not infer_mod.tile_path(tile_dir, t).exists()]
    core_mp = grid.width * grid.height / 1e6
    run.progress.start("infer", len(tiles), unit="tile", done=len(done))
    run.rec.log("infer", "info", f"{len(tiles)} tiles ({len(done)} already done), T={inf.samples}, device {device}")
    # label thumbnails for the record from up to tile_previews tiles spread evenly over those computed now
    n_previews = min(job.record.tile_previews, len(todo)) if job.record.mcap else 0
    with_preview = set(np.linspace(0, len(todo) - 1, n_previews).round().astype(int).tolist()) if n_previews else set()
    pal = palette(job.class_specs)
    t0 = time.perf_counter()

    def on_done(i: int, result: dict) -> None:
        run.progress.advance(fresh=not result.get("cached"))
        run.rec.json("/infer/tiles", {k: v for k, v in result.items() if k != "preview"}, "riskflow.TileDone")
        if "preview" in result:
            run.rec.image("/infer/tile_preview", pal[result["preview"]][..., :3], max_px=spec.preview_px, fmt="png")

    resources = {"GPU": 1} if device == "cuda" and run.sched.distributed else None
    run.sched.map(
        infer_mod.infer_tile, [(spec, t, i in with_preview) for i, t in enumerate(todo)], on_done=on_done, name="infer-tile", resources=resources
    )
    run.progress.finish()
    seconds = time.perf_counter() - t0
    release_free_heap()  # the worker threads' arenas, before assembly allocates in the main thread
    run.progress.say(f"infer: stitching {len(tiles)} tiles into COGs")
    names = infer_mod.assemble(
        tiles,
        tile_dir,
        run.dir.path,
        mosaic=run.mosaic,
        grid_crs=grid.crs,
        grid_transform=grid.transform,
        samples=inf.samples,
        classes=job.class_specs,
        with_nll=run.labels is not None,
        thumb_factor=spec.thumb_factor,
        extra_tags=_grid_tags(run),
    )
    return names, {
        "tiles": len(tiles),
        "tiles_computed": len(todo),
        "tiles_resumed": len(done),
        "megapixels": round(core_mp, 3),
        "mp_per_s": round(core_mp * len(todo) / max(len(tiles), 1) / seconds, 4) if todo else None,
        "device": device,
    }


def _grid_tags(run: Run) -> dict[str, str]:
    if run.grid.nominal:
        return {"riskflow_grid": "NOMINAL grid: not a real location; pixel size is nominal"}
    return {}


def _write_float_raster(path: Path, grid: Grid, fill: Callable[[Window], np.ndarray]) -> None:
    """Write a float32 COG strip by strip from fill(window)."""
    from riskflow.atomic import writing

    from .rundir import atomic_path

    work = path.with_name(f".{path.stem}.strips.tif")
    path.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.Env(**infer_mod.GDAL_ENV), writing(work):
        with rasterio.open(
            work, "w", driver="GTiff", width=grid.width, height=grid.height, count=1, dtype="float32",
            crs=grid.crs, transform=grid.transform, tiled=True, blockxsize=256, blockysize=256,
            compress="deflate", predictor=3, bigtiff="IF_SAFER", num_threads="ALL_CPUS",
        ) as dst:
            for win in blocks(grid):
                dst.write(fill(win)[None], window=win)
        with atomic_path(path) as tmp:
            rasterio.shutil.copy(work, tmp, driver="COG", compress="DEFLATE", predictor="YES",
                                 overview_resampling="average", bigtiff="IF_SAFER", num_threads="ALL_CPUS")
    work.unlink()


def stage_cost(run: Run) -> tuple[list[str], dict]:
    """Ĉ = C(label) + λ·Var per λ, obstacles inflated by the vehicle radius, as float32 COGs."""
    from riskflow.cost import inflate_obstacles, risk_cost

    job, grid = run.job, run.grid
    lut = class_costs(job.class_specs)
    radius_px = job.planning.vehicle_radius_m / grid.pixel_size
    halo = int(math.ceil(radius_px)) + 1
    outs = []
    for lam in job.planning.lambdas:
        def fill(win: Window, lam=lam) -> np.ndarray:
            # read with a halo of the inflation radius so obstacles just outside the window still inflate into it
            big = Window(win.col_off - halo, win.row_off - halo, win.width + 2 * halo, win.height + 2 * halo)
            with rasterio.open(run.dir.file("label.tif")) as ds:
                label = ds.read(1, window=big, boundless=True, fill_value=255)
            with rasterio.open(run.dir.file("variance.tif")) as ds:
                var = ds.read(1, window=big, boundless=True, fill_value=np.nan)
            c = risk_cost(label, var, lut, lam)
            rows = np.arange(big.row_off, big.row_off + big.height)
            cols = np.arange(big.col_off, big.col_off + big.width)
            outside = ~((rows >= 0) & (rows < grid.height))[:, None] | ~((cols >= 0) & (cols < grid.width))[None, :]
            c[outside] = 1.0  # the raster's border is not an obstacle
            c = inflate_obstacles(c, radius_px)
            return c[halo : halo + int(win.height), halo : halo + int(win.width)]

        name = run.lam_name(lam)
        _write_float_raster(run.dir.file(name), grid, fill)
        outs.append(name)
    return outs, {"lambdas": job.planning.lambdas, "vehicle_radius_px": radius_px}


def read_cost_window(path: str, window: Window) -> np.ndarray:
    """Top-level (picklable) cost reader for corridor searches in worker processes."""
    with rasterio.open(path) as ds:
        return ds.read(1, window=window).astype(np.float64)


def plan_search(cost_path: str, shape: tuple[int, int], demand_rc, starts: dict, margin_px: int, coarsen: int):
    """One search per (demand, λ): all vehicles to the demand inside a corridor window."""
    from riskflow.cost import coarse_to_fine_path
    from riskflow.cost import coarsen as coarsen_cost
    from riskflow.planning import PathResult, search_demand_windowed

    read = functools.partial(read_cost_window, cost_path)
    if coarsen == 1:
        return search_demand_windowed(read, shape, demand_rc, starts, margin_px)
    f = coarsen
    cshape = (-(-shape[0] // f), -(-shape[1] // f))

    def read_coarse(win: Window) -> np.ndarray:
        fine = Window(win.col_off * f, win.row_off * f, win.width * f, win.height * f)
        with rasterio.open(cost_path) as ds:
            a = ds.read(1, window=fine, boundless=True, fill_value=np.inf).astype(np.float64)
        return coarsen_cost(a, f)

    cd = (demand_rc[0] // f, demand_rc[1] // f)
    cs = {k: (v[0] // f, v[1] // f) for k, v in starts.items()}
    coarse = search_demand_windowed(read_coarse, cshape, cd, cs, max(1, margin_px // f))
    out = {}
    for k, p in coarse.items():
        if p is None:
            out[k] = None
            continue
        rows, cols = coarse_to_fine_path(p.rows, p.cols, f, shape, start_rc=starts[k], end_rc=tuple(demand_rc))
        out[k] = PathResult(rows, cols, p.cost * f)
    return out


def stage_plan(run: Run) -> tuple[list[str], dict]:
    from riskflow.planning import merge_candidates, snap_to_passable

    job, grid = run.job, run.grid
    radius_px = job.points.snap_radius_m / grid.pixel_size
    first = run.dir.file(run.lam_name(job.planning.lambdas[0]))
    snapped: dict[str, dict] = {}
    points: dict[str, dict[str, tuple[int, int]]] = {"vehicles": {}, "demands": {}}
    k = int(math.ceil(radius_px)) + 1
    with rasterio.open(first) as ds:
        for kind, pts in (("vehicles", run.checked.vehicles), ("demands", run.checked.demands)):
            for name, (r, c) in pts.items():
                win = Window(c - k, r - k, 2 * k + 1, 2 * k + 1)
                block = ds.read(1, window=win, boundless=True, fill_value=np.inf)
                try:
                    (rr, cc), moved = snap_to_passable(block, (k, k), radius_px, name=name)
                except ValueError:
                    raise GeoError(
                        f"{kind[:-1]} {name!r} at pixel (row {r}, col {c}) is on an impassable cell with no "
                        f"passable cell within points.snap_radius_m = {job.points.snap_radius_m} m"
                    ) from None
                points[kind][name] = (r + rr - k, c + cc - k)
                if moved:
                    snapped[name] = {"from": [r, c], "to": list(points[kind][name]), "moved_m": moved * grid.pixel_size}
                    run.rec.log("plan", "warning", f"{name} snapped {moved * grid.pixel_size:.2f} m to a passable cell")
    margin = int(job.planning.corridor_margin_m / grid.pixel_size)
    items, keys = [], []
    for lam in job.planning.lambdas:
        for d, drc in points["demands"].items():
            items.append((str(run.dir.file(run.lam_name(lam))), grid.shape, drc, points["vehicles"], margin, job.planning.coarsen))
            keys.append((lam, d))
    run.progress.start("plan", len(items), unit="search")
    results = run.sched.map(plan_search, items, on_done=lambda i, r: run.progress.advance(), name="plan-search", gil_heavy=True)
    run.progress.finish()
    per_lambda: dict[float, dict[str, dict]] = {}
    for (lam, d), res in zip(keys, results):
        per_lambda.setdefault(lam, {})[d] = res
    candidates, unreachable = merge_candidates(per_lambda)
    data = {
        "points": {k: {n: list(v) for n, v in pts.items()} for k, pts in points.items()},
        "snapped": snapped,
        "unreachable": [{"vehicle": v, "demand": d, "lambda": lam} for v, d, lam in unreachable],
        "candidates": [
            {
                "id": f"p{i}",
                "vehicle": c.vehicle,
                "demand": c.demand,
                "lambdas": list(c.lambdas),
                "predicted_cost_m": {f"{lam:g}": cost * grid.pixel_size for lam, cost in c.predicted_cost.items()},
                "length_m": c.length_m(grid.pixel_size),
                "rows": c.rows.tolist(),
                "cols": c.cols.tolist(),
            }
            for i, c in enumerate(candidates)
        ],
    }
    write_json(run.dir.file("plan/candidates.json"), data)
    for u in data["unreachable"]:
        run.rec.log("plan", "warning", f"no path from {u['vehicle']} to {u['demand']} at λ={u['lambda']:g}")
    return ["plan/candidates.json"], {"candidates": len(candidates), "unreachable": len(unreachable), "searches": len(items)}


def load_candidates(run: Run) -> dict:
    return json.loads(run.dir.file("plan/candidates.json").read_text())


def labels_at(path: Path, pixels: np.ndarray, width: int, block: int = 512) -> np.ndarray:
    """(bands, N) values of a raster at flat pixel indices, read block by block (memory ∝ block, not mosaic)."""
    rows, cols = pixels // width, pixels % width
    with rasterio.open(path) as ds:
        out = np.empty((ds.count, pixels.size), dtype=ds.dtypes[0])
        keys = (rows // block) * (ds.width // block + 1) + cols // block
        order = np.argsort(keys, kind="stable")
        bounds = np.flatnonzero(np.diff(keys[order])) + 1
        for group in np.split(order, bounds):
            if group.size == 0:
                continue
            r0, c0 = (rows[group[0]] // block) * block, (cols[group[0]] // block) * block
            win = Window(c0, r0, min(block, ds.width - c0), min(block, ds.height - r0))
            a = ds.read(window=win)
            out[:, group] = a[:, rows[group] - r0, cols[group] - c0]
    return out


def path_matrix(run: Run, cands: list[dict]):
    from riskflow.path_samples import path_weights

    paths = [(np.asarray(c["rows"]), np.asarray(c["cols"])) for c in cands]
    return path_weights(paths, run.grid.shape)


def stage_sample(run: Run) -> tuple[list[str], dict]:
    from riskflow.path_samples import (
        efficiency,
        independent_sample_costs,
        p_blocked,
        sample_costs,
    )
    from riskflow.seeding import numpy_rng

    job, grid = run.job, run.grid
    cands = load_candidates(run)["candidates"]
    lut = class_costs(job.class_specs)
    W, pixels = path_matrix(run, cands)
    if cands:
        at = labels_at(run.dir.file("samples.tif"), pixels, grid.width)
        if job.planning.path_sampling == "joint":
            costs = sample_costs(W, at, lut, grid.pixel_size)
        else:
            rng = numpy_rng(job.seed, "sample", "independent")
            costs = independent_sample_costs(W, at, lut, grid.pixel_size, job.planning.independent_samples, rng)
    else:
        costs = np.zeros((0, job.inference.samples))
    eff = efficiency(costs)
    from .rundir import atomic_path

    with atomic_path(run.dir.file("plan/samples.npz")) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, cost_m=costs, efficiency=eff, p_blocked=p_blocked(costs) if len(cands) else np.zeros(0))
    return ["plan/samples.npz"], {"paths": len(cands), "samples": int(costs.shape[1]), "pixels": int(pixels.size)}


def load_samples(run: Run) -> dict[str, np.ndarray]:
    with np.load(run.dir.file("plan/samples.npz")) as z:
        return {k: z[k] for k in z.files}


def stage_assign(run: Run) -> tuple[list[str], dict]:
    from riskflow.assignment import gamma_auto, sweep

    job = run.job
    a = job.assignment
    cands = load_candidates(run)["candidates"]
    E = load_samples(run)["efficiency"]
    vehicles = list(job.points.vehicles)
    demands = list(job.points.demands)
    veh = np.array([vehicles.index(c["vehicle"]) for c in cands], dtype=np.int64)
    dem = np.array([demands.index(c["demand"]) for c in cands], dtype=np.int64)
    gamma = gamma_auto(E, dem, len(demands)) if a.gamma == "auto" else a.gamma
    results = []
    solved = sweep(E, veh, dem, len(vehicles), len(demands), a.alphas, a.delta, gamma, rounds=a.rounds, solver=a.solver)
    for alpha in a.alphas:
        res = solved[float(alpha)]
        chosen = [cands[k] for k in res.selected]
        results.append(
            {
                "alpha": alpha,
                "solver": res.solver,
                "tau": res.tau,
                "cvar": res.cvar,
                "h_grid": res.h_grid,
                "mean": res.mean,
                "assignment": [
                    {"vehicle": c["vehicle"], "demand": c["demand"], "path": c["id"], "lambdas": c["lambdas"]}
                    for c in chosen
                ],
                "f_samples": res.f.tolist(),
            }
        )
    write_json(run.dir.file("assignment.json"), {"gamma": gamma, "delta": a.delta, "rounds": a.rounds, "alphas": results})
    lines = ["alpha,vehicle,demand,path,lambdas,cvar_total,mean_total"]
    for r in results:
        for s in r["assignment"]:
            lams = " ".join(f"{x:g}" for x in s["lambdas"])
            lines.append(f"{r['alpha']:g},{s['vehicle']},{s['demand']},{s['path']},{lams},{r['cvar']:.6g},{r['mean']:.6g}")
    from .rundir import write_text

    write_text(run.dir.file("assignment.csv"), "\n".join(lines) + "\n")
    return ["assignment.json", "assignment.csv"], {"alphas": a.alphas, "gamma": gamma}


def stage_evaluate(run: Run) -> tuple[list[str], dict]:
    from .evaluate import evaluate

    report = evaluate(run)
    write_json(run.dir.file("evaluation.json"), report)
    return ["evaluation.json"], {"miou": report["segmentation"]["miou"]}


def stage_report(run: Run) -> tuple[list[str], dict]:
    from .report import write_report

    outs = write_report(run)
    return outs, {"files": len(outs)}


STAGE_FUNCS = {
    "synth": stage_synth,
    "truth": stage_truth,
    "infer": stage_infer,
    "cost": stage_cost,
    "plan": stage_plan,
    "sample": stage_sample,
    "assign": stage_assign,
    "evaluate": stage_evaluate,
    "report": stage_report,
}


def stage_fingerprints(run: Run, stages: list[str]) -> None:
    """Fingerprint every stage from its settings, input hashes and upstream fingerprints."""
    job = run.job
    code = __version__
    fps = run.fps
    up = ""
    if stages and STAGES.index(stages[0]) > STAGES.index("infer"):
        # Planning alone (`riskflow plan`): inference rasters made earlier are its input.
        rec = run.dir.manifest["stages"].get("infer")
        if rec and run.dir.is_done("infer", rec["fingerprint"]):
            up = rec["fingerprint"]
        else:
            missing = [n for n in ("label.tif", "variance.tif", "samples.tif") if not run.dir.file(n).exists()]
            if missing:
                raise JobError(f"{run.dir.path}: {missing[0]} not found; run `riskflow infer` into this folder first")
            up = fingerprint("rasters", *(_hash(run, run.dir.file(n)) for n in ("label.tif", "variance.tif", "samples.tif")))
    for s in stages:
        if s == "synth":
            parts = (_section(job.input.synth),)
        elif s == "truth":
            parts = (_hash(run, job.input.labels), job.input.label_colors, [c.name for c in job.classes])
        elif s == "infer":
            parts = (
                _hash(run, run.mosaic),
                _hash(run, run.labels),
                _hash(run, job.model.checkpoint),
                _section(job.inference),
                job.seed,
                [c.name for c in job.classes],
                infer_mod.resolve_device(job.model.device),
                job.model.precision,
                _section(job.input.nominal_grid),
                run.checked.scale,
            )
        elif s == "cost":
            parts = ([c.cost for c in job.class_specs], job.planning.lambdas, job.planning.vehicle_radius_m)
        elif s == "plan":
            parts = (_section(job.points), job.planning.corridor_margin_m, job.planning.coarsen)
        elif s == "sample":
            parts = (job.planning.path_sampling, job.planning.independent_samples, job.seed)
        elif s == "assign":
            parts = (_section(job.assignment),)
        elif s == "evaluate":
            parts = (_hash(run, run.labels),)
        else:
            parts = (_section(job.record), job.name)
        fps[s] = fingerprint(s, code, up, *parts)
        up = fps[s]


def planned_stages(job: Job, labels: Path | None, only: list[str] | None = None) -> list[str]:
    stages = [s for s in STAGES if not (s == "synth" and job.input.synth is None) and not (s == "truth" and not job.input.label_colors)]
    if labels is None:
        stages.remove("evaluate")
    if only is not None:
        stages = [s for s in stages if s in only]
    return stages


def run_job(
    job: Job,
    job_path: Path,
    out: Path,
    *,
    force: bool = False,
    from_stage: str | None = None,
    quiet: bool = False,
    only: list[str] | None = None,
) -> dict:
    """Run (or resume) a job into run folder `out`; returns the manifest."""
    from riskflow.recording import Recorder

    # Everything that can be checked before work starts is checked here (synthetic inputs after synth).
    command = "run" if only is None else ("infer" if "infer" in only else "plan")
    checked = check_job(job, job_path, command) if job.input.synth is None else Checked()
    run_dir = RunDir(out)
    run_dir.remove_temporaries()  # a killed run's half-written files (a COG being finished can be gigabytes)
    progress = Progress(run_dir.file("run.log"), quiet=quiet)
    stages_all = planned_stages(job, job.input.labels if job.input.synth is None else Path("scene/labels.tif"), only)
    if from_stage is not None and from_stage not in stages_all:
        raise JobError(f"--from {from_stage}: not a stage of this job (stages: {', '.join(stages_all)})")
    # `riskflow run` records to run.mcap; `infer` and `plan` alone to infer.mcap / plan.mcap.
    rec_cm = Recorder(run_dir.file(f"{command}.mcap")) if job.record.mcap else None
    rec = rec_cm if rec_cm is not None else _NoRecord()
    if rec_cm is not None:
        rec_cm.install_sigterm()
    with Scheduler(job.scheduler) as sched:
        run = Run(job, job_path, run_dir, sched, progress, rec, checked)
        try:
            _record_job(run)
            if sched.dashboard:
                progress.say(f"dask dashboard: {sched.dashboard}")
                progress.event(event="dashboard", url=sched.dashboard)
            rerun = force
            for stage in stages_all:
                if stage != "synth" and run.checked.grid is None:
                    run.checked = check_job(scene_job(job, run_dir), job_path, command)
                stage_fingerprints(run, stages_all[: stages_all.index(stage) + 1])
                fp = run.fps[stage]
                if stage == from_stage:
                    rerun = True
                if not rerun and run_dir.is_done(stage, fp):
                    progress.event(event="skip", stage=stage)
                    progress.say(f"{stage}: up to date, skipped")
                    rec.log(stage, "info", "up to date, skipped")
                    _record_outputs(run, stage)
                    continue
                if rerun:
                    run_dir.forget(stage)
                    if stage == "infer":  # --force / --from recompute every tile, not only the stitching
                        shutil.rmtree(run_dir.file("tiles"), ignore_errors=True)
                progress.event(event="start", stage=stage)
                rec.stage_start(stage)
                t0 = time.perf_counter()
                outputs, info = STAGE_FUNCS[stage](run)
                seconds = time.perf_counter() - t0
                release_free_heap()
                info["peak_rss_mb"] = peak_rss_mb()
                run_dir.mark_done(stage, fp, outputs, seconds, **info)
                if stage == "infer":  # the stitched COGs are now the durable record
                    shutil.rmtree(run_dir.file("tiles"), ignore_errors=True)
                rec.stage_end(stage, seconds, **{k: v for k, v in info.items() if np.isscalar(v)})
                progress.event(event="end", stage=stage, seconds=round(seconds, 3), **info)
                progress.say(f"{stage}: done in {seconds:.1f} s")
                _record_outputs(run, stage)
                rec.flush()
            run_dir.manifest.update(_provenance(run))
            run_dir.save()
            rec.attachment("manifest.json", json.dumps(run_dir.manifest, indent=2, default=str).encode(), "application/json")
            rec.metadata("manifest", {k: f"{v['seconds']} s, fingerprint {v['fingerprint']}" for k, v in run_dir.manifest["stages"].items()})
        finally:
            progress.finish()
            if rec_cm is not None:
                rec_cm.close()
    return run_dir.manifest


def _provenance(run: Run) -> dict:
    import platform
    from importlib.metadata import PackageNotFoundError, version

    pkgs = {}
    for p in ("riskflow", "numpy", "torch", "rasterio", "dask", "distributed", "scikit-image", "scipy", "foxglove-sdk", "mcap"):
        try:
            pkgs[p] = version(p)
        except PackageNotFoundError:
            pkgs[p] = None
    return {
        "job": run.job.model_dump(mode="json"),
        "job_file": str(run.job_path),
        "inputs": {k: v for k, v in run.hashes.items()},
        "packages": pkgs,
        "python": platform.python_version(),
        "scheduler": run.sched.name,
        "grid": {
            "crs": run.grid.crs.to_wkt() if run.grid and run.grid.crs else None,
            "transform": list(run.grid.transform)[:6] if run.grid else None,
            "nominal": bool(run.grid and run.grid.nominal),
        },
    }


def _record_job(run: Run) -> None:
    text = run.job_path.read_text(encoding="utf-8")
    run.rec.attachment("job.yaml", text.encode(), "application/yaml")
    resolved = run.job.model_dump(mode="json")
    run.rec.attachment("job.resolved.json", json.dumps(resolved, indent=2).encode(), "application/json")
    run.rec.metadata("job", {"name": run.job.name, "seed": str(run.job.seed), "file": str(run.job_path)})


def _record_outputs(run: Run, stage: str) -> None:
    """Publish what a stage made (or found up to date) to the MCAP record, downsampled."""
    from .record import record_stage_outputs

    record_stage_outputs(run, stage)
