"""Risk-aware assignment of vehicles to demands: maximise CVaR_α of f(S) over a partition matroid.

problem: the instance, f(S, s), the answer and its certificate; sequential_greedy:
the paper's SGA; guarantee: its bound and curvature; enumeration and milp: the
exact solvers; local_search: the heuristic's moves; dispatch: `solve` / `sweep`; risk: CVaR_α
of sampled efficiencies and the SGA's H; tie_breaking: the next criterion between assignments of
equal CVaR; instances: random problems for tests and benchmarks.
"""

from riskflow.assignment.dispatch import (
    TIME_LIMIT,
    Solver,
    check_gamma,
    heuristic,
    solve,
    sweep,
)
from riskflow.assignment.enumeration import (
    ENUMERATION_LIMIT,
    enumerate_optima,
    exact_bruteforce,
)
from riskflow.assignment.guarantee import curvature, sga_bound
from riskflow.assignment.instances import random_instance
from riskflow.assignment.local_search import improve, local_search
from riskflow.assignment.milp import MILP_LIMIT, CvarMilp, exact_milp, milp_size
from riskflow.assignment.problem import (
    MIN_TAIL_SAMPLES,
    Assignment,
    Problem,
    Rounds,
    gamma_auto,
    tail_warning,
    total_efficiency,
)
from riskflow.assignment.risk import H, cvar, exact_cvar, value_at_risk
from riskflow.assignment.sequential_greedy import (
    MAX_TAUS,
    GreedyRuns,
    sga,
    tau_count,
    tau_grid,
)
from riskflow.assignment.tie_breaking import assignment_p_blocked, break_ties

__all__ = [
    "Assignment", "CvarMilp", "ENUMERATION_LIMIT", "GreedyRuns", "H", "MAX_TAUS", "MILP_LIMIT", "MIN_TAIL_SAMPLES",
    "Problem", "Rounds", "Solver", "TIME_LIMIT", "assignment_p_blocked", "break_ties", "check_gamma", "curvature",
    "cvar", "enumerate_optima", "exact_bruteforce", "exact_cvar", "exact_milp", "gamma_auto", "heuristic", "improve",
    "local_search", "random_instance", "milp_size", "sga", "sga_bound", "solve", "sweep", "tail_warning", "tau_count", "tau_grid",
    "total_efficiency", "value_at_risk",
]
