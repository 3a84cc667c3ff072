"""Which solver answers: `solve` for one α, `sweep` for several, sharing what does not depend on α.

"default": the exact optimum by enumeration when assignments × samples is at
most `max_enumerated`; otherwise the heuristic, then (when the MILP has at most
MILP_LIMIT variables and time_limit > 0) the MILP, its answer kept unless
HiGHS finds better within time_limit seconds (wall clock) per α, with HiGHS's
bound; otherwise the heuristic
with the per-sample bound (:meth:`Problem.sample_bound`).
"heuristic": local search from every distinct SGA set (:func:`heuristic`).
"sga": the paper's SGA alone.  "exact": enumeration or the MILP, which must
prove the optimum (RuntimeError otherwise).
Shared per sweep: the validated problem, the SGA's greedy runs, the
enumeration's f of every assignment, the MILP's model, the per-sample bound.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from riskflow.assignment.enumeration import ENUMERATION_LIMIT, enumerate_optima
from riskflow.assignment.local_search import improve
from riskflow.assignment.milp import MILP_LIMIT, CvarMilp, milp_size
from riskflow.assignment.problem import Assignment, Problem, Rounds
from riskflow.assignment.risk import check_alpha, exact_cvar
from riskflow.assignment.sequential_greedy import GreedyRuns

Solver = Literal["default", "heuristic", "sga", "exact"]
TIME_LIMIT = 10.0  # seconds of MILP per α in the default solver
MAX_STARTS = 32  # distinct SGA sets the heuristic improves, best CVaR first ...
START_WORK = 5_000_000  # ... and at most one start per this many values of E (K·S) beyond the first


def heuristic(p: Problem, runs: GreedyRuns, alpha: float, max_starts: int | None = None) -> Assignment:
    """Local search from each distinct SGA set S^i (best exact CVaR first, at most max_starts); the best end.

    max_starts=None: MAX_STARTS, fewer on large instances (one per START_WORK values of E, at least one).
    The first start has CVaR ≥ the SGA's answer, so the result never falls below it;
    ties go to the earlier start.  Certified only by the per-sample bound.
    """
    starts = runs.distinct()
    value = [exact_cvar(p.f(s), alpha) for s in starts]
    if max_starts is None:
        max_starts = min(MAX_STARTS, max(1, START_WORK // p.E.size))
    order = sorted(range(len(starts)), key=lambda i: -value[i])[:max_starts]
    best, best_val, visited = None, -np.inf, {}
    for i in order:
        end = improve(p, alpha, starts[i], visited=visited)
        val = exact_cvar(p.f(end), alpha)
        if val > best_val:
            best, best_val = end, val
    return p.answer(best, alpha, "sga+local", bound=p.sample_bound(alpha))


def check_gamma(p: Problem, gamma: float | Literal["auto"]) -> None:
    """ValueError when a fixed Γ lies below the largest f(S, s) some assignment reaches: τ* could exceed it."""
    if gamma == "auto":
        return
    top = float(p.sample_best.max())
    if float(gamma) < top * (1 - 1e-12):
        raise ValueError(f"gamma: Γ = {float(gamma):g} is below the largest total efficiency an assignment reaches "
                         f"({top:.6g}), so the τ grid may stop short of τ*; use auto or at least {top:.6g}")


def sweep(
    E: np.ndarray,
    vehicle: np.ndarray,
    demand: np.ndarray,
    n_vehicles: int,
    n_demands: int,
    alphas,
    delta: float = 0.05,
    gamma: float | Literal["auto"] = "auto",
    rounds: Rounds = "vehicles",
    solver: Solver = "default",
    time_limit: float = TIME_LIMIT,
    max_enumerated: int = ENUMERATION_LIMIT,
) -> dict[float, Assignment]:
    """One Assignment per α, keyed by float(α), in the order given."""
    if solver not in ("default", "heuristic", "sga", "exact"):
        raise ValueError(f"solver must be 'default', 'heuristic', 'sga' or 'exact', got {solver!r}")
    p = Problem(E, vehicle, demand, n_vehicles, n_demands, rounds)
    alphas = [check_alpha(a) for a in alphas]
    check_gamma(p, gamma)
    enumerable = p.n_assignments() * p.n_samples <= max_enumerated
    if solver == "exact" or (solver == "default" and enumerable):
        if enumerable or solver == "default":
            return enumerate_optima(p, alphas)
        milp = CvarMilp(p)
        out = {a: milp.solve(a, time_limit=time_limit) for a in alphas}
        for a, res in out.items():
            if not res.optimal:
                raise RuntimeError(f"exact: HiGHS did not prove the optimum at α = {a:g} in {time_limit:g} s "
                                   f"(gap {res.gap:.3g}); raise the time limit or use solver default")
        return out
    runs = GreedyRuns(p, delta, gamma)
    if solver == "sga":
        return {a: runs.pick(p, a) for a in alphas}
    found = {a: heuristic(p, runs, a) for a in alphas}
    if solver == "heuristic" or time_limit <= 0 or milp_size(p) > MILP_LIMIT or all(r.optimal for r in found.values()):
        return found
    milp = CvarMilp(p)
    out = {}
    for a, start in found.items():
        res = start if start.optimal else milp.solve(a, start, time_limit)
        out[a] = p.answer(res.selected, a, res.solver, optimal=res.optimal,
                          bound=min(res.bound, start.bound))
    return out


def solve(
    E: np.ndarray,
    vehicle: np.ndarray,
    demand: np.ndarray,
    n_vehicles: int,
    n_demands: int,
    alpha: float,
    delta: float = 0.05,
    gamma: float | Literal["auto"] = "auto",
    rounds: Rounds = "vehicles",
    solver: Solver = "default",
    time_limit: float = TIME_LIMIT,
    max_enumerated: int = ENUMERATION_LIMIT,
) -> Assignment:
    """sweep() for one α."""
    return sweep(E, vehicle, demand, n_vehicles, n_demands, [alpha], delta, gamma, rounds, solver, time_limit,
                 max_enumerated)[check_alpha(alpha)]
