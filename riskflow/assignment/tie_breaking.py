"""Ties between assignments of equal CVaR_α, broken by the next criterion.

With few samples or many blocked ones, several assignments reach the same
CVaR_α — typically all at 0, when every assignment has a sample in its worst α
share where every route is blocked — and the solver's pick among them is
arbitrary. Among a pool of feasible assignments (e.g. the solver's answers for
every α), those within `tol` of the best CVaR_α are ranked by the mean total
efficiency E[f(S)], then by P(blocked) — the share of samples in which some
assigned route is blocked — then by the pool order (the solver's own first).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from riskflow.assignment.problem import total_efficiency
from riskflow.assignment.risk import cvar


@dataclass(frozen=True)
class TieBreak:
    """The chosen assignment of a pool and why: index into the pool, how many tied, the deciding criterion."""

    index: int
    tied: int
    by: str  # "cvar" (no tie), "mean", "p_blocked" or "order"
    cvar: float
    mean: float
    p_blocked: float


def assignment_p_blocked(E: np.ndarray, selected: Sequence[int]) -> float:
    """Share of samples in which at least one selected candidate is blocked (efficiency 0)."""
    sel = list(selected)
    if not sel:
        return 0.0
    return float((np.asarray(E)[sel] == 0).any(axis=0).mean())


def break_ties(
    E: np.ndarray, demand: np.ndarray, n_demands: int, alpha: float, pool: Sequence[Sequence[int]], tol: float = 1e-9
) -> TieBreak:
    """The pool's best assignment for α: highest CVaR_α, ties (within tol·max(1, |best|)) by mean, then P(blocked)."""
    if not pool:
        raise ValueError("break_ties needs at least one assignment")
    demand = np.asarray(demand)
    f = [total_efficiency(E, demand, sel, n_demands) for sel in pool]
    cv = np.array([cvar(x, alpha) for x in f])
    mean = np.array([x.mean() for x in f])
    pb = np.array([assignment_p_blocked(E, sel) for sel in pool])
    left = np.flatnonzero(cv >= cv.max() - tol * max(1.0, abs(cv.max())))
    tied, by = left.size, "cvar"
    for name, worse in (("mean", -mean), ("p_blocked", pb)):
        if left.size == 1:
            break
        best = worse[left].min()
        left = left[worse[left] <= best + tol * max(1.0, abs(best))]
        by = name
    if left.size > 1:
        by = "order"
    pick = int(left[0])
    return TieBreak(pick, tied, by, float(cv[pick]), float(mean[pick]), float(pb[pick]))
