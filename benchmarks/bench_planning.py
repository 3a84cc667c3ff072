"""Candidate-path search: N starts × M demands × K λ on realistic synthetic cost fields.

Compares, on one n×n field (smoothed random label costs in [1, 3], blob obstacles,
+ λ·Var with a smoothed variance field in [0, 0.1]):
  pairwise   N·M·K MCP searches, one per (start, demand, λ) (the baseline; --pairwise)
  per-task   M·K search_demand calls, one MCP per (demand, λ): today's reference
  exact      M·K least_cost.search_demand_exact calls (the default: tiled A*, min_cost = 1,
             the label-cost floor, pruning bounds made once per λ), serial and in 2 threads, and
             serially without the bounds (unpruned); costs asserted equal (rel 1e-9)
  per-λ      K search_demands calls, one MCP per λ shared by its M demands
  2-proc     the per-task searches in a pool of 2 forked processes
  coarse f   searches on coarsen(cost, f), paths mapped back and priced on the fine grid
  windowed   a clustered scenario (points in the central quarter) with corridor windows

Usage: python benchmarks/bench_planning.py --size 1000 --pairwise
       /usr/bin/time -v python benchmarks/bench_planning.py --size 4000 [--quick]
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
from scipy.ndimage import gaussian_filter

from riskflow.planning import (
    TILE,
    array_reader,
    cells_of,
    coarse_to_fine_path,
    coarsen,
    path_weights,
    search_demand,
    search_demand_exact,
    search_demand_windowed,
    search_demands,
    snap_to_passable,
    start_bounds,
)

LAMBDAS = (0.0, 10.0, 50.0)
COSTS: dict[float, np.ndarray] = {}  # filled before forking workers
DEMANDS: dict[str, tuple[int, int]] = {}


def unit_field(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    f = gaussian_filter(rng.standard_normal((n, n), dtype=np.float32), sigma)
    f -= f.min()
    f /= f.max()
    return f


def make_costs(n: int, seed: int) -> dict[float, np.ndarray]:
    rng = np.random.default_rng(seed)
    label_cost = 1 + 2 * unit_field(rng, n, n / 200)
    blobs = unit_field(rng, n, n / 100)
    obstacles = blobs > np.quantile(blobs[::4, ::4], 0.92)  # blobs, ≈ 8 % of the area
    var = 0.1 * unit_field(rng, n, n / 100)
    label_cost[obstacles] = np.inf
    return {lam: (label_cost + np.float32(lam) * var).astype(np.float32) for lam in LAMBDAS}


def points(cost: np.ndarray, k: int, rng: np.random.Generator, lo: float = 0.0, hi: float = 1.0) -> list:
    n = cost.shape[0]
    raw = rng.integers(int(lo * n), int(hi * n), size=(k, 2))
    return [snap_to_passable(cost, tuple(p), n / 10)[0] for p in raw]


def task(lam: float, demand: str, starts: dict) -> dict:
    return search_demand(COSTS[lam], DEMANDS[demand], starts)


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def fine_cost(cost: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> float:
    W, px = path_weights([(rows, cols)], cost.shape)
    return float((W @ cost.ravel()[px].astype(np.float64))[0])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=1000)
    ap.add_argument("--starts", type=int, default=10)
    ap.add_argument("--demands", type=int, default=5)
    ap.add_argument("--pairwise", action="store_true", help="also run the N·M·K pairwise baseline")
    ap.add_argument("--coarse", type=int, nargs="*", default=[4, 8])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="skip the per-λ and 2-process MCP rows")
    a = ap.parse_args()
    n = a.size
    (costs, t_gen) = timed(lambda: make_costs(n, a.seed))
    COSTS.update(costs)
    rng = np.random.default_rng(a.seed + 1)
    base = costs[LAMBDAS[0]]
    starts = {f"v{i}": p for i, p in enumerate(points(base, a.starts, rng))}
    demands = {f"d{j}": p for j, p in enumerate(points(base, a.demands, rng))}
    DEMANDS.update(demands)
    nm = len(starts) * len(demands)
    print(f"size {n}², N={len(starts)} M={len(demands)} K={len(LAMBDAS)}; fields {t_gen:.1f} s; "
          f"obstacles {np.isinf(base).mean():.1%}")

    # today's per-(demand, λ) MCP and the exact default, interleaved search by search so that the
    # other jobs on the machine weigh on both alike; wall and CPU seconds of this process
    search_demand_exact(np.ones((8, 8), np.float32), (0, 0), {"v": (7, 7)}, 1.0)  # numba's cached compile
    jobs = [(lam, d) for lam in LAMBDAS for d in demands]
    ref: dict = {lam: {} for lam in LAMBDAS}
    ex: dict = {}
    bounds: dict = {}
    stats: dict = {}
    settled: list = []
    wall = {"mcp": 0.0, "exact": 0.0, "unpruned": 0.0}
    cpu = dict(wall)
    unpruned: dict = {}
    for lam, d in jobs:
        for name in wall:
            t0, c0 = time.perf_counter(), time.process_time()
            if name == "mcp":
                ref[lam][d] = search_demand(costs[lam], demands[d], starts)
            elif name == "unpruned":  # the exact search without pruning bounds (the previous default)
                unpruned[lam, d] = search_demand_exact(costs[lam], demands[d], starts, 1.0, bounds=False)
            else:  # the pruning bounds toward the starts: made once per λ, timed with its first search
                if lam not in bounds:
                    bounds[lam] = start_bounds(functools.partial(array_reader, costs[lam]), (n, n),
                                               cells_of(starts), 1.0, TILE)
                ex[lam, d] = search_demand_exact(costs[lam], demands[d], starts, 1.0, bounds=bounds[lam],
                                                 stats=stats)
                settled.append(stats["settled"] / n**2)
            wall[name] += time.perf_counter() - t0
            cpu[name] += time.process_time() - c0
    t_task = wall["mcp"]
    n_found = sum(p is not None for lam in LAMBDAS for r in ref[lam].values() for p in r.values())

    def check(results):
        for (lam, d), res in zip(jobs, results):
            for v in starts:
                r, e = ref[lam][d][v], res[v]
                assert (r is None) == (e is None), (lam, d, v)
                assert r is None or abs(e.cost - r.cost) <= 1e-9 * r.cost, (lam, d, v, e.cost, r.cost)

    check([ex[j] for j in jobs])
    check([unpruned[j] for j in jobs])
    print(f"per-task  M·K={len(jobs)} MCP searches: {wall['mcp']:.1f} s wall, {cpu['mcp']:.1f} s CPU  "
          f"({n_found}/{nm * len(LAMBDAS)} paths)")
    print(f"exact     M·K={len(jobs)} searches, serial: {wall['exact']:.1f} s wall, {cpu['exact']:.1f} s CPU  "
          f"({wall['mcp'] / wall['exact']:.2f}× wall, {cpu['mcp'] / cpu['exact']:.2f}× CPU; "
          f"all {n_found} costs equal within 1e-9; settled {min(settled):.0%}–{max(settled):.0%} of the map per search)")
    print(f"unpruned  M·K={len(jobs)} searches, serial: {wall['unpruned']:.1f} s wall, {cpu['unpruned']:.1f} s CPU  "
          f"({cpu['unpruned'] / cpu['exact']:.2f}× the pruned search's CPU)")
    with ThreadPoolExecutor(2) as pool:
        two, t_two = timed(lambda: list(pool.map(
            lambda job: search_demand_exact(costs[job[0]], demands[job[1]], starts, 1.0, bounds=bounds[job[0]]),
            jobs)))
    check(two)
    print(f"exact     M·K searches, 2 threads (bounds reused): {t_two:.1f} s wall  ({wall['exact'] / t_two:.2f}× serial exact)")


    if not a.quick:
        per_lam, t_lam = timed(lambda: {lam: search_demands(costs[lam], demands, starts) for lam in LAMBDAS})
        same = all(
            (ref[lam][d][v] is None and per_lam[lam][d][v] is None) or ref[lam][d][v].cost == per_lam[lam][d][v].cost
            for lam in LAMBDAS for d in demands for v in starts
        )
        print(f"per-λ     K={len(LAMBDAS)} shared MCPs:   {t_lam:.1f} s  (identical costs: {same})")

        with ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as pool:
            _, t_pool = timed(lambda: list(pool.map(task, *zip(*jobs), [starts] * len(jobs))))
        print(f"2-proc    M·K searches:          {t_pool:.1f} s  ({t_task / t_pool:.2f}× per-task serial)")

    if a.pairwise:
        def pairwise():
            out = {}
            for lam in LAMBDAS:
                for d, drc in demands.items():
                    for v, src in starts.items():
                        out[lam, d, v] = search_demand(costs[lam], src, {d: drc})[d]
            return out
        pw, t_pw = timed(pairwise)
        ok = all(
            (pw[lam, d, v] is None) == (ref[lam][d][v] is None)
            and (pw[lam, d, v] is None or abs(pw[lam, d, v].cost - ref[lam][d][v].cost) < 1e-6 * pw[lam, d, v].cost)
            for lam in LAMBDAS for d in demands for v in starts
        )
        print(f"pairwise  N·M·K={nm * len(LAMBDAS)} searches: {t_pw:.1f} s  "
              f"({t_pw / t_task:.1f}× per-task; same costs: {ok})")

    for f in a.coarse:
        def coarse_run():
            out = {}
            for lam in LAMBDAS:
                cc = coarsen(costs[lam], f)
                # A point whose coarse cell holds an obstacle moves to the nearest passable cell.
                cs = {v: snap_to_passable(cc, (r // f, c // f), 3)[0] for v, (r, c) in starts.items()}
                for d, drc in demands.items():
                    cdm = snap_to_passable(cc, (drc[0] // f, drc[1] // f), 3)[0]
                    for v, p in search_demand(cc, cdm, cs).items():
                        if p is not None:
                            ends = [q if (q[0] // f, q[1] // f) == cell else None
                                    for q, cell in ((starts[v], cs[v]), (drc, cdm))]
                            out[lam, d, v] = coarse_to_fine_path(p.rows, p.cols, f, (n, n), *ends)
            return out
        cp, t_c = timed(coarse_run)
        # Snapped ends make a few paths start up to 3 cells away: compare on the fine grid anyway.
        ratios = [fine_cost(costs[lam], *cp[lam, d, v]) / ref[lam][d][v].cost
                  for (lam, d, v) in cp if ref[lam][d][v] is not None]
        print(f"coarse ×{f}  M·K searches + mapping: {t_c:.2f} s  ({t_task / t_c:.0f}× faster); "
              f"{len(cp)}/{n_found} paths; fine cost / optimum: median {np.median(ratios):.4f}, max {np.max(ratios):.4f}")

    # A clustered scenario: points in the central quarter, corridor windows vs the whole raster.
    rng = np.random.default_rng(a.seed + 2)
    cs = {f"v{i}": p for i, p in enumerate(points(base, a.starts, rng, 0.375, 0.625))}
    cd = {f"d{j}": p for j, p in enumerate(points(base, a.demands, rng, 0.375, 0.625))}
    lam = LAMBDAS[1]
    areas = []

    def reader(win):
        areas.append(win.width * win.height)
        return costs[lam][win.row_off : win.row_off + win.height, win.col_off : win.col_off + win.width]

    full, t_full = timed(lambda: {d: search_demand(costs[lam], rc, cs) for d, rc in cd.items()})
    win, t_win = timed(lambda: {d: search_demand_windowed(reader, (n, n), rc, cs, margin_px=n // 16)
                                for d, rc in cd.items()})
    same = all((full[d][v] is None) == (win[d][v] is None) and (full[d][v] is None or full[d][v].cost == win[d][v].cost)
               for d in cd for v in cs)
    print(f"clustered M={len(cd)} searches, λ={lam}: whole raster {t_full:.1f} s, windowed {t_win:.1f} s "
          f"({len(areas)} windows, largest {max(areas) / n**2:.1%} of the raster; identical costs: {same})")


if __name__ == "__main__":
    main()
