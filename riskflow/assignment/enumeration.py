"""The exact optimum by enumerating every feasible assignment, for all α of a sweep at once.

f(S, ·) of every assignment is computed once; each row is sorted once, and
CVaR_α of every assignment for every α is then a prefix sum of that row.
"""

from __future__ import annotations

import math

import numpy as np

from riskflow.assignment.problem import CHUNK, Assignment, Problem, Rounds
from riskflow.assignment.risk import check_alpha, tail_count

ENUMERATION_LIMIT = 100_000_000  # assignments × samples the default solver enumerates (≈ 5 s CPU here)


def enumerate_optima(p: Problem, alphas) -> dict[float, Assignment]:
    """The CVaR_α-optimal assignment for each α, certified optimal.

    Among equals the first in vehicle-major order, "none" last: so a maximal set
    (f is monotone, a set below the cap is never better than its supersets).
    """
    alphas = [check_alpha(a) for a in alphas]
    if not p.options:
        return {a: p.answer((), a, "enumeration", optimal=True) for a in alphas}
    S, M = p.n_samples, p.n_demands
    radices = [o.size for o in p.options]
    total = math.prod(radices)
    tails = [tail_count(a, S) for a in alphas]  # per α: whole samples m ≥ 1, fractional weight r
    best = [(-np.inf, None)] * len(alphas)
    step = max(1, CHUNK // (M * S))
    for lo in range(0, total, step):
        flat = np.arange(lo, min(total, lo + step))
        cand = np.stack([o[d] for o, d in zip(p.options, np.unravel_index(flat, radices))], axis=1)
        rows = np.arange(flat.size)
        per_demand = np.zeros((flat.size, M, S))
        for c in cand.T:
            safe = np.maximum(c, 0)
            e = p.E[safe] * (c >= 0)[:, None]
            d = p.demand[safe]
            per_demand[rows, d] = np.maximum(per_demand[rows, d], e)
        f = np.sort(per_demand.sum(axis=1), axis=1)
        csum = np.cumsum(f, axis=1)
        over = (cand >= 0).sum(axis=1) > p.cap
        for i, (a, (m, r)) in enumerate(zip(alphas, tails)):
            vals = csum[:, m - 1] + (r * f[:, m] if r > 0 else 0.0)
            vals = np.where(over, -np.inf, vals / (m + r))
            at = int(np.argmax(vals))
            if vals[at] > best[i][0]:
                best[i] = (vals[at], cand[at])
    return {a: p.answer([int(k) for k in sel if k >= 0], a, "enumeration", optimal=True)
            for a, (_, sel) in zip(alphas, best)}


def exact_bruteforce(
    E: np.ndarray,
    vehicle: np.ndarray,
    demand: np.ndarray,
    n_vehicles: int,
    n_demands: int,
    alpha: float,
    rounds: Rounds = "vehicles",
    max_assignments: int = 200_000,
) -> Assignment:
    """The CVaR_α-optimal assignment by enumeration; refuses more than max_assignments."""
    p = Problem(E, vehicle, demand, n_vehicles, n_demands, rounds)
    total = p.n_assignments()
    if total > max_assignments:
        raise ValueError(f"exact_bruteforce: {total} assignments exceed the limit of {max_assignments}")
    return enumerate_optima(p, [alpha])[check_alpha(alpha)]


