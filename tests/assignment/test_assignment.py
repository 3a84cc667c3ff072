"""Risk-aware assignment: SGA against a plain greedy, its guarantee, exact solvers, the default's certificate."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskflow.assignment import (
    CvarMilp,
    H,
    Problem,
    curvature,
    cvar,
    exact_bruteforce,
    exact_cvar,
    exact_milp,
    gamma_auto,
    local_search,
    random_instance,
    sga,
    sga_bound,
    solve,
    sweep,
    tail_warning,
    tau_grid,
    total_efficiency,
    value_at_risk,
)
from riskflow.seeding import numpy_rng


def small_instances(n, stage, discrete=False):
    """n instances of 2–3 vehicles, 1–2 demands, 1–2 paths per pair, 50 samples; discrete ones tie a lot."""
    for i in range(n):
        rng = numpy_rng(0, stage, i)
        N, M, P = int(rng.integers(2, 4)), int(rng.integers(1, 3)), int(rng.integers(1, 3))
        E, v, d = random_instance(rng, N, M, P, 50)
        if discrete:  # multiples of 0.5, a duplicated row and a blocked row: exact ties everywhere
            E = np.round(E * 2) / 2
            E[-1] = E[0]
            E[len(E) // 2] = 0
        yield rng, N, M, E, v, d


def reference_sga(E, vehicle, demand, n_demands, alpha, taus, n_picks):
    """The SGA written plainly: for each τ, |picks| rounds maximising Ĥ(S ∪ k, τ), lowest index on ties."""
    best = None
    for tau in taus:
        S: list[int] = []
        for _ in range(n_picks):
            used = {vehicle[k] for k in S}
            h = [(H(total_efficiency(E, demand, S + [k], n_demands), tau, alpha), -k)
                 for k in range(len(E)) if vehicle[k] not in used]
            S.append(-max(h)[1])
        h = H(total_efficiency(E, demand, S, n_demands), tau, alpha)
        if best is None or h > best[0]:
            best = (h, tau, tuple(S))
    return best


def feasible(vehicle, demand, n_demands, rounds):
    """Every assignment of the rounds' family, as tuples of candidate indices."""
    have = sorted(set(vehicle.tolist()))
    opts = [[k for k in range(len(vehicle)) if vehicle[k] == i] + ([None] if rounds == "demands" else [])
            for i in have]
    cap = len(have) if rounds == "vehicles" else min(len(have), n_demands)
    for combo in itertools.product(*opts):
        sel = tuple(k for k in combo if k is not None)
        if len(sel) <= cap:
            yield sel


@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.parametrize("rounds", ["vehicles", "demands"])
def test_sga_is_the_plain_greedy(rounds, discrete):
    for rng, N, M, E, v, d in small_instances(15, f"ref-{rounds}-{discrete}", discrete):
        alpha = float(rng.choice([0.05, 0.3, 1.0]))
        got = sga(E, v, d, N, M, alpha, delta=0.25, rounds=rounds)
        n_picks = N if rounds == "vehicles" else min(N, M)
        h, tau, S = reference_sga(E, v, d, M, alpha, tau_grid(0.25, gamma_auto(E, d, M)), n_picks)
        assert got.selected == tuple(sorted(S, key=lambda k: (v[k], k)))  # reported in vehicle order
        assert got.tau_grid == tau
        assert got.h_grid == pytest.approx(h, abs=1e-12)


