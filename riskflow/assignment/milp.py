"""The exact optimum as a MILP of the CVaR objective (Rockafellar–Uryasev), solved by scipy's HiGHS.

max τ − (1/(αS))·Σ_s u_s  s.t.  x_k ∈ {0,1}, Σ_{k of vehicle i} x_k ≤ 1 (= 1 with
"vehicles"; Σ_k x_k = min(|D|, vehicles) with "demands": f is monotone, so this
keeps the optimum and makes the set maximal), 0 ≤ w_{k,s} ≤ x_k for E[k,s] > 0,
Σ_{k of demand j} w_{k,s} ≤ 1, u_s ≥ τ − Σ_k E[k,s]·w_{k,s}, u_s ≥ 0, τ free.
w needs no integrality: for fixed x the best Σ_k E·w per demand is its largest
selected E (a convex combination never exceeds it), and the objective only
rewards larger f_s.  Only the cost of u depends on α, so one model serves a
sweep.  scipy's milp takes no starting point; a start (the heuristic's answer)
is kept when HiGHS's incumbent is no better, and HiGHS's dual bound at the
time limit is the certificate.  (highspy's setSolution warm start was measured
against this: 2.77 vs 2.57 s per proof, no gain: the time goes into the bound.)
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, milp

from riskflow.assignment.problem import Assignment, Problem, Rounds
from riskflow.assignment.risk import check_alpha, tail_alpha

MILP_LIMIT = 200_000  # variables (≈ K·S) the MILP is built for
MIP_REL_GAP = 1e-9  # HiGHS stops when (incumbent − bound) / incumbent is below this: "optimal"


def milp_size(p: Problem) -> int:
    """Variables of the MILP: x, w (where E > 0), u, τ."""
    return len(p.E) + int(np.count_nonzero(p.E)) + p.n_samples + 1


class CvarMilp:
    """The MILP of one problem, built once; :meth:`solve` per α."""

    def __init__(self, p: Problem, max_variables: int = MILP_LIMIT):
        n_var = milp_size(p)
        if n_var > max_variables:
            raise ValueError(f"exact_milp: {n_var} variables (K={len(p.E)} candidates, S={p.n_samples} samples) "
                             f"exceed the limit of {max_variables}")
        self.p = p
        E, demand = p.E, p.demand
        K, S = E.shape
        self.k_nz, self.s_nz = np.nonzero(E)  # one w per nonzero E[k, s]
        n_w = self.k_nz.size
        iw = K + np.arange(n_w)
        self.iu = K + n_w + np.arange(S)
        self.it = n_var - 1
        own = [o[o >= 0] for o in p.options]
        blocks = [  # (rows, cols, values, n_rows, lower, upper)
            (np.repeat(np.arange(len(own)), [o.size for o in own]), np.concatenate(own), 1.0, len(own),
             1.0 if p.rounds == "vehicles" else 0.0, 1.0),  # each vehicle: at most (exactly) one candidate
            (np.tile(np.arange(n_w), 2), np.concatenate([iw, self.k_nz]), np.repeat([1.0, -1.0], n_w), n_w,
             -np.inf, 0.0),  # w_{k,s} − x_k ≤ 0
            (demand[self.k_nz] * S + self.s_nz, iw, 1.0, p.n_demands * S, -np.inf, 1.0),  # Σ_{k of j} w_{k,s} ≤ 1
            (np.concatenate([self.s_nz, np.arange(S), np.arange(S)]), np.concatenate([iw, self.iu, np.full(S, self.it)]),
             np.concatenate([E[self.k_nz, self.s_nz], np.ones(S), -np.ones(S)]), S, 0.0, np.inf),  # u + Σ E·w − τ ≥ 0
        ]
        if p.rounds == "demands":
            blocks.append((np.zeros(K, dtype=int), np.arange(K), 1.0, 1, float(p.cap), float(p.cap)))
        mats, lower, upper = [], [], []
        for r, c, v, n, lo, hi in blocks:
            v = np.broadcast_to(np.asarray(v, dtype=float), np.shape(c))
            mats.append(sp.csr_array((v, (r, c)), shape=(n, n_var)))
            lower.append(np.full(n, lo))
            upper.append(np.full(n, hi))
        self.A = LinearConstraint(sp.vstack(mats, format="csr"), np.concatenate(lower), np.concatenate(upper))
        col_lo = np.zeros(n_var)
        col_lo[self.it] = -np.inf
        self.bounds = Bounds(col_lo, np.concatenate([np.ones(K + n_w), np.full(S + 1, np.inf)]))
        self.integrality = np.r_[np.ones(K), np.zeros(n_var - K)]
        self.n_var = n_var

    def solve(self, alpha: float, start: Assignment | None = None, time_limit: float = math.inf) -> Assignment:
        """The better of `start` and HiGHS's incumbent after time_limit seconds, with HiGHS's dual bound.

        optimal: HiGHS closed the gap to MIP_REL_GAP.
        """
        alpha = check_alpha(alpha)
        p, S = self.p, self.p.n_samples
        if not p.options:
            return p.answer((), alpha, "milp", optimal=True)
        c = np.zeros(self.n_var)
        c[self.iu] = 1.0 / (tail_alpha(alpha, S) * S)  # a tail of at least one sample
        c[self.it] = -1.0
        options = {"mip_rel_gap": MIP_REL_GAP}
        if math.isfinite(time_limit):
            options["time_limit"] = float(time_limit)
        res = milp(c, integrality=self.integrality, bounds=self.bounds, constraints=self.A, options=options)
        dual = getattr(res, "mip_dual_bound", None)
        bound = -dual if dual is not None and math.isfinite(dual) else math.inf
        best = start
        if res.x is not None:
            found = p.answer(np.flatnonzero(res.x[: len(p.E)] > 0.5), alpha, "milp")
            if best is None or found.cvar > best.cvar:
                best = found
        if best is None:
            raise RuntimeError(f"exact_milp: HiGHS found no assignment: {res.message}")
        solver = "milp" if best is not start else f"{start.solver}+milp"
        # optimal: the incumbent's recomputed CVaR meets the bound within the MIP gap HiGHS closed
        proved = res.status == 0 and best.cvar >= bound - 10 * MIP_REL_GAP * max(1.0, abs(bound))
        return p.answer(best.selected, alpha, solver, optimal=proved, bound=bound)


def exact_milp(
    E: np.ndarray,
    vehicle: np.ndarray,
    demand: np.ndarray,
    n_vehicles: int,
    n_demands: int,
    alpha: float,
    rounds: Rounds = "vehicles",
    max_variables: int = MILP_LIMIT,
    time_limit: float = 120.0,
) -> Assignment:
    """The CVaR_α-optimal assignment from the MILP; RuntimeError unless HiGHS proves it within time_limit."""
    p = Problem(E, vehicle, demand, n_vehicles, n_demands, rounds)
    res = CvarMilp(p, max_variables).solve(alpha, time_limit=time_limit)
    if not res.optimal:
        raise RuntimeError(f"exact_milp: HiGHS did not prove optimality in {time_limit:g} s (gap {res.gap:.3g})")
    return res
