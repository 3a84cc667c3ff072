"""Lower-tail CVaR of sampled efficiencies and the auxiliary function H of the SGA.

For S equally likely samples x and 0 < α ≤ 1, CVaR_α(x) is the mean of the
worst α fraction of the samples, the fractional atom at the boundary counted
exactly:  with αS = m + r (m integer, 0 ≤ r < 1) and x sorted ascending,
CVaR_α = (x_1 + … + x_m + r·x_{m+1}) / (αS).  It equals
max_τ H(x, τ) with H(x, τ) = τ − (1/α)·mean((τ − x)₊) (Rockafellar–Uryasev),
attained at τ = VaR_α(x) = x_{⌈αS⌉}, a sample value.

The tail is a count of samples, at least one: for αS < 1 the worst α fraction
lies inside the smallest sample, so CVaR_α = x_1 = CVaR_{1/S}. Every formula
here (and every solver) uses αS ≥ 1 (:func:`tail_alpha`), so no rounding residue
is ever divided by a tiny α·S (α = 1e-300 gives x_1, not 1e284), and CVaR is a
convex combination of the mean of the m smallest samples (never below the
smallest) and x_{m+1}: it stays within [min x, mean x].
"""

from __future__ import annotations

import math

import numpy as np


def check_alpha(alpha: float) -> float:
    """α as a float, or ValueError unless 0 < α ≤ 1."""
    alpha = float(alpha)
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must be in (0, 1], got {alpha}")
    return alpha


def tail_alpha(alpha: float, n: int) -> float:
    """The α that CVaR arithmetic uses over n samples: α, or 1/n when the tail αn is less than one sample (the
    same CVaR, x_1, without dividing by a tiny αn)."""
    return max(check_alpha(alpha), 1.0 / n)


def tail_count(alpha: float, n: int) -> tuple[int, float]:
    """The tail αn ≥ 1 (:func:`tail_alpha`) split into whole samples m ≥ 1 and the fractional weight r of sample m+1."""
    a = tail_alpha(alpha, n) * n
    m = min(int(math.floor(a)), n)
    return m, a - m


def cvar(x: np.ndarray, alpha: float) -> np.ndarray | float:
    """Empirical lower-tail CVaR_α over the last axis of x (samples); O(S) per row."""
    alpha = check_alpha(alpha)
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    if n == 0:
        raise ValueError("cvar needs at least one sample")
    m, r = tail_count(alpha, n)
    tail = x if m == n else np.partition(x, m, axis=-1)
    out = np.maximum(tail[..., :m].mean(axis=-1), tail[..., :m].min(axis=-1))  # a mean of equal values may round below
    if r > 0:  # the m smallest and x_{m+1} by their weights m : r, kept between them (0 · -inf would be NaN)
        nxt = tail[..., m]
        out = np.clip(out * (m / (m + r)) + nxt * (r / (m + r)), out, nxt)
    return _scalar(out)


def _scalar(out):
    return float(out) if np.ndim(out) == 0 else out


def value_at_risk(x: np.ndarray, alpha: float) -> np.ndarray | float:
    """VaR_α = the ⌈αS⌉-th smallest sample over the last axis: the τ attaining CVaR_α."""
    alpha = check_alpha(alpha)
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    if n == 0:
        raise ValueError("value_at_risk needs at least one sample")
    m, r = tail_count(alpha, n)
    k = min(m if r == 0.0 else m + 1, n) - 1
    out = np.partition(x, k, axis=-1)[..., k]
    return float(out) if np.ndim(out) == 0 else out


def H(f: np.ndarray, tau: np.ndarray | float, alpha: float) -> np.ndarray | float:
    """H(τ) = τ − (1/α)·mean_s (τ − f_s)₊ for samples f (S,), broadcast over an array of τ."""
    f = np.asarray(f, dtype=float)
    alpha = tail_alpha(alpha, f.shape[-1])
    tau = np.asarray(tau, dtype=float)
    short = np.maximum(tau[..., None] - f, 0.0).mean(axis=-1)
    out = tau - short / alpha
    return float(out) if np.ndim(out) == 0 else out


def exact_cvar(f: np.ndarray, alpha: float) -> float:
    """CVaR_α(f) = max_τ H(f, τ), attained at τ = VaR_α: the tail's samples counted (:func:`cvar`) rather than H
    maximised over every sample value, whose rounding residue divided by αS could exceed every sample."""
    f = np.asarray(f, dtype=float).ravel()
    if f.size == 0:
        raise ValueError("exact_cvar needs at least one sample")
    return float(cvar(f, alpha))