def test_sga_guarantee_and_optimality_rate():
    runs = optimal = 0
    for rng, N, M, E, v, d in small_instances(100, "guarantee"):
        gamma = gamma_auto(E, d, M)
        for alpha, rounds in ((0.05, "vehicles"), (0.3, "demands"), (1.0, "vehicles")):
            got = sga(E, v, d, N, M, alpha, delta=0.05, gamma=gamma, rounds=rounds)
            opt = exact_bruteforce(E, v, d, N, M, alpha, rounds)
            assert got.cvar >= got.h_grid - 1e-12
            assert got.cvar <= opt.cvar + 1e-12
            # κ at the grid τ_i just below τ* is what the proof needs; the grid's max is a valid weaker κ
            tau_i = np.floor(value_at_risk(opt.f, alpha) / 0.05 + 1e-9) * 0.05
            for kappa in (curvature(E, d, M, [tau_i]), curvature(E, d, M, tau_grid(0.05, gamma))):
                assert got.h_grid >= sga_bound(opt.cvar, 0.05, kappa, gamma, alpha) - 1e-9
            runs += 1
            optimal += got.cvar >= opt.cvar - 1e-9
    assert optimal / runs >= 0.85  # measured 0.91–0.93 on such instances


ISSUE_CASE = (  # α = 1, one path per pair, 2 samples: no move of one or two vehicles improves the SGA's set
    np.array([[4, 1], [4, 4], [0, 1], [3, 2], [1, 1], [2, 3]], dtype=float),  # v0→d0, v0→d1, v1→d0, ...
    np.array([0, 0, 1, 1, 2, 2]),
    np.array([0, 1, 0, 1, 0, 1]),
)


def test_the_three_vehicle_trap():
    E, v, d = ISSUE_CASE
    assert solve(E, v, d, 3, 2, 1.0, solver="sga").cvar == 5.0
    for kw in ({}, {"solver": "heuristic"}, {"max_enumerated": 0}, {"solver": "exact"}):
        got = solve(E, v, d, 3, 2, 1.0, **kw)
        assert got.selected == (0, 3, 5) and got.cvar == 5.5  # v0→d0, v1→d1, v2→d1
    best, greedy = solve(E, v, d, 3, 2, 1.0), solve(E, v, d, 3, 2, 1.0, solver="sga")
    assert best.optimal and best.certificate() == {"optimal": True, "bound": 5.5, "gap": 0.0}
    assert best.certificate_text() == "optimal"
    assert not greedy.optimal and greedy.certificate() == {"optimal": False, "bound": None, "gap": None}
    found = solve(E, v, d, 3, 2, 1.0, solver="heuristic")  # per-sample bound: best matchings 4 + 3 and 4 + 1
    assert found.bound == 6.0 and found.gap == pytest.approx(0.5 / 6)
    assert found.certificate_text() == f"within {0.5 / 6:.2%} of optimal (bound 6)"


def sized_instances(n, stage, max_vehicles=5, max_samples=200):
    """n instances of 2–5 vehicles, 1–3 demands, 1–3 paths per pair, 50–200 samples (the issue's sizes)."""
    for i in range(n):
        rng = numpy_rng(0, stage, i)
        N, M, P = int(rng.integers(2, max_vehicles + 1)), int(rng.integers(1, 4)), int(rng.integers(1, 4))
        E, v, d = random_instance(rng, N, M, P, int(rng.integers(50, max_samples + 1)))
        yield rng, N, M, E, v, d


def test_default_and_heuristic_against_bruteforce():
    """Up to 5 × 3 × 3 × 200: the default proves the optimum; the heuristic alone rarely misses, never by 2%."""
    ratios = []
    alphas = [0.05, 0.1, 0.3, 1.0]
    for rng, N, M, E, v, d in sized_instances(10, "vs-bruteforce"):
        rounds = str(rng.choice(["vehicles", "demands"]))
        default = sweep(E, v, d, N, M, alphas, rounds=rounds)
        found = sweep(E, v, d, N, M, alphas, rounds=rounds, solver="heuristic")
        for a in alphas:
            opt = exact_bruteforce(E, v, d, N, M, a, rounds, max_assignments=10**6)
            assert default[a].optimal and default[a].cvar == pytest.approx(opt.cvar, rel=1e-12)
            assert found[a].cvar <= opt.cvar + 1e-12 <= found[a].bound + 2e-12  # the per-sample bound holds
            ratios.append(found[a].cvar / opt.cvar)
    ratios = np.array(ratios)
    assert (ratios >= 1 - 1e-9).mean() >= 0.95 and ratios.min() >= 0.98


