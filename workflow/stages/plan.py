"""The plan stage: points snapped to passable cells, then one corridor search per (demand, λ) on the scheduler,
and a fallback search (riskflow.planning.fallback) for each pair that no λ's map connects."""

from __future__ import annotations

import dataclasses

import numpy as np
import rasterio
from rasterio.windows import Window

from riskflow.classes import class_costs
from riskflow.planning import (
    cost_floor,
    crossing,
    merge_candidates,
    read_cost,
    search_candidates,
    snap_in_raster,
)
from riskflow.raster import GeoError
from riskflow.reporting import lambda_colours

from ..artefacts import (
    FALLBACK_COST,
    LABEL,
    P_IMPASSABLE,
    CandidatePath,
    Candidates,
    load_candidates,
    paths_feature_collection,
    values_along,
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
    fallbacks = fallback_routes(run, points, unreachable, candidates, min_cost, margin)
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
        ] + [dataclasses.replace(f, id=f"p{len(candidates) + i}") for i, f in enumerate(fallbacks)],
    )
    out = write_candidates(run.dir.path, plan)
    warn(run, plan)
    return [out], {"candidates": len(candidates), "unreachable": len(unreachable), "searches": len(items),
                   "fallbacks": len(fallbacks)}


def fallback_routes(run: Run, points: dict, unreachable: list, candidates: list, min_cost: float, margin: int) -> list:
    """One fallback route on cost/cost_fallback.tif for each (vehicle, demand) without a route at any λ (its ids unset).

    Marked with what it crosses of predicted-impassable ground (riskflow.planning.fallback.crossing); its λs are
    those whose maps had no route, its predicted cost at each is the fallback map's.
    """
    job, grid = run.job, run.grid
    found = {(c.vehicle, c.demand) for c in candidates}
    walled = [(v, d) for v, d in dict.fromkeys((v, d) for v, d, _ in unreachable) if (v, d) not in found]
    if not walled or not run.dir.file(FALLBACK_COST).exists():
        return []
    lams = sorted(job.planning.lambdas)
    impassable = ~np.isfinite(class_costs(job.class_specs))
    out = []
    for d in dict.fromkeys(d for _, d in walled):
        starts = {v: points["vehicles"][v] for v, dd in walled if dd == d}
        found_paths = search_candidates(str(run.dir.file(FALLBACK_COST)), grid.shape, points["demands"][d], starts,
                                        job.planning.coarsen, min_cost, job.planning.search_memory_mb, margin)  # fmt: skip
        for v, path in found_paths.items():
            if path is None:
                continue
            rows, cols = np.asarray(path.rows), np.asarray(path.cols)
            label, p_imp = values_along(run.dir.file(LABEL), rows, cols), values_along(run.dir.file(P_IMPASSABLE), rows, cols)
            cross = crossing(rows, cols, impassable[label], p_imp, grid.pixel_size)
            crossed = label[impassable[label]]  # the predicted class it crosses most, for the summary's words
            cross["crossed_class"] = job.class_specs[int(np.bincount(crossed).argmax())].name if crossed.size else None
            x, y = grid.xy([cross["at"][0]], [cross["at"][1]]) if cross["at"] else ([None], [None])
            cross = {**cross, "at": None if cross["at"] is None else list(cross["at"]),
                     "at_xy": None if x[0] is None else [round(float(x[0]), 2), round(float(y[0]), 2)]}  # fmt: skip
            out.append(CandidatePath(
                id="", vehicle=v, demand=d, lambdas=lams,
                predicted_cost_m={f"{lam:g}": path.cost * grid.pixel_size for lam in lams},
                length_m=float(np.hypot(np.diff(rows), np.diff(cols)).sum() * grid.pixel_size),
                rows=rows.tolist(), cols=cols.tolist(), fallback=cross,
            ))  # fmt: skip
    return out


def settings(run: Run) -> tuple:
    p = run.job.planning
    return (section(run.job.points), p.corridor_margin_m, p.coarsen) + ((p.fallback,) if p.fallback != "none" else ())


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


STAGE = Stage("plan", run, settings, record=record,
              replay=lambda run: warn(run, load_candidates(run.dir.path)))  # fmt: skip
