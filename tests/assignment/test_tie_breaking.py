"""Ties between assignments of equal CVaR_α: broken by the mean, then P(blocked), then the pool order."""

import numpy as np

from riskflow.assignment import assignment_p_blocked, break_ties

# Candidates (rows) × 10 samples, all for one demand: an assignment here is one candidate.
E = np.array(
    [
        [0, 1, 1, 1, 1, 1, 1, 1, 1, 1],  # k0: blocked in 1 sample, mean 0.9
        [0, 5, 5, 5, 5, 5, 5, 5, 5, 5],  # k1: blocked in 1 sample, mean 4.5
        [0, 0, 10, 10, 10, 10, 10, 10, 10, 10],  # k2: blocked in 2 samples, mean 8
        [0, 8, 8, 8, 8, 8, 8, 8, 8, 16],  # k3: blocked in 1 sample, mean 8
        [3, 3, 3, 3, 3, 3, 3, 3, 3, 3],  # k4: never blocked, mean 3
    ],
    float,
)
DEMAND = np.zeros(5, dtype=np.int64)


def test_all_at_cvar_zero_the_mean_decides():
    # α = 0.1 is the single worst of 10 samples: 0 for k0 and k1 alike.
    t = break_ties(E, DEMAND, 1, 0.1, [(0,), (1,)])
    assert (t.index, t.tied, t.by, t.cvar, t.mean) == (1, 2, "mean", 0.0, 4.5)


def test_equal_mean_p_blocked_decides_then_the_pool_order():
    assert assignment_p_blocked(E, (2,)) == 0.2 and assignment_p_blocked(E, (3,)) == 0.1
    t = break_ties(E, DEMAND, 1, 0.1, [(2,), (3,)])
    assert (t.index, t.tied, t.by, t.p_blocked) == (1, 2, "p_blocked", 0.1)
    t = break_ties(E, DEMAND, 1, 0.1, [(1,), (1,)])
    assert (t.index, t.tied, t.by) == (0, 2, "order")


def test_no_tie_keeps_the_best_cvar():
    # α = 0.1: k4's worst sample is 3, every other candidate's 0; α = 1 is the mean: k2 and k3 tie at 8.
    t = break_ties(E, DEMAND, 1, 0.1, [(0,), (4,), (2,)])
    assert (t.index, t.tied, t.by) == (1, 1, "cvar")
    assert break_ties(E, DEMAND, 1, 1.0, [(2,), (3,), (4,)]).index == 1