def test_milp_certificate_bounds_the_optimum():
    """Warm-started, time-limited or not: the MILP's answer never loses to its start and its bound is ≥ the optimum."""
    for rng, N, M, E, v, d in sized_instances(6, "milp-bound", max_vehicles=4, max_samples=60):
        p = Problem(E, v, d, N, M)
        milp = CvarMilp(p)
        for a in (0.1, 1.0):
            opt = exact_bruteforce(E, v, d, N, M, a)
            start = sga(E, v, d, N, M, a)
            for limit in (0.05, 30.0):
                got = milp.solve(a, start, time_limit=limit)
                assert start.cvar <= got.cvar <= opt.cvar + 1e-9
                assert got.bound >= opt.cvar - 1e-7 * max(1.0, opt.cvar)
                assert got.gap == 0.0 if got.optimal else got.gap > 0
            assert got.optimal and got.cvar == pytest.approx(opt.cvar, rel=1e-9)


@pytest.mark.parametrize("rounds", ["vehicles", "demands"])
def test_bruteforce_equals_milp_and_enumeration(rounds):
    for rng, N, M, E, v, d in small_instances(12, f"milp-{rounds}"):
        alpha = float(rng.choice([0.02, 0.1, 0.5, 1.0]))
        bf = exact_bruteforce(E, v, d, N, M, alpha, rounds)
        mi = exact_milp(E, v, d, N, M, alpha, rounds)
        assert mi.cvar == pytest.approx(bf.cvar, rel=1e-7, abs=1e-9)
        best = max(cvar(total_efficiency(E, d, S, M), alpha) for S in feasible(v, d, M, rounds))
        assert bf.cvar == pytest.approx(best, rel=1e-12)
        assert (bf.solver, mi.solver, bf.optimal, mi.optimal) == ("enumeration", "milp", True, True)


def test_alpha_one_maximises_the_mean():
    for rng, N, M, E, v, d in small_instances(20, "mean"):
        best_mean = max(total_efficiency(E, d, S, M).mean() for S in feasible(v, d, M, "vehicles"))
        for solver in ("exact", "default", "heuristic"):
            got = solve(E, v, d, N, M, 1.0, solver=solver)
            assert got.mean == pytest.approx(best_mean, rel=1e-12)
            assert got.cvar == pytest.approx(got.mean, rel=1e-12)


def test_small_alpha_prefers_the_low_variance_path():
    rng = np.random.default_rng(5)
    safe = rng.normal(1.0, 0.02, 200)
    risky = rng.lognormal(np.log(1.3), 0.5, 200)  # higher mean, heavy lower tail
    E = np.stack([risky, safe])
    v, d = np.array([0, 0]), np.array([0, 0])
    assert risky.mean() > safe.mean() and cvar(risky, 0.05) < cvar(safe, 0.05)
    for solver in ("sga", "default", "exact"):
        assert solve(E, v, d, 1, 1, 0.05, solver=solver).selected == (1,)
        assert solve(E, v, d, 1, 1, 1.0, solver=solver).selected == (0,)


def miniature(p_blocked, speedup):
    """3 vehicles, 2 demands, per pair a safe path and a faster one blocked in a fraction of the samples."""
    rng = np.random.default_rng(6)
    S, rows, v, d, kind = 400, [], [], [], []
    for i in range(3):
        for j in range(2):
            base = 1.0 + 0.1 * i + 0.05 * j
            rows.append(rng.normal(base, 0.03, S))
            rows.append(np.where(rng.random(S) < p_blocked, 0.0, rng.normal(speedup * base, 0.2, S)))
            v += [i, i]
            d += [j, j]
            kind += ["safe", "risky"]
    return np.clip(np.array(rows), 0, None), np.array(v), np.array(d), kind


