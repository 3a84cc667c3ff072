"""The assign stage: per α, the assignment of vehicles to demands that maximises CVaR_α of the total efficiency."""

from __future__ import annotations

import csv
import io
from dataclasses import asdict

import numpy as np

from riskflow.assignment import gamma_auto, sweep, tail_warning
from riskflow.colours import route_colours

from ..artefacts import (
    AlphaAssignment,
    Assignments,
    load_assignment,
    load_candidates,
    load_samples,
    route_lines,
    write_assignment,
)
from ..checks import check_assignment_samples
from ..run import Run, Stage, section
from ..rundir import write_text

CSV = "assignment.csv"


def run(run: Run) -> tuple[list[str], dict]:
    a = run.job.assignment
    cands = load_candidates(run.dir.path).candidates
    E = load_samples(run.dir.path).efficiency
    vehicles = list(run.job.points.vehicles)
    demands = list(run.job.points.demands)
    veh = np.array([vehicles.index(c.vehicle) for c in cands], dtype=np.int64)
    dem = np.array([demands.index(c.demand) for c in cands], dtype=np.int64)
    if cands:
        check_assignment_samples(run.job, run.job_path, E, veh, dem)
    gamma = gamma_auto(E, dem, len(demands)) if a.gamma == "auto" else a.gamma
    solved = sweep(E, veh, dem, len(vehicles), len(demands), a.alphas, a.delta, gamma, rounds=a.rounds,
                   solver=a.solver, time_limit=a.time_limit_s)
    results = []
    for alpha in a.alphas:
        res = solved[float(alpha)]
        chosen = [cands[k] for k in res.selected]
        results.append(
            AlphaAssignment(
                alpha=alpha,
                solver=res.solver,
                tau=res.tau,
                cvar=res.cvar,
                h_grid=res.h_grid,
                mean=res.mean,
                assignment=[{"vehicle": c.vehicle, "demand": c.demand, "path": c.id, "lambdas": c.lambdas} for c in chosen],
                f_samples=res.f.tolist(),
                tau_grid=res.tau_grid,
                **res.certificate(),
                certificate=res.certificate_text(),
                tail_samples=res.tail_samples,
                warning=tail_warning(alpha, E.shape[1]),
            )
        )
    out = write_assignment(run.dir.path, Assignments(gamma, a.delta, a.rounds, results, a.time_limit_s))
    rows = [["alpha", "vehicle", "demand", "path", "lambdas", "cvar_total", "mean_total", "optimal", "bound", "gap"]]
    for r in results:
        cert = [str(r.optimal), "" if r.bound is None else f"{r.bound:.6g}", "" if r.gap is None else f"{r.gap:.6g}"]
        for s in r.assignment:
            lams = " ".join(f"{x:g}" for x in s["lambdas"])
            rows.append([f"{r.alpha:g}", s["vehicle"], s["demand"], s["path"], lams, f"{r.cvar:.6g}", f"{r.mean:.6g}", *cert])
    text = io.StringIO()
    csv.writer(text, lineterminator="\n").writerows(rows)  # quotes names with commas, quotes or newlines
    write_text(run.dir.file(CSV), text.getvalue())
    return [out, CSV], {"alphas": a.alphas, "gamma": gamma}


def settings(run: Run) -> tuple:
    return (section(run.job.assignment),)


def record(run: Run) -> None:
    assignment = load_assignment(run.dir.path)
    for r in assignment.alphas:
        run.rec.json("/assign/assignment", asdict(r), "riskflow.Assignment")
        if r.warning:  # from the file, so a skipped rerun republishes it too
            run.rec.log("assign", "warning", r.warning)
    # the assigned routes, thick, in the palette the figures, GeoJSON and map.html use
    lines = route_lines(run.grid, load_candidates(run.dir.path))
    colours = route_colours(assignment.assigned_paths())
    run.rec.scene("/assign/scene", [{"id": f"assigned-{pid}", "xy": lines[pid], "rgba": rgba, "width": 7} for pid, rgba in colours.items()])


STAGE = Stage("assign", run, settings, commands=frozenset({"run", "plan"}), record=record)
