"""The assign stage: per α, the assignment of vehicles to demands that maximises CVaR_α of the total efficiency.

Ties are broken after the solver (riskflow.assignment.tie_breaking): among the solver's answers for
every α and α = 1, those within rounding of the best CVaR_α are ranked by the mean, then by
P(blocked); so when every assignment has CVaR_α 0, the choice is no longer arbitrary.
"""

from __future__ import annotations

import csv
import io
from dataclasses import asdict, replace

import numpy as np

from riskflow.assignment import (
    break_ties,
    gamma_auto,
    sweep,
    tail_warning,
    total_efficiency,
    value_at_risk,
)
from riskflow.reporting import route_colours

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
    # α = 1 as well: the best mean, which wins any tie at CVaR 0 (where every assignment ties)
    alphas = sorted({*map(float, a.alphas), 1.0})
    solved = sweep(E, veh, dem, len(vehicles), len(demands), alphas, a.delta, gamma, rounds=a.rounds,
                   solver=a.solver, time_limit=a.time_limit_s)
    pool = [solved[alpha].selected for alpha in alphas]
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
        if cands:
            results[-1] = tie_broken(results[-1], E, dem, len(demands), res.selected, pool, cands, vehicles)
    out = write_assignment(run.dir.path, Assignments(gamma, a.delta, a.rounds, results, a.time_limit_s))
    for r in results:  # run.log; the record gets them from the file (record), so a skipped rerun republishes them
        if r.warning:
            run.progress.event(event="warning", stage="assign", message=r.warning)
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


def tie_broken(r: AlphaAssignment, E, dem, n_demands: int, selected, pool, cands, vehicles: list[str]) -> AlphaAssignment:
    """The solver's answer r, or the pool's assignment that beats it on the mean (then P(blocked)) at the same CVaR_α.

    tie_break records the tie: how many distinct assignments of the pool tied, whether at CVaR 0 (then every
    feasible assignment ties), the deciding criterion and the solver's own pick.
    """
    options = list({frozenset(x): tuple(x) for x in [selected, *pool]}.values())  # distinct, the solver's first
    tb = break_ties(E, dem, n_demands, r.alpha, options)
    if tb.tied == 1 and tb.cvar > 0:
        return r
    info = {"tied": tb.tied, "all_at_zero": tb.cvar == 0, "by": tb.by, "solver_pick": [cands[k].id for k in selected]}
    if tb.index == 0:
        return replace(r, tie_break=info)
    chosen = sorted(options[tb.index], key=lambda k: vehicles.index(cands[k].vehicle))
    f = total_efficiency(E, dem, chosen, n_demands)
    paths = [{"vehicle": cands[k].vehicle, "demand": cands[k].demand, "path": cands[k].id, "lambdas": cands[k].lambdas} for k in chosen]
    # the certificate (optimal, bound, gap) holds for the CVaR, which is the same
    return replace(r, solver=f"{r.solver}+tie-break", tau=float(value_at_risk(f, r.alpha)), h_grid=float("nan"), mean=tb.mean,
                   assignment=paths, f_samples=f.tolist(), tie_break=info)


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


STAGE = Stage("assign", run, settings, record=record)
