"""The exact optimum as a MILP of the CVaR objective (Rockafellar–Uryasev), solved by HiGHS, warm-started.

max τ − (1/(αS))·Σ_s u_s  s.t.  x_k ∈ {0,1}, Σ_{k of vehicle i} x_k ≤ 1 (= 1 with
"vehicles"; Σ_k x_k = min(|D|, vehicles) with "demands": f is monotone, so this
keeps the optimum and makes the set maximal), 0 ≤ w_{k,s} ≤ x_k for E[k,s] > 0,
Σ_{k of demand j} w_{k,s} ≤ 1, u_s ≥ τ − Σ_k E[k,s]·w_{k,s}, u_s ≥ 0, τ free.
w needs no integrality: for fixed x the best Σ_k E·w per demand is its largest
selected E (a convex combination never exceeds it), and the objective only
rewards larger f_s.  Only the cost of u depends on α, so one model serves a
sweep; each α starts from a known assignment (setSolution) and stops at a time
limit with HiGHS's dual bound as the certificate.
"""

from __future__ import annotations

import math

import highspy
import numpy as np
import scipy.sparse as sp

from riskflow.assignment.problem import Assignment, Problem, Rounds
from riskflow.risk import check_alpha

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
        A = sp.vstack(mats, format="csr")
        # highspy's core class: highspy.Highs adds callbacks and prints HiGHS's banner before options can be set
        h = self.highs = highspy._Highs()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("mip_rel_gap", MIP_REL_GAP)
        col_lo = np.zeros(n_var)
        col_lo[self.it] = -np.inf
        col_hi = np.concatenate([np.ones(K + n_w), np.full(S + 1, np.inf)])
        h.addVars(n_var, col_lo, col_hi)
        h.changeColsIntegrality(K, np.arange(K, dtype=np.int32), np.full(K, 1, dtype=np.uint8))
        h.changeColCost(self.it, -1.0)
        h.addRows(A.shape[0], np.concatenate(lower), np.concatenate(upper), A.nnz,
                  A.indptr[:-1].astype(np.int32), A.indices.astype(np.int32), A.data)
        self.n_var = n_var

    def point(self, selected, alpha: float) -> np.ndarray:
        """The MILP's variables for an assignment: w picks each demand's best selected candidate per sample."""
        p, K, S = self.p, len(self.p.E), self.p.n_samples
        x = np.zeros(K)
        x[list(selected)] = 1.0
        top = np.full((p.n_demands, S), -1)  # best selected candidate per (demand, sample)
        for j in {int(p.demand[k]) for k in selected}:
            ks = np.array([k for k in selected if p.demand[k] == j])
            top[j] = ks[p.E[ks].argmax(axis=0)]
        w = (top[p.demand[self.k_nz], self.s_nz] == self.k_nz).astype(float)
        f = p.f(selected)
        tau = float(np.sort(f)[max(math.ceil(alpha * S) - 1, 0)])
        return np.concatenate([x, w, np.maximum(tau - f, 0.0), [tau]])

    def solve(self, alpha: float, start: Assignment | None = None, time_limit: float = math.inf) -> Assignment:
        """The best assignment HiGHS finds within time_limit seconds from `start`, with its dual bound.

        optimal: HiGHS closed the gap to MIP_REL_GAP; the answer is never worse than `start`.
        """
        alpha = check_alpha(alpha)
        p, h, S = self.p, self.highs, self.p.n_samples
        if not p.options:
            return p.answer((), alpha, "milp", optimal=True)
        h.clearSolver()
        h.changeColsCost(S, self.iu.astype(np.int32), np.full(S, 1.0 / (alpha * S)))
        h.setOptionValue("time_limit", float(time_limit) if math.isfinite(time_limit) else math.inf)
        if start is not None:
            sol = highspy.HighsSolution()
            sol.col_value = self.point(start.selected, alpha)
            h.setSolution(sol)
        h.run()
        status, info = h.getModelStatus(), h.getInfo()
        bound = -info.mip_dual_bound if math.isfinite(info.mip_dual_bound) else math.inf
        optimal = status == highspy.HighsModelStatus.kOptimal
        best = start
        if info.primal_solution_status == highspy.kSolutionStatusFeasible:
            x = np.asarray(h.getSolution().col_value[: len(p.E)])
            chosen = np.flatnonzero(x > 0.5)
            found = p.answer(chosen, alpha, "milp")
            if best is None or found.cvar > best.cvar:
                best = found
        if best is None:
            raise RuntimeError(f"exact_milp: HiGHS found no assignment: {h.modelStatusToString(status)}")
        solver = "milp" if best is not start else f"{start.solver}+milp"
        # optimal: the incumbent's recomputed CVaR meets the bound within the MIP gap HiGHS closed
        proved = optimal and best.cvar >= bound - 10 * MIP_REL_GAP * max(1.0, abs(bound))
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
