"""The assign stage: per α, the assignment of vehicles to demands that maximises CVaR_α of the total efficiency.

Ties are broken after the solver (riskflow.tie_breaking): among the solver's answers for
every α, those within rounding of the best CVaR_α are ranked by the mean, then by
P(blocked); so when every assignment has CVaR_α 0, the choice is no longer arbitrary.
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from riskflow.assignment import gamma_auto, sweep, total_efficiency
from riskflow.caveats import tail_warnings
from riskflow.risk import value_at_risk
from riskflow.tie_breaking import break_ties

from ..artefacts import AlphaAssignment, Assignments, load_assignment, load_candidates, load_samples, write_assignment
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
    for w in tail_warnings(a.alphas, E.shape[1]) if cands else []:
        run.progress.event(event="warning", stage="assign", message=w)
        run.progress.say(f"warning: {w}")
        run.rec.log("assign", "warning", w)
    # α = 1 as well: the best mean, which wins any tie at CVaR 0 (where every assignment ties)
    solved = sweep(E, veh, dem, len(vehicles), len(demands), sorted({*a.alphas, 1.0}), a.delta, gamma, rounds=a.rounds, solver=a.solver)
    pool = [solved[float(alpha)].selected for alpha in sorted({*a.alphas, 1.0})]
    results = []
    for alpha in a.alphas:
        res = solved[float(alpha)]
        results.append(tie_broken(E, dem, len(demands), alpha, res, pool, cands) if cands else plain(alpha, res, cands))
    out = write_assignment(run.dir.path, Assignments(gamma, a.delta, a.rounds, results))
    lines = ["alpha,vehicle,demand,path,lambdas,cvar_total,mean_total"]
    for r in results:
        for s in r.assignment:
            lams = " ".join(f"{x:g}" for x in s["lambdas"])
            lines.append(f"{r.alpha:g},{s['vehicle']},{s['demand']},{s['path']},{lams},{r.cvar:.6g},{r.mean:.6g}")
    write_text(run.dir.file(CSV), "\n".join(lines) + "\n")
    return [out, CSV], {"alphas": a.alphas, "gamma": gamma}


def paths_of(cands, selected) -> list[dict]:
    return [{"vehicle": cands[k].vehicle, "demand": cands[k].demand, "path": cands[k].id, "lambdas": cands[k].lambdas} for k in selected]


def plain(alpha: float, res, cands) -> AlphaAssignment:
    """The solver's answer as it is."""
    return AlphaAssignment(alpha, res.solver, res.tau, res.cvar, res.h_grid, res.mean, paths_of(cands, res.selected), res.f.tolist())


def tie_broken(E, dem, n_demands: int, alpha: float, res, pool, cands) -> AlphaAssignment:
    """The solver's answer, or the pool's assignment that beats it on the mean (then P(blocked)) at the same CVaR_α.

    tie_break records the tie: how many distinct assignments of the pool tied, whether at CVaR 0 (then every
    feasible assignment ties), the deciding criterion and the solver's own pick.
    """
    options = list({frozenset(x): tuple(x) for x in [res.selected, *pool]}.values())  # distinct, the solver's first
    tb = break_ties(E, dem, n_demands, alpha, options)
    if tb.tied == 1 and tb.cvar > 0:
        return plain(alpha, res, cands)
    chosen = options[tb.index]
    info = {"tied": tb.tied, "all_at_zero": tb.cvar == 0, "by": tb.by, "solver_pick": [cands[k].id for k in res.selected]}
    if tb.index == 0:
        return AlphaAssignment(**{**asdict(plain(alpha, res, cands)), "tie_break": info})
    f = total_efficiency(E, dem, chosen, n_demands)
    return AlphaAssignment(
        alpha, f"{res.solver}+tie-break", float(value_at_risk(f, alpha)), tb.cvar, float("nan"), tb.mean,
        paths_of(cands, chosen), f.tolist(), info,
    )


def settings(run: Run) -> tuple:
    return (section(run.job.assignment),)


def record(run: Run) -> None:
    for r in load_assignment(run.dir.path).alphas:
        run.rec.json("/assign/assignment", asdict(r), "riskflow.Assignment")


STAGE = Stage("assign", run, settings, commands=frozenset({"run", "plan"}), record=record)
