"""Typed readers and writers of the run folder's files.

Stages hand each other files, not memory: plan/candidates.json,
plan/samples.npz, assignment.json and evaluation.json are parsed here into
dataclasses once per call site; rasters are read and written window by window
(memory ∝ the window, not the mosaic) with the creation options of
riskflow.raster.geotiff.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
import rasterio.shutil
import shapely
from affine import Affine
from rasterio.windows import Window, subdivide

from riskflow import planning  # lazy: path_weights (scipy.sparse) loads when the planning half needs it
from riskflow.raster import (
    Grid,
    atomic_path,
    cog_options,
    gtiff_options,
    thumbnail_factor,
    writing,
)
from riskflow.reporting import format_lambdas, paths_geojson, point_row

from .rundir import write_json

BLOCK = 1024  # pixels a side of the windows that whole-raster stages work through (memory ∝ BLOCK², not mosaic)
# per task; the driver's own writes compress on every core. rasterio.Env hands an integer GDAL_CACHEMAX to
# GDALSetCacheMax64, in bytes (not MB as the environment variable): 128 alone meant a 128-byte block cache
GDAL_ENV = {"GDAL_CACHEMAX": 128 << 20, "GDAL_NUM_THREADS": 1}
ALL_CORES = {"num_threads": "ALL_CPUS"}  # stitching and cost maps run in the driver, which is idle otherwise

# The run folder's files, each named once here (README, "The run folder"): what every stage reads and writes.
LABEL = "label.tif"
VARIANCE = "variance.tif"
SAMPLES_TIF = "samples.tif"
P_IMPASSABLE = "p_impassable.tif"
NOVELTY = "novelty.tif"  # only from a checkpoint with novelty statistics
FALLBACK_COST = "cost/cost_fallback.tif"  # the fallback routes' map (riskflow.planning.fallback)
MOSAIC_PREVIEW = "mosaic_preview.tif"
CANDIDATES = "plan/candidates.json"
SAMPLES = "plan/samples.npz"
ASSIGNMENT = "assignment.json"
EVALUATION = "evaluation.json"
ADAPTED = "model/adapted.pt"  # the adapt stage's fine-tuned checkpoint, which infer then runs


# --- rasters -----------------------------------------------------------------


def blocks(grid: Grid, size: int = BLOCK) -> Iterator[Window]:
    """Windows of at most size × size covering the grid, row-major."""
    return iter(subdivide(Window(0, 0, grid.width, grid.height), size, size))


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


def write_float_cog(path: Path, grid: Grid, fill: Callable[[Window], np.ndarray], nodata: float | None = None, tags: dict | None = None) -> None:
    """Write a float32 COG block by block from fill(window), through a tiled working GeoTIFF (nodata and tags as given)."""
    work = path.with_name(f".{path.stem}.strips.tif")
    path.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.Env(**GDAL_ENV), writing(work):
        with rasterio.open(work, "w", width=grid.width, height=grid.height, count=1, crs=grid.crs, transform=grid.transform,
                           nodata=nodata, **gtiff_options("float32"), **ALL_CORES) as dst:  # fmt: skip
            dst.update_tags(**(tags or {}))
            for win in blocks(grid):
                dst.write(fill(win)[None], window=win)
        with atomic_path(path) as tmp:
            rasterio.shutil.copy(work, tmp, **cog_options("average"), **ALL_CORES)
    work.unlink()


def decimated(path: Path, max_px: int, band: int | None = 1) -> tuple[np.ndarray, Affine]:
    """A band (or all bands) read through the COG overviews at most max_px a side, and the transform of that grid."""
    with rasterio.open(path) as ds:
        f = thumbnail_factor(ds.height, ds.width, max_px)
        h, w = max(1, ds.height // f), max(1, ds.width // f)
        a = ds.read(band, out_shape=(h, w))
        return a, ds.transform @ Affine.scale(ds.width / w, ds.height / h)


# --- plan/candidates.json ----------------------------------------------------


@dataclass(frozen=True)
class CandidatePath:
    """One candidate path: a least-cost route from a vehicle to a demand at one or more λ."""

    id: str
    vehicle: str
    demand: str
    lambdas: list[float]
    predicted_cost_m: dict[str, float]  # by λ as "%g"
    length_m: float
    rows: list[int]
    cols: list[int]
    # a fallback route (planning.fallback) across predicted-impassable ground:
    # {impassable_m, mean_p_impassable, at (row, col), at_xy (map x, y), crossed_class}
    fallback: dict | None = None


@dataclass(frozen=True)
class Candidates:
    """The plan stage's output: snapped points, candidate paths and the pairs with no path."""

    points: dict[str, dict[str, list[int]]]  # "vehicles" / "demands" → name → (row, col)
    snapped: dict[str, dict]
    unreachable: list[dict]
    candidates: list[CandidatePath]


