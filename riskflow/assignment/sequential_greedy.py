"""Zhou & Tokekar's sequential greedy algorithm (SGA): a greedy on Ĥ(·, τ_i) for every τ_i = iΔ, i = 0..⌈Γ/Δ⌉.

The greedy runs do not depend on α (α only scales the gains), so a sweep over
α computes them once (:func:`greedy_runs`) and picks per α (:func:`sga_pick`).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from riskflow.assignment.problem import CHUNK, Assignment, Problem, Rounds, gamma_auto
from riskflow.assignment.risk import check_alpha, tail_alpha

MAX_TAUS = 100_000  # τ grid points of the SGA
MAX_VEHICLES = 100  # vehicles the SGA assigns: one greedy pass over every vehicle's candidates per τ value


def tau_count(delta: float, gamma: float) -> int:
    """Size of the paper's grid τ_i = iΔ, i = 0..⌈Γ/Δ⌉ (Γ/Δ one rounding above an integer counts as it)."""
    if not (delta > 0 and math.isfinite(delta)) or not (gamma >= 0 and math.isfinite(gamma)):
        raise ValueError(f"need delta > 0 and gamma ≥ 0 (finite), got delta={delta}, gamma={gamma}")
    return math.ceil(gamma / delta - 1e-9) + 1


def tau_grid(delta: float, gamma: float) -> np.ndarray:
    """τ_i = iΔ for i = 0..⌈Γ/Δ⌉: the top point reaches Γ."""
    n = tau_count(delta, gamma)
    if n > MAX_TAUS:
        raise ValueError(f"delta: Γ/Δ = {gamma:g}/{delta:g} gives {n} τ values, over the limit of {MAX_TAUS}")
    return np.arange(n) * float(delta)


def _gains(E, demand, best, short, idx) -> np.ndarray:
    """αS × marginal gain of Ĥ(·, τ) for candidates idx: Σ_s min(short_s, (E[k,s] − best[demand k, s])₊)."""
    g = E[idx] - best[demand[idx]]
    np.maximum(g, 0.0, out=g)
    np.minimum(g, short, out=g)
    return g.sum(axis=1)


def greedy(p: Problem, tau: float) -> list[int]:
    """Greedy over the partition matroid for Ĥ(·, τ), lazily evaluated; cap picks.

    Gains only shrink as S grows (Ĥ(·, τ) is submodular, and the float terms
    min(short, (E − best)₊) are monotone too), so stale gains are upper bounds:
    the candidate with the largest (bound, −index) whose bound is fresh is the
    exact argmax with the lowest index, as a full re-evaluation would pick.
    """
    E, vehicle, demand = p.E, p.vehicle, p.demand
    K, S = E.shape
    best = np.zeros((p.n_demands, S))
    f = np.zeros(S)
    short = np.full(S, tau)  # (τ − f)₊
    bound = np.empty(K)  # at S = ∅ the gains are Σ_s min(τ, E[k, s]), bit-equal to _gains
    step = max(1, CHUNK // S)
    for lo in range(0, K, step):
        bound[lo : lo + step] = np.minimum(E[lo : lo + step], short).sum(axis=1)
    dead = np.zeros(K, dtype=bool)
    fresh = np.ones(K, dtype=bool)
    picks: list[int] = []
    for _ in range(p.cap):
        if short.any():
            batch = 8
            while True:
                k = int(np.argmax(bound))
                if fresh[k]:
                    break
                stale = np.flatnonzero(~fresh)
                if stale.size > batch:
                    stale = stale[np.argpartition(bound[stale], -batch)[-batch:]]
                bound[stale] = _gains(E, demand, best, short, stale)
                fresh[stale] = True
                batch *= 2
        else:  # f ≥ τ everywhere: every gain is 0, the lowest live index wins
            k = int(np.argmax(~dead))
        picks.append(k)
        j = demand[k]
        f += np.maximum(E[k] - best[j], 0.0)
        np.maximum(best[j], E[k], out=best[j])
        np.maximum(tau - f, 0.0, out=short)
        gone = p.owners[vehicle[k]]
        dead[gone] = True
        bound[gone] = -np.inf
        fresh[:] = dead
    return picks


class GreedyRuns:
    """The greedy set S^i and f(S^i) for every τ_i of the grid: what the SGA shares across α."""

    def __init__(self, p: Problem, delta: float, gamma: float | Literal["auto"] = "auto"):
        self.taus = tau_grid(delta, gamma_auto(p.E, p.demand, p.n_demands) if gamma == "auto" else float(gamma))
        self.picks = [greedy(p, float(t)) for t in self.taus]
        self.f = np.stack([p.f(s) for s in self.picks])

    def distinct(self) -> list[list[int]]:
        """The distinct sets S^i in grid order (first occurrence)."""
        seen: dict[frozenset, list[int]] = {}
        for s in self.picks:
            seen.setdefault(frozenset(s), s)
        return list(seen.values())

    def pick(self, p: Problem, alpha: float) -> Assignment:
        """The SGA's answer: the (S^i, τ_i) of largest Ĥ, the first (lowest τ) among equals."""
        a = tail_alpha(alpha, self.f.shape[1])  # a tail of at least one sample (riskflow.assignment.risk)
        h = self.taus - np.maximum(self.taus[:, None] - self.f, 0.0).mean(axis=1) / a  # H(f_i, τ_i)
        i = int(np.argmax(h))
        return p.answer(self.picks[i], alpha, "sga", tau_grid=float(self.taus[i]), h_grid=float(h[i]))


def sga(
    E: np.ndarray,
    vehicle: np.ndarray,
    demand: np.ndarray,
    n_vehicles: int,
    n_demands: int,
    alpha: float,
    delta: float = 0.05,
    gamma: float | Literal["auto"] = "auto",
    rounds: Rounds = "vehicles",
) -> Assignment:
    """Zhou & Tokekar's sequential greedy: for each τ_i = iΔ a greedy on Ĥ(·, τ_i); keep the best (S, τ)."""
    p = Problem(E, vehicle, demand, n_vehicles, n_demands, rounds)
    return GreedyRuns(p, delta, gamma).pick(p, check_alpha(alpha))
