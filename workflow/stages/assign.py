"""The assign stage: per α, the assignment of vehicles to demands that maximises CVaR_α of the total efficiency."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from riskflow.assignment import gamma_auto, sweep
from riskflow.colours import route_colours

from ..artefacts import AlphaAssignment, Assignments, load_assignment, load_candidates, load_samples, route_lines, write_assignment
from ..rundir import write_text
from ..run import Run, Stage, section

CSV = "assignment.csv"


def run(run: Run) -> tuple[list[str], dict]:
    a = run.job.assignment
    cands = load_candidates(run.dir.path).candidates
    E = load_samples(run.dir.path).efficiency
    vehicles = list(run.job.points.vehicles)
    demands = list(run.job.points.demands)
    veh = np.array([vehicles.index(c.vehicle) for c in cands], dtype=np.int64)
    dem = np.array([demands.index(c.demand) for c in cands], dtype=np.int64)
    gamma = gamma_auto(E, dem, len(demands)) if a.gamma == "auto" else a.gamma
    solved = sweep(E, veh, dem, len(vehicles), len(demands), a.alphas, a.delta, gamma, rounds=a.rounds, solver=a.solver)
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
            )
        )
    out = write_assignment(run.dir.path, Assignments(gamma, a.delta, a.rounds, results))
    lines = ["alpha,vehicle,demand,path,lambdas,cvar_total,mean_total"]
    for r in results:
        for s in r.assignment:
            lams = " ".join(f"{x:g}" for x in s["lambdas"])
            lines.append(f"{r.alpha:g},{s['vehicle']},{s['demand']},{s['path']},{lams},{r.cvar:.6g},{r.mean:.6g}")
    write_text(run.dir.file(CSV), "\n".join(lines) + "\n")
    return [out, CSV], {"alphas": a.alphas, "gamma": gamma}


def settings(run: Run) -> tuple:
    return (section(run.job.assignment),)


def record(run: Run) -> None:
    assignment = load_assignment(run.dir.path)
    for r in assignment.alphas:
        run.rec.json("/assign/assignment", asdict(r), "riskflow.Assignment")
    # the assigned routes, thick, in the palette the figures, GeoJSON and map.html use
    lines = route_lines(run.grid, load_candidates(run.dir.path))
    colours = route_colours(assignment.assigned_paths())
    run.rec.scene("/assign/scene", [{"id": f"assigned-{pid}", "xy": lines[pid], "rgba": rgba, "width": 7} for pid, rgba in colours.items()])


STAGE = Stage("assign", run, settings, commands=frozenset({"run", "plan"}), record=record)
