"""The assignment problem every solver shares: candidates, f(S, s), the feasible family, the answer and its certificate.

K candidates k = (vehicle, demand, path) with efficiency samples E[k, s] ≥ 0
(0 = blocked) over S joint scenarios; vehicle[k] ∈ [0, N), demand[k] ∈ [0, M).
f(S, s) = Σ_j max_{k∈S, demand(k)=j} E[k, s], f(∅) = 0; each vehicle takes at
most one candidate, a demand may get several vehicles.

``rounds`` fixes the feasible family for every solver alike:
"vehicles" (the authors' code) — every vehicle that has a candidate gets one;
"demands" (the paper's Algorithm 1) — at most |D| vehicles are assigned.
f is monotone, so both optima are attained by maximal sets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
from scipy.optimize import linear_sum_assignment

from riskflow.assignment.risk import check_alpha, exact_cvar, value_at_risk

Rounds = Literal["vehicles", "demands"]
CHUNK = 1 << 20  # float64 elements per temporary block
MIN_TAIL_SAMPLES = 5  # below α·S samples in the tail, CVaR_α rests on too few scenarios to trust


@dataclass(frozen=True, eq=False)
class Assignment:
    """One solver's answer for one α, with its certificate.

    selected: candidate indices in vehicle order; cvar: exact CVaR_α of f(S);
    tau: VaR_α(f(S)), the τ attaining CVaR (one meaning for every solver);
    tau_grid, h_grid: the SGA's grid τ_i and Ĥ(S, τ_i) when the SGA's own pick
    is the answer, else NaN; mean: E[f(S)]; f: f(S, s) per sample.
    Certificate: optimal (proved by enumeration, the MILP or a bound met);
    bound: an upper bound on the optimal CVaR (inf when none is known);
    gap: (bound − cvar) / bound, 0 when optimal.
    """

    selected: tuple[int, ...]
    tau: float
    cvar: float
    mean: float
    f: np.ndarray
    solver: str
    alpha: float
    optimal: bool = False
    bound: float = math.inf
    tau_grid: float = math.nan
    h_grid: float = math.nan
    gap: float = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "gap", relative_gap(self.cvar, self.bound) if not self.optimal else 0.0)

    @property
    def tail_samples(self) -> float:
        """α·S: how many samples CVaR_α averages over."""
        return self.alpha * self.f.size

    def certificate(self) -> dict:
        """JSON-ready certificate: optimal, bound and gap (None where unknown)."""
        finite = math.isfinite(self.bound)
        return {"optimal": self.optimal, "bound": self.bound if finite else None, "gap": self.gap if finite else None}

    def certificate_text(self) -> str:
        """One phrase for a summary: "optimal", "within 2.5% of optimal (bound 3.1)" or "no bound"."""
        if self.optimal:
            return "optimal"
        if not math.isfinite(self.bound):
            return "not certified (no bound)"
        return f"within {self.gap:.2%} of optimal (bound {self.bound:.6g})"


def relative_gap(value: float, bound: float) -> float:
    """(bound − value) / |bound|, 0 when the bound is met, inf without a finite bound."""
    if not math.isfinite(bound):
        return math.inf
    if bound <= value:
        return 0.0
    return (bound - value) / max(abs(bound), 1e-300)


def tail_warning(alpha: float, n_samples: int) -> str | None:
    """A one-line warning when CVaR_α averages fewer than MIN_TAIL_SAMPLES samples, else None."""
    tail = alpha * n_samples
    if tail >= MIN_TAIL_SAMPLES:
        return None
    return (f"α = {alpha:g} with {n_samples} samples: CVaR averages α·S = {tail:g} sample(s), "
            f"fewer than {MIN_TAIL_SAMPLES}; it is the worst case of very few scenarios (draw more samples)")


class Problem:
    """A validated instance: E (K, S), vehicle and demand per candidate, the rounds' family.

    owners[i]: candidate indices of vehicle i (ascending); cap: how many picks a
    maximal set has; options: per vehicle with candidates, its candidates
    (+ −1 = none, last, only with "demands").
    """

    def __init__(self, E, vehicle, demand, n_vehicles: int, n_demands: int, rounds: Rounds = "vehicles"):
        E = np.ascontiguousarray(E, dtype=float)
        if E.ndim != 2 or E.shape[1] == 0:
            raise ValueError(f"E must be (K candidates, S ≥ 1 samples), got shape {E.shape}")
        if not np.isfinite(E).all() or (E < 0).any():
            raise ValueError("efficiency samples E must be finite and ≥ 0 (0 = blocked)")
        if rounds not in ("vehicles", "demands"):
            raise ValueError(f"rounds must be 'vehicles' or 'demands', got {rounds!r}")
        K = E.shape[0]
        ids = []
        for name, a, n in (("vehicle", vehicle, n_vehicles), ("demand", demand, n_demands)):
            a = np.asarray(a)
            if a.size == 0:
                a = a.astype(np.int64)
            if a.shape != (K,) or not np.issubdtype(a.dtype, np.integer):
                raise ValueError(f"{name} must be {K} integers (one per row of E), got {a.dtype} {a.shape}")
            if K and (a.min() < 0 or a.max() >= n):
                raise ValueError(f"{name} indices must lie in [0, {n}), got [{a.min()}, {a.max()}]")
            ids.append(a.astype(np.int64))
        self.E, (self.vehicle, self.demand) = E, ids
        self.n_vehicles, self.n_demands, self.rounds = int(n_vehicles), int(n_demands), rounds
        order = self.by_vehicle = np.argsort(self.vehicle, kind="stable")  # the owners' candidates, one after another
        self.owners = np.split(order, np.searchsorted(self.vehicle[order], np.arange(1, n_vehicles)))
        have = [o for o in self.owners if o.size]
        self.cap = len(have) if rounds == "vehicles" else min(len(have), n_demands)
        self.options = have if rounds == "vehicles" else [np.concatenate((o, [-1])) for o in have]

    @property
    def n_samples(self) -> int:
        return self.E.shape[1]

    def n_assignments(self) -> int:
        """How many assignments enumeration visits (with "demands", before the |D| cap)."""
        return math.prod(o.size for o in self.options)

    def f(self, selected) -> np.ndarray:
        """f(S, s) for every sample s; (S,)."""
        return total_efficiency(self.E, self.demand, selected, self.n_demands)

    def check_feasible(self, selected) -> None:
        """ValueError unless `selected` is a maximal set of the rounds' family."""
        sel = [int(k) for k in selected]
        if (not all(0 <= k < len(self.E) for k in sel) or np.unique(self.vehicle[sel]).size != len(sel)
                or len(sel) != self.cap):
            need = "every vehicle with a candidate" if self.rounds == "vehicles" else f"{self.cap} vehicles"
            raise ValueError(f"{tuple(sel)} is not a feasible {self.rounds!r} assignment "
                             f"(one candidate per vehicle, {need})")

    def answer(self, selected, alpha: float, solver: str, **certificate) -> Assignment:
        """The Assignment of a set, its candidates sorted by vehicle, CVaR recomputed exactly."""
        sel = sorted((int(k) for k in selected), key=lambda k: (self.vehicle[k], k))
        f = self.f(sel)
        value = exact_cvar(f, alpha)
        bound = certificate.pop("bound", math.inf)
        optimal = certificate.pop("optimal", False) or bound <= value * (1 + 1e-12) + 1e-300
        return Assignment(selected=tuple(sel), tau=float(value_at_risk(f, alpha)), cvar=value,
                          mean=float(f.mean()), f=f, solver=solver, alpha=alpha, optimal=bool(optimal),
                          bound=value if optimal else max(float(bound), value), **certificate)

    @cached_property
    def sample_best(self) -> np.ndarray:
        """max over feasible S of f(S, s) per sample: a max-weight matching of vehicles to demands.

        Vehicle i at demand j is worth max over its paths there; a second vehicle
        at a demand adds nothing, so some optimum is a matching (at most |D|
        vehicles, which both rounds settings allow).  CVaR_α of this is an upper
        bound on every assignment's CVaR_α (CVaR is monotone per sample).
        """
        N, M, S = self.n_vehicles, self.n_demands, self.n_samples
        W = np.zeros((N, M, S))
        np.maximum.at(W, (self.vehicle, self.demand), self.E)
        out = np.empty(S)
        for s in range(S):
            r, c = linear_sum_assignment(W[:, :, s], maximize=True)
            out[s] = W[r, c, s].sum()
        return out

    def sample_bound(self, alpha: float) -> float:
        """CVaR_α of the per-sample best f: a cheap upper bound on the optimum."""
        return exact_cvar(self.sample_best, check_alpha(alpha))


def total_efficiency(E: np.ndarray, demand: np.ndarray, selected, n_demands: int) -> np.ndarray:
    """f(S, s) = Σ_j max_{k∈S, demand(k)=j} E[k, s] for every sample s; (S,)."""
    E = np.asarray(E, dtype=float)
    best = np.zeros((n_demands, E.shape[1]))
    for k in selected:
        j = demand[k]
        np.maximum(best[j], E[k], out=best[j])
    return best.sum(axis=0)


def gamma_auto(E: np.ndarray, demand: np.ndarray, n_demands: int) -> float:
    """Γ = Σ_j max over demand j's candidates and samples of E: an upper bound of f, hence of τ*."""
    E = np.asarray(E, dtype=float)
    top = np.zeros(n_demands)
    if E.size:
        np.maximum.at(top, np.asarray(demand), E.max(axis=1))
    return float(top.sum())