def test_paper_scenario_in_miniature():
    E, v, d, kind = miniature(0.5, 3.0)  # risky: mean ≈ 1.5× the safe path's
    for solver in ("sga", "default", "exact"):
        averse = solve(E, v, d, 3, 2, 0.01, solver=solver)
        neutral = solve(E, v, d, 3, 2, 1.0, solver=solver)
        for a in (averse, neutral):
            assert sorted(v[list(a.selected)]) == [0, 1, 2]
            assert set(d[list(a.selected)]) == {0, 1}
        # risk-averse: each demand is covered by a safe path; neutral: only risky paths
        for j in (0, 1):
            assert any(kind[k] == "safe" and d[k] == j for k in averse.selected)
        assert all(kind[k] == "risky" for k in neutral.selected)
        assert averse.cvar > cvar(neutral.f, 0.01) and neutral.mean > averse.mean


def test_default_repairs_a_myopic_greedy():
    """Blocked less often, the risky path's E[min(τ, e)] beats the safe one's at every useful τ: the
    SGA's first pick is risky and it stacks all vehicles on one demand; the local search recovers."""
    E, v, d, kind = miniature(0.15, 1.8)
    greedy = solve(E, v, d, 3, 2, 0.01, solver="sga")
    best = solve(E, v, d, 3, 2, 0.01, solver="exact")
    assert set(d[list(greedy.selected)]) == {1} and greedy.cvar < 0.8 * best.cvar
    assert solve(E, v, d, 3, 2, 0.01).cvar == best.cvar


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 4), st.integers(1, 3), st.integers(1, 2),
       st.sampled_from(["vehicles", "demands"]), st.floats(0.02, 1.0), st.booleans())
def test_output_is_in_the_partition_matroid(seed, N, M, P, rounds, alpha, drop_vehicle):
    rng = np.random.default_rng(seed)
    E, v, d = random_instance(rng, N, M, P, 20)
    if drop_vehicle and N > 1:  # a vehicle without candidates gets nothing
        keep = v != N - 1
        E, v, d = E[keep], v[keep], d[keep]
    have = np.unique(v).size
    for solver in ("sga", "heuristic", "default", "exact"):
        got = solve(E, v, d, N, M, alpha, rounds=rounds, solver=solver)
        sel = list(got.selected)
        assert len(set(sel)) == len(sel) and all(0 <= k < len(E) for k in sel)
        assert len(set(v[sel].tolist())) == len(sel)  # each vehicle at most once
        assert list(v[sel]) == sorted(v[sel])  # in vehicle order: the job's order of rows
        assert got.tau == value_at_risk(got.f, alpha)  # one meaning of τ for every solver
        assert got.bound >= got.cvar and (got.gap == 0.0) == (got.optimal or got.bound == got.cvar)
        assert len(sel) == (have if rounds == "vehicles" else min(have, M))
        np.testing.assert_array_equal(got.f, total_efficiency(E, d, sel, M))
        assert got.cvar == exact_cvar(got.f, alpha)
        assert got.cvar == pytest.approx(cvar(got.f, alpha), abs=1e-12)
        assert got.mean == pytest.approx(got.f.mean())
        assert H(got.f, value_at_risk(got.f, alpha), alpha) == pytest.approx(got.cvar, abs=1e-12)


def test_demands_rounds_pick_at_most_the_demands():
    rng = np.random.default_rng(7)
    E, v, d = random_instance(rng, 5, 2, 2, 30)
    for solver in ("sga", "heuristic", "default", "exact"):
        got = solve(E, v, d, 5, 2, 0.2, rounds="demands", solver=solver)
        assert len(got.selected) == 2
        assert len(solve(E, v, d, 5, 2, 0.2, rounds="vehicles", solver=solver).selected) == 5


def test_deterministic_and_sweep_matches_solve():
    rng = np.random.default_rng(8)
    E, v, d = random_instance(rng, 5, 3, 2, 100)
    alphas = [0.05, 0.2, 1.0]
    for solver in ("sga", "heuristic", "default"):
        swept = sweep(E, v, d, 5, 3, alphas, solver=solver)
        assert list(swept) == alphas
        for a in alphas:
            once, again = solve(E, v, d, 5, 3, a, solver=solver), solve(E, v, d, 5, 3, a, solver=solver)
            assert once.selected == again.selected == swept[a].selected
            assert once.cvar == swept[a].cvar and once.tau == swept[a].tau


