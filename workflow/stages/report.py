"""The report stage: paths.geojson, summary.json/.md and figures/, from the run folder alone.

`riskflow report RUN_DIR` reruns this from the files a run left, so the figures
and summary can be regenerated without the inputs or the model.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from riskflow.geo import read_grid
from riskflow.figures import fig_class_xent, fig_demand_efficiency, fig_paths, fig_surprise, fig_total_efficiency, fig_variance, save_figure
from riskflow.risk import cvar
from riskflow.summary import summary_markdown

from ..artefacts import (
    Assignments,
    Candidates,
    PathSamples,
    decimated,
    load_assignment,
    load_candidates,
    load_evaluation,
    load_samples,
    paths_feature_collection,
)
from ..checks import Checked
from ..filenames import slug
from ..job import Job
from ..lock import hold
from ..progress import Progress
from ..run import NullRecorder, Run, Stage, section
from ..rundir import RunDir, write_json, write_text

FIG_PX = 1600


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
            }
        )
    return rows


def map_inputs(run: Run, plan: Candidates, assignment: Assignments):
    """The mosaic preview, its extent, and the paths and points in map coordinates, as the map figures take them."""
    rgb = np.moveaxis(decimated(run.dir.file("mosaic_preview.tif"), FIG_PX, band=None)[0], 0, -1)
    left, bottom, right, top = run.grid.bounds()
    assigned = assignment.alphas_by_path()
    paths = []
    for c in plan.candidates:
        x, y = run.grid.xy(c.rows, c.cols)
        paths.append({"xy": np.column_stack([x, y]), "lambdas": c.lambdas, "vehicle": c.vehicle, "demand": c.demand, "assigned_alphas": assigned.get(c.id, [])})
    points = {}
    for kind, pts in plan.points.items():
        for name, (r, col) in pts.items():
            x, y = run.grid.xy([r], [col])
            points[name] = {"xy": (float(x[0]), float(y[0])), "kind": kind[:-1]}
    return rgb, (left, right, bottom, top), paths, points


def write_report(run: Run) -> list[str]:
    job = run.job
    plan, s, assignment = load_candidates(run.dir.path), load_samples(run.dir.path), load_assignment(run.dir.path)
    stats = path_stats(run, plan, s, assignment)
    routes = "paths_nominal_grid.json" if run.grid.nominal else "paths.geojson"
    write_json(run.dir.file(routes), paths_feature_collection(run.grid, plan, job.name, {p["id"]: p for p in stats}))
    outs = [routes]
    figures = []
    fig_dir = "figures"

    def save(fig, name: str, caption: str) -> None:
        save_figure(fig, run.dir.file(f"{fig_dir}/{name}"))
        figures.append({"file": f"{fig_dir}/{name}", "caption": caption})
        outs.append(f"{fig_dir}/{name}")

    rgb, extent, paths, points = map_inputs(run, plan, assignment)
    nominal = " (NOMINAL grid, not a real location)" if run.grid.nominal else ""
    save(fig_paths(rgb, extent, paths, points, job.planning.lambdas, f"{job.name}: candidate paths by λ{nominal}"),
         "paths.png", "Candidate paths over the mosaic, coloured by λ; assigned paths thick")
    var, _ = decimated(run.dir.file("variance.tif"), FIG_PX)
    save(fig_variance(var, extent, paths, points), "variance.png", "Perception uncertainty (variance) with the paths (paper Fig. 3)")

    assigned = assignment.paths_by_alpha()
    for d in job.points.demands:
        rows = [{"id": p["id"], "vehicle": p["vehicle"], "lambdas": p["lambdas"], "efficiency": s.efficiency[i]} for i, p in enumerate(stats) if p["demand"] == d]
        if rows:
            save(fig_demand_efficiency(d, rows, assigned), f"efficiency_{slug(d)}.png", f"Efficiency distributions of the paths to {d}, assigned ones marked (paper Figs. 6–7)")
    evaluation = load_evaluation(run.dir.path) if run.dir.file("evaluation.json").exists() and run.labels else None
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
        "lambdas": job.planning.lambdas,
        "stages": [{"name": k, "seconds": v["seconds"]} for k, v in run.dir.manifest["stages"].items()],
        "demands": list(job.points.demands),
        "alphas": [
            {
                "alpha": r.alpha, "cvar": r.cvar, "mean": r.mean, "tau": r.tau, "solver": r.solver,
                "certificate": r.certificate, "optimal": r.optimal, "bound": r.bound, "gap": r.gap, "warning": r.warning,
                "truth": truth_by_alpha.get(r.alpha) if truth_by_alpha else None,
                "assignment": [{**a, "p_blocked": pb[a["path"]]} for a in r.assignment],
            }
            for r in assignment.alphas
        ],
        "paths": stats,
        "unreachable": plan.unreachable,
        "truth": truth_summary,
        "evaluation": evaluation.segmentation if evaluation else None,
        "figures": figures,
    }
    write_json(run.dir.file("summary.json"), summary)
    write_text(run.dir.file("summary.md"), summary_markdown(summary))
    return outs + ["summary.json", "summary.md"]


def run(run: Run) -> tuple[list[str], dict]:
    outs = write_report(run)
    return outs, {"files": len(outs)}


def settings(run: Run) -> tuple:
    return (section(run.job.record), run.job.name)


def report_run_dir(path: Path) -> list[Path]:
    """Regenerate the report of a finished run folder from its files alone (no mosaic, model or job file read).

    The job comes from manifest.json, the grid from label.tif (which carries the mosaic's CRS and transform).
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such run folder" if not path.exists() else f"{path}: not a run folder (a file)")
    with hold(path, "report"):  # never creates the folder (it exists); waits for no run, refuses if one holds it
        return report_locked(RunDir(path))


def report_locked(rd: RunDir) -> list[Path]:
    """report_run_dir's body, run while this process holds the run folder's lock."""
    path = rd.path
    if "job" not in rd.manifest or "assign" not in rd.manifest["stages"]:
        raise ValueError(f"{path}: not a finished riskflow run folder (manifest.json has no completed assign stage)")
    try:
        job = Job.model_validate(rd.manifest["job"], context={"base": path})
    except ValidationError as e:
        raise ValueError(f"{rd.manifest_path}: job: {_first_error(e)}") from None
    ng = job.input.nominal_grid
    label = rd.file("label.tif")
    if not label.exists():
        raise FileNotFoundError(f"{label}: file not found (the run folder is incomplete)")
    run = Run(job, Path(rd.manifest["job_file"]), rd, None, Progress(rd.file("run.log"), quiet=True), NullRecorder())
    run.checked = Checked(grid=read_grid(label, nominal_crs=ng.crs if ng else None, nominal_pixel=ng.pixel_size if ng else None))
    return [rd.file(o) for o in write_report(run)]


def _first_error(e: ValidationError) -> str:
    err = e.errors()[0]
    return f"{'.'.join(str(x) for x in err['loc'])}: {err['msg']}"


STAGE = Stage("report", run, settings, commands=frozenset({"run"}))
