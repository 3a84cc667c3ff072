"""The report stage: paths.geojson, summary.json/.md and figures/, from the run folder alone.

`riskflow report RUN_DIR` reruns this from the files a run left, so the figures
and summary can be regenerated without the inputs or the model.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
import rasterio
import shapely
from matplotlib import colormaps
from pydantic import ValidationError
from rasterio.windows import Window

from riskflow import __version__
from riskflow.assignment import cvar
from riskflow.classes import palette
from riskflow.planning import metres_on
from riskflow.raster import Grid, read_grid
from riskflow.reporting import (
    AssetSpec,
    data_uri,
    domain_summary,
    fig_class_xent,
    fig_demand_efficiency,
    fig_novelty,
    fig_paths,
    fig_surprise,
    fig_total_efficiency,
    fig_variance,
    hex_colour,
    lambda_colours,
    map_html,
    no_route_causes,
    points_qml,
    points_sld,
    route_colours,
    route_groups,
    route_row,
    route_rules,
    routes_qml,
    routes_sld,
    run_item,
    save_figure,
    stac_documents,
    style_rows,
    summary_markdown,
    web_mercator,
    write_layers,
)

from ..artefacts import (
    ASSIGNMENT,
    CANDIDATES,
    FALLBACK_COST,
    LABEL,
    MOSAIC_PREVIEW,
    NOVELTY,
    SAMPLES,
    VARIANCE,
    Assignments,
    Candidates,
    Evaluation,
    PathSamples,
    decimated,
    load_assignment,
    load_candidates,
    load_evaluation,
    load_samples,
    paths_feature_collection,
    route_lines,
    route_points,
    values_along,
)
from ..checks import Checked
from ..filenames import slug
from ..job import Job
from ..lock import hold
from ..progress import Progress
from ..run import NullRecorder, Run, Stage, cost_map_name, section
from ..rundir import RunDir, write_json, write_text

FIG_PX = 1600
MAP_PX = 1024  # longer side of map.html's image layers
MAP_HTML = "map.html"
ROUTES_GPKG = "routes.gpkg"
RUN_MCAP = "run.mcap"


def path_stats(run: Run, plan: Candidates, s: PathSamples, assignment: Assignments) -> list[dict]:
    """Per candidate: ids, λ, cost and efficiency statistics and the α values it is assigned for."""
    assigned = assignment.alphas_by_path()
    alphas = run.job.assignment.alphas
    rows = []
    for i, c in enumerate(plan.candidates):
        cost, e = s.cost_m[i], s.efficiency[i]
        finite = cost[np.isfinite(cost)]
        rows.append(
            {
                "id": c.id, "vehicle": c.vehicle, "demand": c.demand, "lambdas": c.lambdas,
                "length_m": c.length_m, "predicted_cost_m": c.predicted_cost_m,
                "p_blocked": float(s.p_blocked[i]),
                "cost_mean_unblocked_m": float(finite.mean()) if finite.size else None,
                "efficiency_mean": float(e.mean()),
                "efficiency_cvar": {f"{a:g}": float(cvar(e, a)) for a in alphas},
                "cost_cvar_upper_m": {f"{a:g}": float(-cvar(-cost, a)) for a in alphas},
                "assigned_alphas": assigned.get(c.id, []),
                "fallback": c.fallback,
                "novel_m": novel_metres(run, c),
            }
        )
    return rows


def novel_metres(run: Run, c) -> float | None:
    """The metres of candidate c through novel ground (novelty.tif above report.novelty_threshold); None without novelty.tif."""
    if not run.dir.file(NOVELTY).exists():
        return None
    rows, cols = np.asarray(c.rows), np.asarray(c.cols)
    novelty = values_along(run.dir.file(NOVELTY), rows, cols)
    return round(metres_on(rows, cols, novelty > run.job.report.novelty_threshold, run.grid.pixel_size), 2)


def domain(run: Run) -> dict:
    """summary.json's "domain": the novel share of the mosaic's valid pixels (riskflow.reporting.domain_summary)."""
    path = run.dir.file(NOVELTY)
    if not path.exists():
        return {"novel_share": None, "note": "not measured: the model's checkpoint has no novelty statistics, so nothing "
                "says whether this imagery is like its training data (add them: riskflow train JOB --fit-novelty-only)"}  # fmt: skip
    threshold, novel, valid = run.job.report.novelty_threshold, 0, 0
    with rasterio.open(path) as ds:
        for _, win in ds.block_windows(1):
            a = ds.read(1, window=win)
            ok = np.isfinite(a)
            valid += int(ok.sum())
            novel += int((a[ok] > threshold).sum())
    method = (run.dir.manifest["stages"].get("infer", {}).get("novelty") or {}).get("method")
    return domain_summary(novel, valid, threshold, method, run.job.report.novelty_warning_share)


def snapped_classes(run: Run, plan: Candidates) -> dict[str, str]:
    """The predicted class each snapped point stood on before it was moved."""
    names = [c.name for c in run.job.class_specs]
    out = {}
    with rasterio.open(run.dir.file(LABEL)) as ds:
        for name, s in plan.snapped.items():
            r, c = s["from"]
            v = int(ds.read(1, window=Window(c, r, 1, 1), boundless=True, fill_value=255)[0, 0])
            out[name] = names[v] if v < len(names) else "nodata"
    return out


def map_inputs(run: Run, plan: Candidates, assignment: Assignments):
    """The mosaic preview, its extent, and the paths and points in map coordinates, as the map figures take them."""
    rgb = np.moveaxis(decimated(run.dir.file(MOSAIC_PREVIEW), FIG_PX, band=None)[0], 0, -1)
    left, bottom, right, top = run.grid.bounds()
    assigned = assignment.alphas_by_path()
    colours = route_colours(assignment.assigned_paths())
    paths = []
    for c in plan.candidates:
        x, y = run.grid.xy(c.rows, c.cols)
        paths.append({"id": c.id, "xy": np.column_stack([x, y]), "lambdas": c.lambdas, "vehicle": c.vehicle, "demand": c.demand,
                      "assigned_alphas": assigned.get(c.id, []), "rgba": colours.get(c.id)})  # fmt: skip
    points = {row["name"]: {"xy": xy, "kind": row["kind"]} for row, xy in route_points(run.grid, plan)}
    return rgb, (left, right, bottom, top), paths, points


def route_rows(run: Run, stats: list[dict], assignment: Assignments, evaluation: Evaluation | None) -> dict[str, dict]:
    """Each route's flat attributes, with its colour: the assignment palette if assigned, else the λ ramp."""
    by_lambda = lambda_colours(run.job.planning.lambdas)
    assigned = route_colours(assignment.assigned_paths())
    truth = {p["path"]: p for p in evaluation.paths} if evaluation else {}
    rows = {}
    for p in stats:
        f = p["fallback"] or {}
        rows[p["id"]] = {
            **route_row(p, run.job.assignment.alphas, hex_colour(assigned.get(p["id"], by_lambda[float(p["lambdas"][0])])), truth.get(p["id"])),
            "fallback": bool(p["fallback"]),  # crosses predicted-impassable ground (planning.fallback)
            "fallback_impassable_m": f.get("impassable_m"), "fallback_mean_p_impassable": f.get("mean_p_impassable"),
            "novel_m": p["novel_m"],  # through ground unlike the training data (None: no novelty.tif)
        }  # fmt: skip
    return rows


