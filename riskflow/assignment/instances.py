"""Random instances of the assignment problem, with efficiencies shaped like real paths': for tests and benchmarks.

The solvers are certified against each other on these (tests/assignment/) and timed on them (benchmarks/bench_assignment.py).
"""

from __future__ import annotations

import numpy as np


def random_instance(
    rng: np.random.Generator, n_vehicles: int, n_demands: int, n_paths: int, n_samples: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(E (K, S), vehicle (K,), demand (K,)): candidates for every (vehicle, demand, path) with per-path lognormal,
    beta or gamma efficiencies of order 0.5–3, some paths blocked (efficiency 0) in 2% or 10% of the samples."""
    K = n_vehicles * n_demands * n_paths
    vehicle = np.repeat(np.arange(n_vehicles), n_demands * n_paths)
    demand = np.tile(np.repeat(np.arange(n_demands), n_paths), n_vehicles)
    scale = rng.uniform(0.5, 3.0, K)
    E = np.empty((K, n_samples))
    for k, family in enumerate(rng.integers(0, 3, K)):
        if family == 0:
            E[k] = scale[k] * rng.lognormal(0, rng.uniform(0.05, 0.6), n_samples)
        elif family == 1:
            E[k] = scale[k] * 2 * rng.beta(*rng.uniform(1, 6, 2), n_samples)
        else:
            shape = rng.uniform(2, 30)
            E[k] = scale[k] * rng.gamma(shape, 1 / shape, n_samples)
    E[rng.random((K, n_samples)) < rng.choice([0, 0.02, 0.1], K)[:, None]] = 0
    return E, vehicle, demand
