"""Risk-aware assignment: how often each solver is optimal, its certificate, and speed at the target size.

    python benchmarks/bench_assignment.py [--instances 1000] [--large] [--loop]

1. Random instances of 2–5 vehicles × 1–3 demands × 1–3 paths per pair ×
   50–200 samples (per-path lognormal / beta / gamma efficiencies of scale
   0.5–3, some paths blocked in 2% or 10% of samples), α ∈ {0.05, 0.1, 0.3, 1},
   rounds = vehicles or demands at random, Δ = 0.05: the paper's SGA, the
   heuristic (local search from every distinct SGA set) and the default against
   the exact optimum (enumeration, one α at a time); and the default forced past
   enumeration (heuristic + MILP, time limit 10 s per α) on every 5th
   instance that has at most 3 vehicles and 100 samples.
2. --large: N = 50, M = 20, 5 paths per pair (K = 5000), S = 1000, 100 τ: the
   default for one α and for a 3-α sweep, with its certificate.
3. --loop: the lazy vectorised SGA against a plain loop SGA (N = 20, M = 10, K = 600).
4. --beyond N: N instances of 6 vehicles × 3 demands × 3 paths × 100 samples
   (531,441 assignments: past the default's enumeration limit), the heuristic
   and the paper's SGA against enumeration.
5. --demo RUN_DIR: a finished run's samples (plan/samples.npz, candidates.json)
   and its job file: default, heuristic, sga and
   the MILP per α of the job.
6. --large-milp SECONDS: the MILP of the large instance (built past MILP_LIMIT)
   from the heuristic, stopped after SECONDS: its bound and gap.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from riskflow.assignment import (
    MILP_LIMIT,
    CvarMilp,
    GreedyRuns,
    H,
    Problem,
    enumerate_optima,
    exact_bruteforce,
    exact_milp,
    gamma_auto,
    heuristic,
    milp_size,
    random_instance,
    sga,
    solve,
    sweep,
    tau_grid,
)
from riskflow.seeding import numpy_rng

ALPHAS = (0.05, 0.1, 0.3, 1.0)


def loop_sga(E, vehicle, demand, n_demands, alpha, taus, n_picks):
    """The SGA as written in the paper: loops over τ, rounds and candidates; Ĥ(S ∪ k, τ) per candidate."""
    best = None
    for tau in taus:
        per_demand = np.zeros((n_demands, E.shape[1]))
        f = np.zeros(E.shape[1])
        S, used = [], set()
        for _ in range(n_picks):
            top, pick = -np.inf, -1
            for k in range(len(E)):
                if vehicle[k] in used:
                    continue
                j = demand[k]
                h = H(f - per_demand[j] + np.maximum(per_demand[j], E[k]), tau, alpha)
                if h > top:
                    top, pick = h, k
            j = demand[pick]
            f = f - per_demand[j] + np.maximum(per_demand[j], E[pick])
            per_demand[j] = np.maximum(per_demand[j], E[pick])
            S.append(pick)
            used.add(vehicle[pick])
        h = H(f, tau, alpha)
        if best is None or h > best[0]:
            best = (h, tau, tuple(S))
    return best


def timed(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def optimality(n_instances: int) -> None:
    ratios: dict[str, list[float]] = {}
    times = dict.fromkeys(("exact", "sga", "heuristic", "default", "default past enumeration"), 0.0)
    forced = 0
    for i in range(n_instances):
        rng = numpy_rng(0, "bench-assignment", "sized", i)
        N, M, P, S = (int(rng.integers(2, 6)), int(rng.integers(1, 4)), int(rng.integers(1, 4)),
                      int(rng.integers(50, 201)))
        E, v, d = random_instance(rng, N, M, P, S)
        rounds = str(rng.choice(["vehicles", "demands"]))
        t = time.process_time()
        opt = {a: exact_bruteforce(E, v, d, N, M, a, rounds, max_assignments=10**6) for a in ALPHAS}
        times["exact"] += time.process_time() - t
        runs = {}
        for name, kw in (("sga", {"solver": "sga"}), ("heuristic", {"solver": "heuristic"}), ("default", {})):
            t = time.process_time()
            runs[name] = sweep(E, v, d, N, M, ALPHAS, 0.05, rounds=rounds, **kw)
            times[name] += time.process_time() - t
        if N <= 3 and S <= 100 and i % 5 == 0:
            t = time.process_time()
            runs["default past enumeration"] = sweep(E, v, d, N, M, ALPHAS, 0.05, rounds=rounds, max_enumerated=0,
                                                     time_limit=10.0)
            times["default past enumeration"] += time.process_time() - t
            forced += 1
        for name, res in runs.items():
            for a in ALPHAS:
                ratios.setdefault(name, []).append(res[a].cvar / opt[a].cvar if opt[a].cvar > 0 else 1.0)
                if name.startswith("default"):
                    ratios.setdefault(name + " certified optimal", []).append(float(res[a].optimal))
                    assert res[a].bound >= opt[a].cvar * (1 - 1e-7), "a bound below the optimum"
    print(f"{n_instances} instances of 2–5 vehicles × 1–3 demands × 1–3 paths × 50–200 samples, α ∈ {ALPHAS}, Δ = 0.05")
    for name, r in ratios.items():
        r = np.array(r)
        if name.endswith("certified optimal"):
            print(f"  {name:40s}: {r.mean():.2%} of {r.size} runs")
            continue
        n_inst = n_instances if name != "default past enumeration" else forced
        print(f"  {name:40s}: optimal {np.mean(r >= 1 - 1e-9):.2%} of {r.size} runs, mean ratio {r.mean():.5f}, "
              f"worst {r.min():.4f}; {times[name] / n_inst * 1e3:.0f} ms CPU per instance (4 α)")
    print(f"  exact (enumeration per α, the reference): {times['exact'] / n_instances * 1e3:.0f} ms CPU per instance")


def beyond(n: int) -> None:
    ratios: dict[str, list[float]] = {"sga": [], "heuristic": []}
    cpu = dict.fromkeys(("exact", "sga", "heuristic"), 0.0)
    for i in range(n):
        E, v, d = random_instance(numpy_rng(0, "bench-assignment", "beyond", i), 6, 3, 3, 100)
        p = Problem(E, v, d, 6, 3)
        c = time.process_time()
        opt = enumerate_optima(p, ALPHAS)
        cpu["exact"] += time.process_time() - c
        for name in ratios:
            c = time.process_time()
            got = sweep(E, v, d, 6, 3, ALPHAS, 0.05, solver=name)
            cpu[name] += time.process_time() - c
            ratios[name] += [got[a].cvar / opt[a].cvar for a in ALPHAS]
    print(f"beyond: {n} instances of 6 vehicles × 3 demands × 3 paths × 100 samples, α ∈ {ALPHAS}")
    for name, r in ratios.items():
        r = np.array(r)
        print(f"  {name:9s}: optimal {np.mean(r >= 1 - 1e-9):.2%} of {r.size} runs, mean ratio {r.mean():.5f}, "
              f"worst {r.min():.4f}; {cpu[name] / n:.2f} s CPU per instance (4 α)")
    print(f"  enumeration (the reference): {cpu['exact'] / n:.2f} s CPU per instance (4 α)")


def demo(run_dir: str, job_file: str) -> None:
    import json
    from pathlib import Path

    import yaml

    cands = json.loads((Path(run_dir) / "plan/candidates.json").read_text())["candidates"]
    with np.load(Path(run_dir) / "plan/samples.npz") as z:
        E = z["efficiency"]
    job = yaml.safe_load(Path(job_file).read_text())
    vehicles, demands = list(job["points"]["vehicles"]), list(job["points"]["demands"])
    veh = np.array([vehicles.index(c["vehicle"]) for c in cands])
    dem = np.array([demands.index(c["demand"]) for c in cands])
    a = job["assignment"]
    gamma = gamma_auto(E, dem, len(demands)) if a.get("gamma", "auto") == "auto" else a["gamma"]
    args = (E, veh, dem, len(vehicles), len(demands), a["alphas"], a.get("delta", 0.05), gamma, a.get("rounds", "vehicles"))
    got = {name: sweep(*args, solver=name) for name in ("default", "heuristic", "sga")}
    print(f"demo {run_dir}: K={len(E)} candidates, S={E.shape[1]} samples")
    for alpha in a["alphas"]:
        m = exact_milp(E, veh, dem, len(vehicles), len(demands), alpha, a.get("rounds", "vehicles"))
        d = got["default"][float(alpha)]
        print(f"  α={alpha:g}: default {d.cvar:.4f} ({d.solver}, {d.certificate_text()}), MILP {m.cvar:.4f}, "
              f"heuristic {got['heuristic'][float(alpha)].cvar:.4f}, sga {got['sga'][float(alpha)].cvar:.4f}; "
              + ", ".join(f"{cands[k]['vehicle']}→{cands[k]['demand']} λ={cands[k]['lambdas']}" for k in d.selected))


def clocked(fn):
    """(wall s, CPU s of this process, result)."""
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w, time.process_time() - c, out


def large() -> None:
    E, v, d = random_instance(numpy_rng(0, "bench-assignment", "large"), 50, 20, 5, 1000)
    gamma = gamma_auto(E, d, 20)
    delta = gamma / 99
    p = Problem(E, v, d, 50, 20)
    print(f"large: N=50, M=20, K={len(E)} candidates, S=1000, {len(tau_grid(delta, gamma))} τ, "
          f"MILP {milp_size(p):,} variables (limit {MILP_LIMIT:,}), {p.n_assignments():.3g} assignments")
    w, c, _ = clocked(lambda: GreedyRuns(p, delta, gamma))
    print(f"  SGA greedy runs (shared by a sweep): {w:.1f} s wall, {c:.1f} s CPU")
    for alpha in (0.05, 1.0):
        w, c, res = clocked(lambda: solve(E, v, d, 50, 20, alpha, delta, gamma))
        g = sga(E, v, d, 50, 20, alpha, delta, gamma)
        print(f"  α={alpha}: default {w:.1f} s wall, {c:.1f} s CPU, solver {res.solver}, CVaR {res.cvar:.4f} "
              f"(sga {g.cvar:.4f}, +{res.cvar / g.cvar - 1:.2%}), optimal {res.optimal}, bound {res.bound:.4f}, "
              f"gap {res.gap:.2%}")
    w, c, out = clocked(lambda: sweep(E, v, d, 50, 20, (0.05, 0.1, 1.0), delta, gamma))
    print(f"  3-α sweep (0.05, 0.1, 1): {w:.1f} s wall, {c:.1f} s CPU; "
          + ", ".join(f"α={a}: CVaR {r.cvar:.4f} bound {r.bound:.4f} gap {r.gap:.2%}" for a, r in out.items()))
    runs = GreedyRuns(p, delta, gamma)
    g = runs.pick(p, 0.1)
    for n in (1, 2, 3, 8):
        w, c, res = clocked(lambda: heuristic(p, runs, 0.1, max_starts=n))
        print(f"  α=0.1, local search from {n} start(s): {c:.1f} s CPU, CVaR {res.cvar:.4f} (+{res.cvar / g.cvar - 1:.2%} over sga)")


def large_milp(seconds: float) -> None:
    E, v, d = random_instance(numpy_rng(0, "bench-assignment", "large"), 50, 20, 5, 1000)
    gamma = gamma_auto(E, d, 20)
    p = Problem(E, v, d, 50, 20)
    runs = GreedyRuns(p, gamma / 99, gamma)
    for alpha in (0.05, 1.0):
        start = heuristic(p, runs, alpha)
        t = time.perf_counter()
        model = CvarMilp(p, max_variables=10**9)
        built = time.perf_counter() - t
        res = model.solve(alpha, start, time_limit=seconds)
        print(f"large MILP α={alpha}: built in {built:.0f} s, {time.perf_counter() - t - built:.0f} s of HiGHS "
              f"(limit {seconds:g} s): CVaR {res.cvar:.4f} (heuristic {start.cvar:.4f}), HiGHS bound "
              f"{res.bound:.4f}, gap {res.gap:.2%}; per-sample bound {start.bound:.4f} (gap {start.gap:.2%})")
        del model


def loop_comparison(repeats: int) -> None:
    alpha = 0.1
    Es, vs, ds = random_instance(numpy_rng(0, "bench-assignment", "common"), 20, 10, 3, 1000)
    gs = gamma_auto(Es, ds, 10)
    taus = tau_grid(gs / 99, gs)
    t_loop, ref = timed(lambda: loop_sga(Es, vs, ds, 10, alpha, taus, 20), 1)
    t_fast, fast = timed(lambda: sga(Es, vs, ds, 20, 10, alpha, gs / 99, gs), repeats)
    same = set(fast.selected) == set(ref[2]) and fast.tau_grid == ref[1]
    print(f"common: K={len(Es)}, S=1000, {len(taus)} τ: loop {t_loop:.2f} s, fast {t_fast:.3f} s "
          f"(median of {repeats}), ratio {t_loop / t_fast:.0f}x, same sets: {same}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--instances", type=int, default=1000)
    ap.add_argument("--large", action="store_true")
    ap.add_argument("--loop", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--beyond", type=int, default=0, metavar="N")
    ap.add_argument("--demo", nargs=2, metavar=("RUN_DIR", "JOB"), help="e.g. outputs/demo configs/demo.yaml")
    ap.add_argument("--large-milp", type=float, default=0, metavar="SECONDS")
    args = ap.parse_args()
    if args.instances:
        optimality(args.instances)
    if args.large:
        large()
    if args.loop:
        loop_comparison(args.repeats)
    if args.demo:
        demo(*args.demo)
    if args.beyond:
        beyond(args.beyond)
    if args.large_milp:
        large_milp(args.large_milp)


if __name__ == "__main__":
    main()