def write_routes_gpkg(run: Run, plan: Candidates, rows: dict[str, dict]) -> str:
    """routes.gpkg: a "routes" and a "points" layer in the mosaic's CRS (a nominal grid's local CRS, and it says so),
    each with its default style (riskflow.reporting.layer_styles)."""
    grid, simplify = run.grid, run.job.report.simplify_m
    lines = route_lines(grid, plan, simplify)
    points = route_points(grid, plan)
    rules = route_rules({lam: hex_colour(c) for lam, c in lambda_colours(run.job.planning.lambdas).items()}, [rows[pid] for pid in lines])
    styles = {"routes": (routes_qml(rules), routes_sld(rules)), "points": (points_qml(), points_sld())}
    where = f"NOMINAL grid: local metres, NOT a real location ({grid.crs.to_string()})" if grid.nominal else grid.crs.to_string()
    write_layers(
        run.dir.file(ROUTES_GPKG),
        {
            "routes": ("LineString", [shapely.LineString(xy) for xy in lines.values()], [rows[pid] for pid in lines]),
            "points": ("Point", [shapely.Point(xy) for _, xy in points], [row for row, _ in points]),
        },
        grid.crs.to_wkt() if grid.crs else None,
        {"riskflow_job": run.job.name, "riskflow_grid": where, "riskflow_simplify_m": f"{simplify:g}"},
        style_rows(styles, f"riskflow {run.job.name}: routes by λ, assigned routes thick, blocked dashed"),
    )
    return ROUTES_GPKG


