"""Local search on the exact CVaR: re-optimise one, two or three vehicles at a time with the rest fixed.

Neighbourhoods, tried in this order until one improves (variable neighbourhood
descent): moves (one vehicle changes its candidate; slot by slot, each slot
taking its best move at once), a swap (two vehicles at different demands
exchange demands, each on any of its paths there; all scored in one batch), a
pair move (two vehicles change at once) and a triple move (three at once), the
last two only while the scan has at most `budget` samples of f to evaluate and at most MAX_GROUPS
groups of vehicles to visit (hundreds of vehicles would make even a cheap scan millions of steps).
With "demands" a vehicle's slot may also pass to an unassigned vehicle.  The
swap and group scans take the best neighbour (the first in scan order among
equals); a step must raise CVaR by more than 1e-12 relative, so the search ends
in a local optimum of all four neighbourhoods.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from riskflow.assignment.problem import CHUNK, Assignment, Problem
from riskflow.assignment.risk import check_alpha, cvar

NEIGHBOURHOOD_BUDGET = 20_000_000  # samples of f one pair- or triple-move scan may evaluate
MAX_GROUPS = 2_000  # pairs or triples of vehicles one scan may visit (50 vehicles: the pairs, not the triples)


class Selection:
    """The current set, one slot per assigned vehicle, and how to score changes of some slots."""

    def __init__(self, p: Problem, selected):
        self.p = p
        self.sel = [int(k) for k in selected]
        self._sel = np.asarray(self.sel, dtype=np.int64)
        assigned = np.zeros(p.n_vehicles, bool)
        assigned[p.vehicle[self._sel]] = True
        self.free = p.by_vehicle[~assigned[p.vehicle[p.by_vehicle]]]  # unassigned vehicles' candidates, by vehicle
        self.best = np.zeros((p.n_demands, p.n_samples))  # per demand: best of the selection
        np.maximum.at(self.best, p.demand[self._sel], p.E[self._sel])
        self.f = self.best.sum(axis=0)
        self._without: dict[int, np.ndarray] = {}

    def without(self, a: int) -> np.ndarray:
        """Best of slot a's demand over the selection minus slot a (cached)."""
        if a not in self._without:
            self._without[a] = self._best_without(self.p.demand[self.sel[a]], (a,))
        return self._without[a]

    def _best_without(self, j: int, slots) -> np.ndarray:
        """Best of demand j over the selection minus `slots`."""
        keep = self.p.demand[self._sel] == j
        keep[list(slots)] = False
        return self.p.E[self._sel[keep]].max(axis=0, initial=0.0)

    def options(self, a: int) -> np.ndarray:
        """What slot a may hold: its current candidate first, then its vehicle's others, then free vehicles'."""
        own = self.p.owners[self.p.vehicle[self.sel[a]]]
        return np.concatenate(([self.sel[a]], own[own != self.sel[a]], self.free))

    def score(self, slots, combos: np.ndarray, alpha: float) -> np.ndarray:
        """CVaR_α of the selection with slots[r] holding combos[:, r], per row (−inf where a vehicle repeats)."""
        p, S = self.p, self.p.n_samples
        js = [int(p.demand[self.sel[a]]) for a in slots]
        rest = {j: self.without(a) if js.count(j) == 1 else self._best_without(j, slots) for a, j in zip(slots, js)}
        base = self.f - sum(self.best[j] - r for j, r in rest.items())
        out = np.empty(len(combos))
        if combos.shape[1] == 1:  # one slot: each row meets one demand
            ref = self.best.copy()
            for j, r in rest.items():
                ref[j] = r
            c = combos[:, 0]
            gain = np.maximum(p.E[c], ref[p.demand[c]]) - ref[p.demand[c]]
            return cvar(gain + base, alpha)
        step = max(1, CHUNK // (S * (len(slots) + 1)))
        for lo in range(0, len(combos), step):
            c = combos[lo : lo + step]
            e, dm = p.E[c], p.demand[c]  # (n, r, S), (n, r)
            vals = np.broadcast_to(base, (len(c), S)).copy()
            for j in np.unique(dm):
                ref = rest.get(int(j), self.best[j])
                top = np.where((dm == j)[..., None], e, 0.0).max(axis=1)
                np.maximum(top, ref, out=top)
                top -= ref
                vals += top
            out[lo : lo + len(c)] = cvar(vals, alpha)
        veh = p.vehicle[combos]
        for r, q in itertools.combinations(range(combos.shape[1]), 2):
            out[veh[:, r] == veh[:, q]] = -np.inf
        return out

    def best_swap(self, alpha: float):
        """The best exchange of demands by two vehicles at different demands, each on any of its paths there.

        All exchanges are scored in one batch: with a's demand j_a and b's j_b,
        f' = f − best[j_a] − best[j_b] + max(without a, E[k_b]) + max(without b, E[k_a]).
        Returns (value, ((a, b), (k_a, k_b))), the first best in (a, b, k_a, k_b) order, or (−inf, None).
        """
        p, sel = self.p, self.sel
        rows = []
        for a, b in itertools.combinations(range(len(sel)), 2):
            ja, jb = p.demand[sel[a]], p.demand[sel[b]]
            if ja != jb:
                oa, ob = p.owners[p.vehicle[sel[a]]], p.owners[p.vehicle[sel[b]]]
                ca, cb = oa[p.demand[oa] == jb], ob[p.demand[ob] == ja]
                if ca.size and cb.size:
                    rows.append(np.column_stack([np.full(ca.size * cb.size, a), np.full(ca.size * cb.size, b),
                                                 _product(ca, cb)]))
        if not rows:
            return -np.inf, None
        rows = np.concatenate(rows)
        W = np.stack([self.without(a) for a in range(len(sel))])
        js = p.demand[np.asarray(sel)]
        vals = np.empty(len(rows))
        step = max(1, CHUNK // p.n_samples)
        for lo in range(0, len(rows), step):
            A, B, KA, KB = rows[lo : lo + step].T
            f = (self.f - self.best[js[A]] - self.best[js[B]]
                 + np.maximum(W[A], p.E[KB]) + np.maximum(W[B], p.E[KA]))
            vals[lo : lo + step] = cvar(f, alpha)
        i = int(np.argmax(vals))
        a, b, ka, kb = (int(x) for x in rows[i])
        return float(vals[i]), ((a, b), (ka, kb))

    def group_moves(self, r: int):
        """(slots, combos) of every change of r vehicles at once (their current candidates included)."""
        for slots in itertools.combinations(range(len(self.sel)), r):
            yield slots, _product(*(self.options(a) for a in slots))

    def group_size(self, r: int) -> int:
        """Samples of f a scan of all r-vehicle changes evaluates."""
        e = [1] + [0] * r  # elementary symmetric sums of the option counts
        for a in range(len(self.sel)):
            n = self.options(a).size
            for q in range(r, 0, -1):
                e[q] += e[q - 1] * n
        return e[r] * self.p.n_samples


def _product(*arrays) -> np.ndarray:
    """Rows of the Cartesian product of candidate arrays, the first array slowest."""
    grids = np.meshgrid(*arrays, indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)


def improve(p: Problem, alpha: float, selected, budget: int = NEIGHBOURHOOD_BUDGET, visited=None) -> list[int]:
    """Variable neighbourhood descent from a feasible set; returns the local optimum reached.

    Moves go slot by slot, each slot taking its best move at once when it
    improves; the other neighbourhoods take their best neighbour.
    visited: {set: local optimum it leads to}, shared between descents from
    several starts (the descent is deterministic, so a set met again ends alike).
    """
    visited = {} if visited is None else visited
    sel = [int(k) for k in selected]
    path = []
    while True:
        key = frozenset(sel)
        if key in visited:
            sel = list(visited[key])
            break
        path.append(key)
        cur = cvar(p.f(sel), alpha)
        moved = False
        for a in range(len(sel)):
            here = Selection(p, sel)
            combos = here.options(a)[1:, None]  # one-vehicle changes of slot a
            if len(combos):
                vals = here.score((a,), combos, alpha)
                i = int(np.argmax(vals))
                if vals[i] > cur + 1e-12 * max(1.0, abs(cur)):
                    sel[a], cur, moved = int(combos[i, 0]), float(vals[i]), True
        if moved:
            continue
        here = Selection(p, sel)
        enough = cur + 1e-12 * max(1.0, abs(cur))
        best, change = here.best_swap(alpha)
        if best <= enough:
            best, change = enough, None
        scans = [] if change else [
            (lambda r=r: here.group_moves(r)) for r in (2, 3)
            if r <= len(sel) and math.comb(len(sel), r) <= MAX_GROUPS and here.group_size(r) <= budget
        ]
        for scan in scans:
            for slots, combos in scan():
                vals = here.score(slots, combos, alpha)
                i = int(np.argmax(vals))
                if vals[i] > best:
                    best, change = float(vals[i]), (slots, combos[i])
            if change is not None:
                break
        if change is None:
            break
        for a, k in zip(*change):
            sel[a] = int(k)
    for key in path:
        visited[key] = tuple(sel)
    return sel


def local_search(
    E: np.ndarray,
    vehicle: np.ndarray,
    demand: np.ndarray,
    n_vehicles: int,
    n_demands: int,
    alpha: float,
    start: Assignment,
    rounds="vehicles",
    budget: int = NEIGHBOURHOOD_BUDGET,
) -> Assignment:
    """The local optimum :func:`improve` reaches from a feasible start (solver "<start>+local")."""
    p = Problem(E, vehicle, demand, n_vehicles, n_demands, rounds)
    alpha = check_alpha(alpha)
    try:
        p.check_feasible(start.selected)
    except ValueError as e:
        raise ValueError(f"start {e}") from None
    return p.answer(improve(p, alpha, start.selected, budget), alpha, f"{start.solver}+local")