def values_along(path: Path, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """A raster's first band at a path's cells, read in the path's bounding window."""
    r0, c0 = int(rows.min()), int(cols.min())
    with rasterio.open(path) as ds:
        a = ds.read(1, window=Window(c0, r0, int(cols.max()) - c0 + 1, int(rows.max()) - r0 + 1))
    return a[rows - r0, cols - c0]


def write_candidates(run_dir: Path, plan: Candidates) -> str:
    write_json(run_dir / CANDIDATES, asdict(plan))
    return CANDIDATES


def load_candidates(run_dir: Path) -> Candidates:
    d = json.loads((run_dir / CANDIDATES).read_text())
    return Candidates(d["points"], d["snapped"], d["unreachable"], [CandidatePath(**c) for c in d["candidates"]])


def path_matrix(grid: Grid, paths: list[CandidatePath]):
    """The sparse (paths × pixels) step-weight matrix of the candidates and the pixels it touches."""
    return planning.path_weights([(np.asarray(c.rows), np.asarray(c.cols)) for c in paths], grid.shape)


# --- plan/samples.npz --------------------------------------------------------


@dataclass(frozen=True)
class PathSamples:
    """Per path × MC sample: cost (m) and efficiency (1000 / cost, 0 = blocked); P(blocked) per path."""

    cost_m: np.ndarray
    efficiency: np.ndarray
    p_blocked: np.ndarray


def write_samples(run_dir: Path, s: PathSamples) -> str:
    with atomic_path(run_dir / SAMPLES) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, cost_m=s.cost_m, efficiency=s.efficiency, p_blocked=s.p_blocked)
    return SAMPLES


def load_samples(run_dir: Path) -> PathSamples:
    with np.load(run_dir / SAMPLES) as z:
        return PathSamples(z["cost_m"], z["efficiency"], z["p_blocked"])


# --- assignment.json ---------------------------------------------------------


@dataclass(frozen=True)
class AlphaAssignment:
    """The assignment chosen for one α: its paths, τ, CVaR, mean and total efficiency per MC sample."""

    alpha: float
    solver: str
    tau: float
    cvar: float
    h_grid: Any
    mean: float
    assignment: list[dict]  # {vehicle, demand, path, lambdas}, in the job's vehicle order
    f_samples: list[float]
    tau_grid: float | None = None  # the SGA's own grid τ (None unless solver is sga)
    optimal: bool = False
    bound: float | None = None  # upper bound on the optimal CVaR_α (None where unknown)
    gap: float | None = None  # (bound − cvar) / bound
    certificate: str = ""  # "optimal" / "within x% of optimal (bound b)"
    tail_samples: float = 0.0  # α·S: how many samples CVaR_α averages
    warning: str | None = None  # set when α·S < 5
    tie_break: dict | None = None  # {tied, by, solver_pick} when other assignments reached the same CVaR_α


@dataclass(frozen=True)
class Assignments:
    """assignment.json. tau is VaR_α of the chosen f(S) for every solver; h_grid is Ĥ(S, τ_i) of the SGA's own pick."""

    gamma: float
    delta: float
    rounds: Any
    alphas: list[AlphaAssignment]
    time_limit_s: float | None = None

    def paths_by_alpha(self) -> dict[float, list[str]]:
        return {r.alpha: [a["path"] for a in r.assignment] for r in self.alphas}

    def assigned_paths(self) -> list[str]:
        """The ids of the paths assigned at any α, once each, in the order of the α values: the palette's order."""
        return list(dict.fromkeys(s["path"] for r in self.alphas for s in r.assignment))

    def alphas_by_path(self) -> dict[str, list[float]]:
        out: dict[str, list[float]] = {}
        for r in self.alphas:
            for s in r.assignment:
                out.setdefault(s["path"], []).append(r.alpha)
        return out