def png(rgba: np.ndarray) -> str:
    """An (h, w, 3|4) uint8 RGB(A) array as a PNG data URI."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA if rgba.shape[2] == 4 else cv2.COLOR_RGB2BGR))
    return data_uri(buf.tobytes(), "image/png")


def webp(rgba: np.ndarray) -> str:
    """An (h, w, 3|4) uint8 RGB(A) array as a lossy WebP data URI (transparency kept)."""
    ok, buf = cv2.imencode(".webp", cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA if rgba.shape[2] == 4 else cv2.COLOR_RGB2BGR), [cv2.IMWRITE_WEBP_QUALITY, 85])
    return data_uri(buf.tobytes(), "image/webp")


def leaflet_positions(grid: Grid, xy: np.ndarray) -> list:
    """Map (x, y) as Leaflet takes them: [lat, lon] on a real grid, [y, x] local metres on a nominal one."""
    if grid.nominal:
        return np.round(xy[:, ::-1], 3).tolist()
    lon, lat = grid.lonlat(xy[:, 0], xy[:, 1])
    return np.round(np.column_stack([lat, lon]), 7).tolist()


def write_map(run: Run, plan: Candidates, rows: dict[str, dict]) -> str:
    """map.html: mosaic, labels, variance and novelty (where novelty.tif is) as image layers (warped to Web Mercator on a real grid), routes per λ
    and per α, popups (riskflow.reporting.web_map)."""
    job, grid = run.job, run.grid
    rgb, t_rgb = decimated(run.dir.file(MOSAIC_PREVIEW), MAP_PX, band=None)
    labels, t_labels = decimated(run.dir.file(LABEL), MAP_PX)
    var, t_var = decimated(run.dir.file(VARIANCE), MAP_PX // 2)  # noisy: a PNG of it is large
    finite = var[np.isfinite(var)]
    scaled = np.nan_to_num(var / (np.percentile(finite, 99.5) if finite.size and finite.max() > 0 else 1.0), nan=0.0)
    heat = (colormaps["magma"](np.clip(scaled, 0, 1)) * 255).astype(np.uint8)
    heat[..., 3] = np.where(np.isfinite(var), 200, 0)
    left, bottom, right, top = grid.bounds()
    corners = leaflet_positions(grid, np.array([[left, bottom], [left, top], [right, bottom], [right, top]]))
    bounds = [np.min(corners, axis=0).tolist(), np.max(corners, axis=0).tolist()]
    images = [("mosaic", np.moveaxis(rgb, 0, -1), t_rgb, "bilinear", 1), ("predicted labels", palette(job.class_specs)[labels], t_labels, "nearest", 0.6),
              ("perception variance", heat, t_var, "nearest", 0.8)]  # fmt: skip
    if run.dir.file(NOVELTY).exists():
        nov, t_nov = decimated(run.dir.file(NOVELTY), MAP_PX // 2)
        shade = (colormaps["RdBu_r"](np.clip(np.nan_to_num(nov, nan=0.0) / (2 * job.report.novelty_threshold), 0, 1)) * 255).astype(np.uint8)
        shade[..., 3] = np.where(np.isfinite(nov), 180, 0)
        images.append(("novelty (red: unlike the training data)", shade, t_nov, "nearest", 0.7))
    layers = []
    for name, image, t, resampling, opacity in images:
        placed, where = (image, bounds) if grid.nominal else web_mercator(image, t, grid.crs, resampling)
        url = webp(placed) if name == "mosaic" else png(placed)  # the mosaic lossy (as a JPEG would be) but transparent outside
        layers.append({"name": name, "url": url, "opacity": opacity, "bounds": where})
    if grid.nominal:
        note = "NOMINAL grid: local metres on a nominal pixel size, NOT a real location; no basemap."
    else:
        note = f"{job.name}: routes over the mosaic ({grid.crs.to_string()}); click a route for its numbers. Works offline."
    by_lambda = lambda_colours(job.planning.lambdas)
    routes = [{"latlngs": leaflet_positions(grid, xy), "properties": rows[pid], "lambda_colour": hex_colour(by_lambda[rows[pid]["lambda"]])}
              for pid, xy in route_lines(grid, plan, job.report.simplify_m).items()]  # fmt: skip
    spec = {
        "nominal": grid.nominal,
        "bounds": bounds,
        "images": layers,
        "groups": route_groups(routes, job.assignment.alphas, job.planning.lambdas),
        "points": [{"latlng": leaflet_positions(grid, np.array([xy]))[0], "properties": row} for row, xy in route_points(grid, plan)],
    }
    write_text(run.dir.file(MAP_HTML), map_html(f"riskflow: {job.name}", spec, note))
    return MAP_HTML


def write_report(run: Run) -> list[str]:
    job = run.job
    plan, s, assignment = load_candidates(run.dir.path), load_samples(run.dir.path), load_assignment(run.dir.path)
    evaluation = load_evaluation(run.dir.path) if run.dir.file("evaluation.json").exists() and run.labels else None
    stats = path_stats(run, plan, s, assignment)
    rows = route_rows(run, stats, assignment, evaluation)
    routes = "paths_nominal_grid.json" if run.grid.nominal else "paths.geojson"
    write_json(run.dir.file(routes), paths_feature_collection(run.grid, plan, job.name, rows, job.report.simplify_m))
    outs = [routes, write_routes_gpkg(run, plan, rows), write_map(run, plan, rows)]
    figures = []
    fig_dir = "figures"

    def save(fig, name: str, caption: str) -> None:
        save_figure(fig, run.dir.file(f"{fig_dir}/{name}"))
        figures.append({"file": f"{fig_dir}/{name}", "caption": caption})
        outs.append(f"{fig_dir}/{name}")

    rgb, extent, paths, points = map_inputs(run, plan, assignment)
    nominal = " (NOMINAL grid, not a real location)" if run.grid.nominal else ""
    save(fig_paths(rgb, extent, paths, points, job.planning.lambdas, f"{job.name}: candidate paths by λ{nominal}"),
         "paths.png", "Candidate paths over the mosaic, thin in their λ's colour; assigned routes thick, each in its own colour")
    var, _ = decimated(run.dir.file(VARIANCE), FIG_PX)
    save(fig_variance(var, extent, paths, points), "variance.png", "Perception uncertainty (variance) with the paths (paper Fig. 3)")
    if run.dir.file(NOVELTY).exists():
        nov, _ = decimated(run.dir.file(NOVELTY), FIG_PX)
        save(fig_novelty(nov, extent, job.report.novelty_threshold, paths, points), "novelty.png",
             "Novelty: where the imagery is unlike the model's training data (red), with the paths")  # fmt: skip

    assigned = assignment.paths_by_alpha()
    for d in job.points.demands:
        rows = [{"id": p["id"], "vehicle": p["vehicle"], "lambdas": p["lambdas"], "efficiency": s.efficiency[i]} for i, p in enumerate(stats) if p["demand"] == d]
        if rows:
            save(fig_demand_efficiency(d, rows, assigned), f"efficiency_{slug(d)}.png", f"Efficiency distributions of the paths to {d}, assigned ones marked (paper Figs. 6–7)")
    truth_by_alpha = {r["alpha"]: r["truth_total_efficiency"] for r in evaluation.assignment} if evaluation else None
    save(
        fig_total_efficiency({r.alpha: np.asarray(r.f_samples) for r in assignment.alphas}, {r.alpha: r.cvar for r in assignment.alphas}, truth_by_alpha),
        "total_efficiency.png", "Total efficiency f(S, y) of each α's assignment (paper Fig. 10)",
    )
    truth_summary = None
    if evaluation:
        # JSON has no inf: a path blocked in the ground truth was stored with surprise null.
        rows = [{"lam": lam, "surprise": math.inf if p["surprise"] is None else p["surprise"], "vehicle": p["vehicle"], "demand": p["demand"]}
                for p in evaluation.paths for lam in p["lambdas"]]
        save(fig_surprise(rows), "surprise.png", "Surprise (ground-truth minus predicted path cost) against λ (paper Fig. 9)")
        seg = evaluation.segmentation
        names = [c.name for c in job.classes]
        if seg.get("train_pixels"):
            xent = [seg["class_xent"][n] if seg["class_xent"][n] is not None else float("nan") for n in names]
            save(fig_class_xent(names, xent, [seg["train_pixels"].get(n, 0) for n in names]), "class_xent.png", "Per-class cross-entropy against training pixel count (paper Fig. 4)")
        by_lam = {}
        for r in rows:
            by_lam.setdefault(r["lam"], []).append(r["surprise"])
        truth_summary = {
            "miou": seg["miou"],
            "calibration_error": seg["ece"],
            "surprise": [
                {"lam": lam, "median": float(np.median(finite)) if (finite := [v for v in vals if np.isfinite(v)]) else None,
                 "paths": len(vals), "blocked": len(vals) - len(finite)}
                for lam, vals in sorted(by_lam.items())
            ],
        }
    pb = {p["id"]: p["p_blocked"] for p in stats}
    sample_info = run.dir.manifest["stages"].get("sample", {})
    n_samples = int(s.efficiency.shape[1]) if s.efficiency.ndim == 2 and s.efficiency.shape[1] else sample_info.get("samples")
    summary = {
        "name": job.name,
        "mosaic": str(run.mosaic),
        "grid": {
            "nominal": run.grid.nominal,
            "crs": run.grid.crs.to_string() if run.grid.crs else None,
            "width": run.grid.width,
            "height": run.grid.height,
            "pixel_size_m": run.grid.pixel_size,
        },
        "samples": job.inference.samples,
        "sampling": {
            "blocking": sample_info.get("blocking", job.sampling.blocking), "samples": n_samples,
            "vehicle_radius_m": job.planning.vehicle_radius_m, "cost_mode": job.cost.mode,
            "resampled_tiles": sample_info.get("resampled_tiles", 0), "detour_m": sample_info.get("detour_m"),
        },
        "lambdas": job.planning.lambdas,
        "stages": [{"name": k, "seconds": v["seconds"]} for k, v in run.dir.manifest["stages"].items()],
        "demands": list(job.points.demands),
        "alphas": [
            {
                "alpha": r.alpha, "cvar": r.cvar, "mean": r.mean, "tau": r.tau, "solver": r.solver,
                "certificate": r.certificate, "optimal": r.optimal, "bound": r.bound, "gap": r.gap, "warning": r.warning,
                "tie_break": r.tie_break,
                "truth": truth_by_alpha.get(r.alpha) if truth_by_alpha else None,
                "assignment": [{**a, "p_blocked": pb[a["path"]]} for a in r.assignment],
            }
            for r in assignment.alphas
        ],
        "paths": stats,
        "unreachable": plan.unreachable,
        "no_route": no_route_causes(plan.unreachable, [{"vehicle": c.vehicle, "demand": c.demand} for c in plan.candidates],
                                    list(job.points.vehicles), list(job.points.demands), plan.snapped, snapped_classes(run, plan)),
        "truth": truth_summary,
        "evaluation": evaluation.segmentation if evaluation else None,
        "blocking_score": evaluation.blocking if evaluation else None,
        "truth_share": {r["alpha"]: r.get("truth_share") for r in evaluation.assignment} if evaluation else None,
        "figures": figures,
        "domain": domain(run),
    }
    write_json(run.dir.file("summary.json"), summary)
    write_text(run.dir.file("summary.md"), summary_markdown(summary))
    return outs + ["summary.json", "summary.md"] + write_stac(run, [*outs, "summary.json", "summary.md"])


def write_stac(run: Run, outs: list[str]) -> list[str]:
    """stac/item.json (the run as a STAC Item, riskflow.reporting.stac) and stac/catalog.json (a one-item catalog)."""
    job, grid = run.job, run.grid
    classes = tuple((i, c.name, "#%02x%02x%02x" % tuple(c.color), f"cost {c.cost:g}") for i, c in enumerate(job.class_specs))
    specs = [AssetSpec("label", LABEL, "most likely class per pixel", ("data", "labels"), classes),
             AssetSpec("variance", VARIANCE, "perception variance (MC samples)", ("data", "uncertainty"))]  # fmt: skip
    specs += [AssetSpec(f"cost_lambda_{lam:g}".replace(".", "_"), cost_map_name(lam), f"cost map at λ = {lam:g} (impassable: nodata)", ("data", "cost"))
              for lam in job.planning.lambdas]  # fmt: skip
    if run.dir.file(FALLBACK_COST).exists():
        specs.append(AssetSpec("cost_fallback", FALLBACK_COST, "fallback cost map: predicted-impassable ground at a price growing with its "
                               "p_impassable (planning.fallback; ground it is sure of: nodata)", ("data", "cost")))  # fmt: skip
    if run.dir.file(NOVELTY).exists():
        specs.append(AssetSpec("novelty", NOVELTY, f"novelty: above {job.report.novelty_threshold:g}, unlike the training data", ("data", "uncertainty")))
    named = {ROUTES_GPKG: ("routes_gpkg", "routes and points, styled (QGIS)", ("data", "vector")),
             "paths.geojson": ("routes_geojson", "routes and points (RFC 7946)", ("data", "vector")),
             "paths_nominal_grid.json": ("routes_json", "routes and points in the nominal grid's local metres", ("data", "vector")),
             MAP_HTML: ("map", "offline web map", ("overview", "visual")),
             "summary.md": ("summary", "the responder's summary", ("metadata", "summary")),
             "summary.json": ("summary_json", "the summary's numbers", ("metadata",))}  # fmt: skip
    specs += [AssetSpec(*named[o][:1], o, *named[o][1:]) for o in outs if o in named]
    if run.dir.file(RUN_MCAP).exists() or run.dir.file(RUN_MCAP + ".partial").exists():
        specs.append(AssetSpec("record", RUN_MCAP, "the run's record (Foxglove)", ("metadata", "record")))
    finished = [v["finished"] for v in run.dir.manifest["stages"].values() if "finished" in v]
    ran = max(finished) if finished else datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    acquired = job.input.acquired if job.input else None
    when = (acquired if acquired.tzinfo else acquired.replace(tzinfo=timezone.utc)).astimezone(timezone.utc) if acquired else (
        datetime.strptime(ran, "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=timezone.utc))  # fmt: skip; STAC wants UTC
    props = {"title": job.name, "created": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"), "riskflow:version": __version__,
             "riskflow:run_finished": ran, "riskflow:datetime_of": "imagery" if acquired else "run",
             "riskflow:lambdas": job.planning.lambdas, "riskflow:alphas": job.assignment.alphas, "riskflow:cost_mode": job.cost.mode,
             "riskflow:samples": job.inference.samples, "riskflow:model": Path(job.model.checkpoint).name if job.model else None,
             "riskflow:grid": (f"NOMINAL grid: local metres, NOT a real location ({grid.crs.to_string()})" if grid.nominal
                               else grid.crs.to_string())}  # fmt: skip
    item = run_item(slug(job.name), run.dir.path, when, grid.crs, None if grid.nominal else grid.bounds(), specs, props)
    docs = stac_documents(item, f"{slug(job.name)}-catalog", f"riskflow run {job.name}")
    for name, doc in docs.items():
        write_json(run.dir.file(f"stac/{name}"), doc)
    return [f"stac/{name}" for name in docs]


def run(run: Run) -> tuple[list[str], dict]:
    outs = write_report(run)
    return outs, {"files": len(outs)}


def settings(run: Run) -> tuple:
    acquired = run.job.input.acquired if run.job.input else None  # the STAC datetime; absent: fingerprints of before
    return (section(run.job.record), run.job.name, section(run.job.report)) + ((acquired.isoformat(),) if acquired else ())


def report_run_dir(path: Path) -> list[Path]:
    """Regenerate the report of a finished run folder from its files alone (no mosaic, model or job file read).

    The job comes from manifest.json, the grid from label.tif (which carries the mosaic's CRS and transform).
    Everything the report reads is checked before the folder's lock is taken: an empty, foreign or older folder
    is refused with nothing written in it.
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such run folder" if not path.exists() else f"{path}: not a run folder (a file)")
    report_job(RunDir(path))
    with hold(path, "report"):  # never creates the folder (it exists); waits for no run, refuses if one holds it
        return report_locked(RunDir(path))


def report_job(rd: RunDir) -> Job:
    """The job of a finished run folder whose files hold all the report reads; ValueError or FileNotFoundError."""
    path = rd.path
    if "job" not in rd.manifest or "assign" not in rd.manifest["stages"]:
        raise ValueError(f"{path}: not a finished riskflow run folder (manifest.json has no completed assign stage)")
    try:
        job = Job.model_validate(rd.manifest["job"], context={"base": path})
    except ValidationError as e:
        raise ValueError(f"{rd.manifest_path}: job: {_first_error(e)}") from None
    reads = [LABEL, VARIANCE, MOSAIC_PREVIEW, CANDIDATES, SAMPLES, ASSIGNMENT, *map(cost_map_name, job.planning.lambdas)]
    missing = next((name for name in reads if not rd.file(name).is_file()), None)
    if missing is not None:
        raise FileNotFoundError(f"{rd.file(missing)}: file not found (the run folder is incomplete or from an older "
                                "riskflow); rerun the job into it to rebuild it")
    return job


def report_locked(rd: RunDir) -> list[Path]:
    """report_run_dir's body, run while this process holds the run folder's lock."""
    job = report_job(rd)
    ng = job.input.nominal_grid
    label = rd.file(LABEL)
    run = Run(job, Path(rd.manifest["job_file"]), rd, None, Progress(rd.file("run.log"), quiet=True), NullRecorder())
    run.checked = Checked(grid=read_grid(label, nominal_crs=ng.crs if ng else None, nominal_pixel=ng.pixel_size if ng else None))
    return [rd.file(o) for o in write_report(run)]


def _first_error(e: ValidationError) -> str:
    err = e.errors()[0]
    return f"{'.'.join(str(x) for x in err['loc'])}: {err['msg']}"


STAGE = Stage("report", run, settings)
