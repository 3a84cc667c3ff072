"""The SGA's guarantee (Zhou & Tokekar 2018) and the curvature it is stated in."""

from __future__ import annotations

import numpy as np


def sga_bound(h_opt: float, delta: float, kappa: float, gamma: float, alpha: float) -> float:
    """Zhou & Tokekar's guarantee: H(S^G, τ^G) ≥ (H* − Δ)/(1+κ) − κ/(1+κ)·Γ(1/α − 1)."""
    return (h_opt - delta) / (1 + kappa) - kappa / (1 + kappa) * gamma * (1 / alpha - 1)


def curvature(E: np.ndarray, demand: np.ndarray, n_demands: int, taus=None) -> float:
    """Total curvature κ = 1 − min_k [F(V) − F(V∖k)] / F({k}) on the ground set V of all candidates.

    taus=None: F = E_s f (the paper's κ_f of the expected f).  Otherwise F is
    Ĥ(·, τ) − Ĥ(∅, τ), the normalised monotone submodular function the proof
    of the guarantee applies the greedy curvature bound (Conforti & Cornuéjols)
    to, and κ is the max over the τ > 0 given.  The bound holds with κ taken at
    the grid τ_i just below τ* (or the max over the grid); κ of E f can be
    smaller than it, so it does not make the bound valid in general.
    Candidates with F({k}) = 0 are left out; α cancels in the ratio.
    """
    E = np.asarray(E, dtype=float)
    demand = np.asarray(demand)
    S = E.shape[1]
    other = np.zeros_like(E)  # max over the other candidates of the same demand
    f_all = np.zeros(S)  # f(V)
    for j in range(n_demands):
        idx = np.flatnonzero(demand == j)
        if idx.size == 0:
            continue
        sub = E[idx]
        top = sub.max(axis=0)
        f_all += top
        other[idx] = top
        second = np.partition(sub, idx.size - 2, axis=0)[idx.size - 2] if idx.size > 1 else 0.0
        other[idx[sub.argmax(axis=0)], np.arange(S)] = second
    drop = np.maximum(E - other, 0.0)  # f(V) − f(V∖k) per sample
    if taus is None:
        pairs = [(drop.sum(axis=1), E.sum(axis=1))]
    else:
        pairs = []
        for tau in np.atleast_1d(np.asarray(taus, dtype=float)):
            if tau > 0:
                short = np.maximum(tau - f_all, 0.0)
                num = np.maximum(tau - f_all + drop, 0.0).sum(axis=1) - short.sum()
                pairs.append((num, np.minimum(E, tau).sum(axis=1)))
    kappa = 0.0
    for num, den in pairs:
        ok = den > 0
        if ok.any():
            kappa = max(kappa, float(1 - (num[ok] / den[ok]).min()))
    return min(kappa, 1.0)