def test_local_search_ends_in_a_three_exchange_optimum():
    for rng, N, M, E, v, d in sized_instances(10, "local", max_vehicles=4, max_samples=60):
        start = sga(E, v, d, N, M, 0.1)
        got = local_search(E, v, d, N, M, 0.1, start)
        assert got.cvar >= start.cvar
        for S in feasible(v, d, M, "vehicles"):
            if len(set(S) - set(got.selected)) <= 3:  # at most three vehicles changed
                assert cvar(total_efficiency(E, d, S, M), 0.1) <= got.cvar + 1e-9


def test_guarantee_pieces():
    rng = np.random.default_rng(9)
    E, v, d = random_instance(rng, 3, 2, 2, 40)
    gamma = gamma_auto(E, d, 2)
    for S in feasible(v, d, 2, "demands"):
        assert total_efficiency(E, d, S, 2).max() <= gamma
    assert 0.0 <= curvature(E, d, 2) <= 1.0
    # one candidate per demand, deterministic: f is modular (κ_f = 0), and so is Ĥ(·, τ) for τ ≥ f(V)
    modular = np.array([[1.0] * 5, [2.0] * 5])
    assert curvature(modular, np.array([0, 1]), 2) == pytest.approx(0.0)
    assert curvature(modular, np.array([0, 1]), 2, [3.0, 4.0]) == pytest.approx(0.0)
    assert curvature(modular, np.array([0, 1]), 2, [2.5]) == pytest.approx(0.5)
    assert curvature(np.array([[1.0, 2.0], [1.0, 2.0]]), np.array([0, 0]), 1) == 1.0  # a duplicate adds nothing
    assert sga_bound(10.0, 0.5, 0.0, 20.0, 0.1) == 9.5
    assert sga_bound(10.0, 0.0, 1.0, 2.0, 0.5) == pytest.approx(5.0 - 1.0)
    assert len(tau_grid(0.05, 1.0)) == 21 and len(tau_grid(gamma / 99, gamma)) == 100
    assert tau_grid(0.3, 1.0)[-1] == pytest.approx(1.2)  # i up to ⌈Γ/Δ⌉: the grid reaches Γ


def test_tail_warning():
    assert tail_warning(0.01, 100) is not None and "α·S = 1" in tail_warning(0.01, 100)
    assert tail_warning(0.05, 100) is None


def test_refuses_bad_input_and_too_large_instances():
    rng = np.random.default_rng(10)
    E, v, d = random_instance(rng, 4, 2, 2, 10)
    with pytest.raises(ValueError, match="≥ 0"):
        sga(-E, v, d, 4, 2, 0.1)
    with pytest.raises(ValueError, match="vehicle"):
        sga(E, v + 1, d, 4, 2, 0.1)
    with pytest.raises(ValueError, match="rounds"):
        sga(E, v, d, 4, 2, 0.1, rounds="pairs")
    with pytest.raises(ValueError, match="solver"):
        solve(E, v, d, 4, 2, 0.1, solver="best")
    with pytest.raises(ValueError, match=r"256 assignments exceed the limit of 100"):
        exact_bruteforce(E, v, d, 4, 2, 0.1, max_assignments=100)
    n_var = 16 + np.count_nonzero(E) + 10 + 1  # x, w where E > 0, u, τ
    with pytest.raises(ValueError, match=rf"{n_var} variables \(K=16 candidates, S=10 samples\) exceed the limit of 100"):
        exact_milp(E, v, d, 4, 2, 0.1, max_variables=100)
    with pytest.raises(ValueError, match=r"gamma: Γ = 0.5 is below the largest total efficiency"):
        sweep(E, v, d, 4, 2, [0.1], gamma=0.5)
    with pytest.raises(ValueError, match="not a feasible"):
        local_search(E, v, d, 4, 2, 0.1, sga(E, v, d, 4, 2, 0.1, rounds="demands"))
