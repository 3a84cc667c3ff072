"""The plan stage: points snapped to passable cells, then one corridor search per (demand, λ) on the scheduler."""

from __future__ import annotations

import numpy as np
import rasterio
from rasterio.windows import Window

from riskflow.classes import class_costs
from riskflow.planning import (
    cost_floor,
    merge_candidates,
    read_cost,
    search_candidates,
    snap_in_raster,
)
from riskflow.raster import GeoError
from riskflow.reporting import lambda_colours

from ..artefacts import (
    CandidatePath,
    Candidates,
    load_candidates,
    paths_feature_collection,
    write_candidates,
)
from ..run import Run, Stage, cost_map_name, section


def snapped_points(run: Run) -> tuple[dict[str, dict[str, tuple[int, int]]], dict[str, dict]]:
    """Vehicles and demands moved to the nearest passable cell of the first cost map within points.snap_radius_m."""
    job, grid = run.job, run.grid
    radius_px = job.points.snap_radius_m / grid.pixel_size
    snapped: dict[str, dict] = {}
    points: dict[str, dict[str, tuple[int, int]]] = {"vehicles": {}, "demands": {}}
    with rasterio.open(run.dir.file(cost_map_name(job.planning.lambdas[0]))) as ds:
        def read(win: Window) -> np.ndarray:
            return read_cost(ds.read(1, window=win, boundless=True, fill_value=np.inf))

        for kind, pts in (("vehicles", run.checked.vehicles), ("demands", run.checked.demands)):
            for name, (r, c) in pts.items():
                try:
                    points[kind][name], moved = snap_in_raster(read, (r, c), radius_px, name=name)
                except ValueError:
                    raise GeoError(
                        f"{kind[:-1]} {name!r} at pixel (row {r}, col {c}) is on an impassable cell with no "
                        f"passable cell within points.snap_radius_m = {job.points.snap_radius_m} m"
                    ) from None
                if moved:
                    snapped[name] = {"from": [r, c], "to": list(points[kind][name]), "moved_m": moved * grid.pixel_size}
    return points, snapped


def warn(run: Run, plan: Candidates) -> None:
    """The plan's warnings on /log: points moved to a passable cell, pairs with no path."""
    for name, s in plan.snapped.items():
        run.rec.log("plan", "warning", f"{name} snapped {s['moved_m']:.2f} m to a passable cell")
    for u in plan.unreachable:
        run.rec.log("plan", "warning", f"no path from {u['vehicle']} to {u['demand']} at λ={u['lambda']:g}")


def run(run: Run) -> tuple[list[str], dict]:
    job, grid = run.job, run.grid
    points, snapped = snapped_points(run)
    margin = int(job.planning.corridor_margin_m / grid.pixel_size)
    min_cost = cost_floor(class_costs(job.class_specs))
    items, keys = [], []
    for lam in job.planning.lambdas:
        for d, drc in points["demands"].items():
            items.append((str(run.dir.file(cost_map_name(lam))), grid.shape, drc, points["vehicles"], job.planning.coarsen,
                          min_cost, job.planning.search_memory_mb, margin))
            keys.append((lam, d))
    run.progress.start("plan", len(items), unit="search")
    # the exact search's kernel releases the GIL (threads run searches in parallel); the coarse one's MCP holds it
    results = run.sched.map(search_candidates, items, on_done=lambda i, r: run.progress.advance(), name="plan-search",
                            gil_heavy=job.planning.coarsen > 1)
    run.progress.finish()
    per_lambda: dict[float, dict[str, dict]] = {}
    for (lam, d), res in zip(keys, results):
        per_lambda.setdefault(lam, {})[d] = res
    candidates, unreachable = merge_candidates(per_lambda)
    plan = Candidates(
        points={k: {n: list(v) for n, v in pts.items()} for k, pts in points.items()},
        snapped=snapped,
        unreachable=[{"vehicle": v, "demand": d, "lambda": lam} for v, d, lam in unreachable],
        candidates=[
            CandidatePath(
                id=f"p{i}",
                vehicle=c.vehicle,
                demand=c.demand,
                lambdas=list(c.lambdas),
                predicted_cost_m={f"{lam:g}": cost * grid.pixel_size for lam, cost in c.predicted_cost.items()},
                length_m=c.length_m(grid.pixel_size),
                rows=c.rows.tolist(),
                cols=c.cols.tolist(),
            )
            for i, c in enumerate(candidates)
        ],
    )
    out = write_candidates(run.dir.path, plan)
    warn(run, plan)
    return [out], {"candidates": len(candidates), "unreachable": len(unreachable), "searches": len(items)}


def settings(run: Run) -> tuple:
    p = run.job.planning
    return (section(run.job.points), p.corridor_margin_m, p.coarsen)


def record(run: Run) -> None:
    grid = run.grid
    plan = load_candidates(run.dir.path)
    colours = lambda_colours(run.job.planning.lambdas)
    lines = []
    for c in plan.candidates:
        x, y = grid.xy(c.rows, c.cols)
        lines.append({"id": c.id, "xy": np.column_stack([x, y]), "rgba": colours[c.lambdas[0]], "width": 3})
    points = []
    for kind, pts in plan.points.items():
        for name, (r, c) in pts.items():
            x, y = grid.xy([r], [c])
            rgba = (0.1, 0.6, 1.0, 1.0) if kind == "vehicles" else (1.0, 0.2, 0.2, 1.0)
            points.append({"id": name, "xy": (float(x[0]), float(y[0])), "rgba": rgba, "label": name, "size": 3 * grid.pixel_size * 4})
    run.rec.scene("/plan/scene", lines, points)
    if grid.crs is not None and not grid.nominal:  # a nominal grid has no WGS84 position
        run.rec.geojson("/plan/geojson", paths_feature_collection(grid, plan, run.job.name, simplify_m=run.job.report.simplify_m))
        for p in points:
            lon, lat = grid.lonlat([p["xy"][0]], [p["xy"][1]])
            run.rec.location_fix(f"/plan/fix/{p['id']}", float(lat[0]), float(lon[0]))


STAGE = Stage("plan", run, settings, commands=frozenset({"run", "plan"}), record=record,
              replay=lambda run: warn(run, load_candidates(run.dir.path)))  # fmt: skip
