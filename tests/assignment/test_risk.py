"""CVaR_α and H against closed forms and their defining properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from riskflow.assignment import H, cvar, exact_cvar, value_at_risk


def test_uniform_grid_closed_form():
    x = np.random.default_rng(0).permutation(np.arange(1.0, 101.0))  # 1..100, shuffled
    for m in (1, 5, 37, 100):
        assert cvar(x, m / 100) == pytest.approx((m + 1) / 2)
    # αS = 2.5: (1 + 2 + 0.5·3) / 2.5
    assert cvar(x, 0.025) == pytest.approx(4.5 / 2.5)
    # below one sample: the minimum
    assert cvar(x, 0.001) == pytest.approx(1.0)


def test_continuous_uniform_limit():
    x = np.random.default_rng(1).uniform(0, 1, 200_000)
    for a in (0.05, 0.3, 1.0):
        assert cvar(x, a) == pytest.approx(a / 2, abs=2e-3)


@pytest.mark.parametrize("p", [0.1, 0.25, 0.5])
@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.2, 0.4, 0.75, 1.0])
def test_two_point_distribution(p, alpha):
    a, b, n = 0.5, 3.0, 1000
    x = np.where(np.arange(n) < p * n, a, b)
    np.random.default_rng(2).shuffle(x)
    expected = a if alpha <= p else (p * a + (alpha - p) * b) / alpha
    assert cvar(x, alpha) == pytest.approx(expected)
    assert exact_cvar(x, alpha) == pytest.approx(expected)


def test_alpha_one_is_mean_and_batches():
    x = np.random.default_rng(3).gamma(2.0, 1.0, (4, 3, 57))
    np.testing.assert_allclose(cvar(x, 1.0), x.mean(axis=-1))
    got = cvar(x, 0.2)
    assert got.shape == (4, 3)
    assert got[1, 2] == pytest.approx(exact_cvar(x[1, 2], 0.2))


def test_H_broadcasts_and_is_maximised_at_var():
    f = np.random.default_rng(4).lognormal(0, 0.5, 301)
    taus = np.linspace(0, 5, 41).reshape(1, 41)
    h = H(f, taus, 0.1)
    assert h.shape == (1, 41)
    assert h[0, 7] == pytest.approx(H(f, taus[0, 7], 0.1))
    assert h.max() <= cvar(f, 0.1) + 1e-12
    assert H(f, value_at_risk(f, 0.1), 0.1) == pytest.approx(cvar(f, 0.1))
    assert H(f, 0.0, 0.3) == 0.0  # f ≥ 0: no shortfall at τ = 0


@pytest.mark.parametrize("alpha", [0.0, -0.1, 1.5, float("nan")])
def test_rejects_bad_alpha(alpha):
    with pytest.raises(ValueError, match="alpha"):
        cvar(np.ones(3), alpha)


samples = arrays(np.float64, st.integers(1, 40), elements=st.floats(0, 10, allow_nan=False))


@settings(max_examples=40, deadline=None)
@given(samples, st.floats(0.01, 1.0), st.floats(0.01, 1.0))
def test_monotone_in_alpha_and_bounded(x, a1, a2):
    lo, hi = sorted((a1, a2))
    assert cvar(x, lo) <= cvar(x, hi) + 1e-9
    assert x.min() - 1e-9 <= cvar(x, lo) <= x.mean() + 1e-9


@settings(max_examples=40, deadline=None)
@given(samples, st.floats(0.01, 1.0))
def test_equals_max_of_H_over_sample_values(x, alpha):
    c = cvar(x, alpha)
    assert exact_cvar(x, alpha) == pytest.approx(c, abs=1e-9)
    assert H(x, x, alpha).max() == pytest.approx(c, abs=1e-9)
    assert H(x, value_at_risk(x, alpha), alpha) == pytest.approx(c, abs=1e-9)


def test_auroc_and_truth_shares():
    from riskflow.reporting import auroc, truth_shares

    assert auroc([0.9, 0.8, 0.1, 0.0], [True, True, False, False]) == 1.0
    assert auroc([0.0, 0.0, 0.0], [True, False, False]) == 0.5  # ties: says nothing
    assert auroc([0.2, 0.5, 0.1], [True, False, False]) == 0.5  # above one negative, below the other
    assert np.isnan(auroc([0.2], [True]))
    t = truth_shares([1.0, 0.5, 0.0, 3.0], [2.0, 0.5, 0.0, 4.0], alpha=0.5)
    assert t["n"] == 3 and t["worst"] == 0.5 and t["mean"] == pytest.approx((0.5 + 1 + 0.75) / 3)
    assert t["cvar"] == pytest.approx((0.5 + 0.5 * 0.75) / 1.5)  # worst 1.5 of 3 scenarios


@pytest.mark.parametrize("alpha", [1e-300, 5e-324, 1e-17])
def test_a_tail_below_one_sample_is_the_minimum_without_overflow(alpha):
    """αS < 1: CVaR_α = the smallest sample, computed as a count of samples (main gave exact_cvar 1.2e283 here, from
    rounding residue divided by α·S, and cvar 0.1 + 2e-17 > min): exactly min f, no overflow warning."""
    import warnings

    x = np.array([0.3, 0.1, 0.2] * 50)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert cvar(x, alpha) == exact_cvar(x, alpha) == H(x, x, alpha).max() == 0.1
        assert value_at_risk(x, alpha) == 0.1


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, st.integers(1, 40), elements=st.sampled_from([0.0, 0.1, 0.2, 0.3, 1.7, 3.0])),
       st.floats(5e-324, 1.0, allow_subnormal=True))
def test_cvar_stays_within_min_and_mean_for_any_alpha(x, alpha):
    for c in (cvar(x, alpha), exact_cvar(x, alpha)):
        assert x.min() <= c <= x.mean() * (1 + 1e-12)


def test_solvers_at_the_smallest_alpha_report_the_worst_sample():
    """Every solver at α = 1e-300 on efficiencies with ties: CVaR = min f(S) of its answer, no warnings."""
    import warnings

    from riskflow.assignment import random_instance, sweep

    E, vehicle, demand = random_instance(np.random.default_rng(0), 3, 2, 2, 64)
    E = np.round(E, 1)  # ties: the residue that overflowed
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for solver in ("default", "sga", "heuristic"):
            (res,) = sweep(E, vehicle, demand, 3, 2, [1e-300], solver=solver).values()
            assert res.cvar == res.f.min() <= res.mean, solver