def write_assignment(run_dir: Path, a: Assignments) -> str:
    write_json(run_dir / ASSIGNMENT, asdict(a))
    return ASSIGNMENT


def load_assignment(run_dir: Path) -> Assignments:
    d = json.loads((run_dir / ASSIGNMENT).read_text())
    return Assignments(d["gamma"], d["delta"], d["rounds"], [AlphaAssignment(**r) for r in d["alphas"]], d.get("time_limit_s"))


# --- evaluation.json ---------------------------------------------------------


@dataclass(frozen=True)
class Evaluation:
    """Scores against ground truth: segmentation, per path (surprise), per α assignment (truth share of the best
    possible), and whether P(blocked) predicts the ground."""

    segmentation: dict
    paths: list[dict]
    assignment: list[dict]
    blocking: dict | None = None  # AUROC of P(blocked) for truth-blocked against truth-passable candidates


def write_evaluation(run_dir: Path, e: Evaluation) -> str:
    write_json(run_dir / EVALUATION, asdict(e))
    return EVALUATION


def load_evaluation(run_dir: Path) -> Evaluation:
    return Evaluation(**json.loads((run_dir / EVALUATION).read_text()))


# --- routes: paths.geojson, routes.gpkg, map.html ----------------------------


def route_lines(grid: Grid, plan: Candidates, simplify_m: float = 0.0) -> dict[str, np.ndarray]:
    """Each candidate's route as (n, 2) map coordinates (pixel centres), simplified to within simplify_m metres.

    Douglas–Peucker (shapely) keeps both ends, so a route still starts at its vehicle and ends at its demand."""
    out = {}
    for c in plan.candidates:
        x, y = grid.xy(c.rows, c.cols)
        xy = np.column_stack([x, y])
        if simplify_m > 0 and len(xy) > 2:
            xy = np.asarray(shapely.LineString(xy).simplify(simplify_m, preserve_topology=False).coords)
        out[c.id] = xy
    return out


def route_points(grid: Grid, plan: Candidates) -> list[tuple[dict, tuple[float, float]]]:
    """The snapped starts and demands: (flat attributes, map (x, y)) each."""
    out = []
    for kind, pts in plan.points.items():
        for name, (r, col) in pts.items():
            x, y = grid.xy([r], [col])
            out.append((point_row(name, kind[:-1], (r, col), plan.snapped.get(name)), (float(x[0]), float(y[0]))))
    return out


def paths_feature_collection(grid: Grid, plan: Candidates, job_name: str, rows: dict[str, dict] | None = None,
                             simplify_m: float = 0.0) -> dict:  # fmt: skip
    """The routes, starts and demands as a FeatureCollection: RFC 7946 (WGS84) on a real grid.

    rows (by path id) are each route's flat attributes (riskflow.reporting.route_table.route_row); without them a route
    has its vehicle, demand and λ. On a nominal grid the routes are in local metres, GeoJSON-shaped but
    deliberately not WGS84, without points.
    """
    lines = route_lines(grid, plan, simplify_m)
    props = {c.id: (rows or {}).get(c.id, {"vehicle": c.vehicle, "demand": c.demand, "lambdas": format_lambdas(c.lambdas)})
             for c in plan.candidates}  # fmt: skip
    if grid.nominal:
        feats = [{"type": "Feature", "id": pid, "geometry": {"type": "LineString", "coordinates": np.round(xy, 3).tolist()},
                  "properties": props[pid]} for pid, xy in lines.items()]  # fmt: skip
        return {
            "type": "FeatureCollection",
            "riskflow": {"grid": "NOMINAL: local metres on a nominal grid, NOT a real location and NOT WGS84"},
            "features": feats,
        }
    paths = [{"id": pid, "lonlat": np.column_stack(grid.lonlat(xy[:, 0], xy[:, 1])), "properties": props[pid]} for pid, xy in lines.items()]
    points = []
    for row, (x, y) in route_points(grid, plan):
        lon, lat = grid.lonlat([x], [y])
        points.append({"name": row["name"], "kind": row["kind"], "lonlat": (lon[0], lat[0]), "properties": row})
    return paths_geojson(paths, points, {"job": job_name, "crs_of_mosaic": grid.crs.to_string(), "simplify_m": simplify_m})
