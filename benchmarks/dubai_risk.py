"""Does risk-awareness pay off on real imagery? Routes and assignments on Dubai tile 6, scored on ground truth.

    OMP_NUM_THREADS=1 python benchmarks/dubai_risk.py     # → data/dubai/figures/{surprise,total_efficiency_*}.png

For each tile-6 image: one MC-dropout inference (whole image, T from configs/dubai.yaml), then
`--scenarios` seeded scenarios of 3 vehicles and 2 demands on ground-truth-passable cells of the
image's largest passable region (≥ `--margin` px from anything impassable, points ≥ `--min-sep` px
apart). Per λ: one search per demand on C(label) + λ·Var, and per route its length, cost under
the predicted labels, cost under the ground truth, surprise (paper Fig. 9) and whether it crosses
a ground-truth-impassable cell. Then the candidates of every λ go to the assignment (SGA + local
search) for each α, and each α's assignment is priced on the ground truth (Fig. 10 style).
Ground-truth pixels without a class (unlabeled, black) are priced at the predicted label.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from dubai_common import DATA, FIGURES, setup
from scipy import ndimage as ndi

from riskflow.assignment import gamma_auto, sweep, total_efficiency
from riskflow.classes import NODATA_LABEL
from riskflow.cost import risk_cost
from riskflow.evaluation import path_label_costs, surprise
from riskflow.mc_dropout import default_passes
from riskflow.path_samples import efficiency, path_weights, sample_costs
from riskflow.planning import merge_candidates, search_demand, snap_to_passable
from riskflow.figures import fig_surprise, fig_total_efficiency, save_figure
from riskflow.risk import cvar
from riskflow.seeding import derive_seed, numpy_rng

VEHICLES, DEMANDS = ("v1", "v2", "v3"), ("d1", "d2")
SNAP_M = 2.0  # the pipeline's default points.snap_radius_m


def pick_points(passable: np.ndarray, n: int, rng: np.random.Generator, min_sep: float, margin: float) -> list[tuple[int, int]]:
    """n cells of the largest 8-connected passable region, ≥ margin px inside it, pairwise ≥ min_sep px apart.

    The separation is halved after 2000 failed draws, so a small region still yields n points.
    """
    regions, count = ndi.label(passable, structure=np.ones((3, 3)))
    if count == 0:
        raise ValueError("no passable ground-truth cell")
    largest = 1 + int(np.argmax(np.bincount(regions.ravel())[1:]))
    inside = ndi.distance_transform_edt(regions == largest) >= margin
    cells = np.argwhere(inside if inside.any() else regions == largest)
    chosen: list[np.ndarray] = []
    tries = 0
    while len(chosen) < n:
        p = cells[rng.integers(len(cells))]
        if all(np.hypot(*(p - q)) >= min_sep for q in chosen):
            chosen.append(p)
        tries += 1
        if tries % 2000 == 0:
            min_sep /= 2
    return [(int(r), int(c)) for r, c in chosen]


def snapped(cost: np.ndarray, rc: tuple[int, int], radius_px: float) -> tuple[int, int]:
    """The point moved onto predicted-passable ground within radius_px, as the pipeline's plan stage does; else unmoved."""
    try:
        return snap_to_passable(cost, rc, radius_px)[0]
    except ValueError:
        return rc  # on predicted-impassable ground: the searches report no route


def scenario(s, stats, truth_filled, points, lambdas, alphas, delta, crossed: list):
    """Routes per λ and assignments per α of one scenario; appends to `crossed` what each λ = 0 route crosses.

    Returns (route rows, assignment rows, Fig. 10 inputs (f, CVaR and truth per α, number of distinct
    assignments), points left on predicted-impassable ground).
    """
    shape = truth_filled.shape
    radius = SNAP_M / s.pixel_size
    costs = {lam: risk_cost(stats.label, stats.variance, s.lut, lam) for lam in lambdas}
    pts = {k: snapped(costs[0.0], p, radius) for k, p in zip(VEHICLES + DEMANDS, points)}
    stranded = sum(not np.isfinite(costs[0.0][p]) for p in pts.values())
    starts = {v: pts[v] for v in VEHICLES}
    per_lambda = {lam: {d: search_demand(costs[lam], pts[d], starts) for d in DEMANDS} for lam in lambdas}
    cands, _ = merge_candidates(per_lambda)
    routes: list[dict] = [
        {"lam": lam, "vehicle": v, "demand": d, "path": None}
        for lam in lambdas for d in DEMANDS for v in VEHICLES if per_lambda[lam][d][v] is None
    ]
    if not cands:
        return routes, [], None, stranded
    W, pixels = path_weights(cands, shape)
    rows, cols = np.unravel_index(pixels, shape)
    truth_at = truth_filled[rows, cols]
    pred = path_label_costs(W, stats.label[rows, cols], s.lut, s.pixel_size)
    true = path_label_costs(W, truth_at, s.lut, s.pixel_size)
    wall_m = W @ (~np.isfinite(s.lut[truth_at])).astype(float) * s.pixel_size
    sur = surprise(true, pred)
    E = efficiency(sample_costs(W, stats.samples[:, rows, cols], s.lut, s.pixel_size))
    for k, c in enumerate(cands):
        if 0.0 in c.lambdas:  # what the λ = 0 route crosses: (truth, predicted) labels and variances
            idx = W.indices[W.indptr[k] : W.indptr[k + 1]]
            bad = ~np.isfinite(s.lut[truth_at[idx]])
            crossed.append((truth_at[idx][bad], stats.label[rows, cols][idx][bad], stats.variance[rows, cols][idx], bad))
        for lam in c.lambdas:
            routes.append({"lam": lam, "vehicle": c.vehicle, "demand": c.demand, "path": k, "length_m": c.length_m(s.pixel_size),
                           "pred": pred[k], "true": true[k], "surprise": sur[k], "wall_m": wall_m[k],
                           "p_blocked": float((E[k] == 0).mean())})
    veh = np.array([VEHICLES.index(c.vehicle) for c in cands])
    dem = np.array([DEMANDS.index(c.demand) for c in cands])
    nv, nd = len(VEHICLES), len(DEMANDS)
    true_e = efficiency(true)[:, None]
    oracle = sweep(true_e, veh, dem, nv, nd, [1.0], solver="exact")[1.0].mean
    solved = sweep(E, veh, dem, nv, nd, alphas, delta, gamma_auto(E, dem, nd))
    assigned = []
    for a in alphas:
        r = solved[float(a)]
        got = float(total_efficiency(true_e, dem, r.selected, nd)[0])
        best = np.zeros(nd)
        np.maximum.at(best, dem[list(r.selected)], true_e[list(r.selected), 0])
        assigned.append({
            "alpha": a, "pred_cvar": r.cvar, "pred_mean": r.mean, "true": got, "oracle": oracle,
            "unserved": int((best == 0).sum()), "blocked_paths": int(sum(true_e[k, 0] == 0 for k in r.selected)),
            "mean_lambda": float(np.mean([np.mean(cands[k].lambdas) for k in r.selected])),
        })
    example = {"f": {a: solved[float(a)].f for a in alphas}, "cvar": {a: solved[float(a)].cvar for a in alphas},
               "truth": {row["alpha"]: row["true"] for row in assigned},
               "distinct": len({frozenset(r.selected) for r in solved.values()})}
    return routes, assigned, example, stranded


def _median(v) -> str:
    v = np.asarray(v, float)
    return f"{np.median(v):.0f}" if v.size else "–"


def route_table(routes: list[dict], lambdas, tol: float = 0.01) -> None:
    """Per λ: routes, medians, ground-truth-impassable crossings, whether the MC samples flag them, change against λ = 0.

    A route's truth cost counts as changed against the same pair's λ = 0 route when it differs by more than `tol`.
    """
    base = {(r["key"], r["vehicle"], r["demand"]): r for r in routes if r["lam"] == 0.0 and r["path"] is not None}
    print("| λ | routes | no route | median length m | median predicted cost | median truth cost | median surprise "
          "| cross truth-impassable | mean m inside it | flagged P(blocked) > 0: truth-blocked / truth-passable "
          "| truth cost vs λ=0: lower / same / higher | λ=0 blocked → passable |\n|---|---|---|---|---|---|---|---|---|---|---|---|")
    for lam in lambdas:
        rs = [r for r in routes if r["lam"] == lam and r["path"] is not None]
        missing = sum(r["lam"] == lam and r["path"] is None for r in routes)
        ok = [r for r in rs if np.isfinite(r["true"])]
        bad = [r for r in rs if not np.isfinite(r["true"])]
        lower = higher = fixed = 0
        for r in rs:
            b = base[(r["key"], r["vehicle"], r["demand"])]
            lower += r["true"] < (1 - tol) * b["true"]
            higher += r["true"] > (1 + tol) * b["true"]
            fixed += not np.isfinite(b["true"]) and np.isfinite(r["true"])
        print(f"| {lam:g} | {len(rs)} | {missing} | {_median([r['length_m'] for r in rs])} | {_median([r['pred'] for r in rs])} "
              f"| {_median([r['true'] for r in ok])} | {_median([r['surprise'] for r in ok])} "
              f"| {len(bad)} ({len(bad) / max(len(rs), 1):.0%}) | {np.mean([r['wall_m'] for r in rs]):.1f} "
              f"| {sum(r['p_blocked'] > 0 for r in bad)}/{len(bad)} / {sum(r['p_blocked'] > 0 for r in ok)}/{len(ok)} "
              f"| {lower} / {len(rs) - lower - higher} / {higher} | {fixed} |")


def crossing_note(crossed: list, names: list[str]) -> None:
    """What the λ = 0 routes cross where the truth is impassable, and the variance there against their other cells."""
    truth = np.concatenate([c[0] for c in crossed])
    pred = np.concatenate([c[1] for c in crossed])
    var_bad = np.concatenate([c[2][c[3]] for c in crossed])
    var_ok = np.concatenate([c[2][~c[3]] for c in crossed])
    pairs, counts = np.unique(np.stack([truth, pred]), axis=1, return_counts=True)
    order = np.argsort(-counts)
    parts = ", ".join(f"{names[pairs[0, i]]} predicted {names[pairs[1, i]]} {counts[i]}" for i in order)
    print(f"\nλ = 0 routes cross {truth.size} truth-impassable cells: {parts}. Variance there: median "
          f"{np.median(var_bad):.4f} (90th pct {np.percentile(var_bad, 90):.4f}); on their other cells "
          f"{np.median(var_ok):.4f} ({np.percentile(var_ok, 90):.4f})")


def assignment_table(rows: list[dict], alphas, tol: float = 0.01) -> dict[float, np.ndarray]:
    """Per α over scenarios: truth efficiency as a share of the ground-truth-best choice among the candidates.

    Also the paired count of scenarios where α's assignment does better / the same / worse on the truth than α = 1's.
    """
    none = sum(r["oracle"] == 0 for r in rows if r["alpha"] == alphas[0])
    print(f"{none} scenarios with candidates have none passable in truth (left out below)")
    print("| α | scenarios | truth / best possible: mean | worst | CVaR_α over scenarios | vs α = 1: better / same / worse "
          "| demands unserved in truth | assigned paths blocked in truth | mean λ of assigned paths | predicted CVaR (mean) |\n"
          "|---|---|---|---|---|---|---|---|---|---|")
    neutral = {r["key"]: r["true"] for r in rows if r["alpha"] == 1.0}
    shares = {}
    for a in alphas:
        rs = [r for r in rows if r["alpha"] == a and r["oracle"] > 0]
        x = np.array([r["true"] / r["oracle"] for r in rs])
        shares[a] = x
        better = sum(r["true"] > (1 + tol) * neutral[r["key"]] for r in rs) if neutral else 0
        worse = sum(r["true"] < (1 - tol) * neutral[r["key"]] for r in rs) if neutral else 0
        print(f"| {a:g} | {len(rs)} | {x.mean():.3f} | {x.min():.3f} | {cvar(x, a):.3f} | {better} / {len(rs) - better - worse} / {worse} "
              f"| {sum(r['unserved'] for r in rs)} | {sum(r['blocked_paths'] for r in rs)} "
              f"| {np.mean([r['mean_lambda'] for r in rs]):.0f} | {np.mean([r['pred_cvar'] for r in rs]):.2f} |")
    return shares


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA, help="the dubai-aerial folder (tile6 is read)")
    ap.add_argument("--scenarios", type=int, default=3, help="scenarios (3 vehicles, 2 demands) per image")
    ap.add_argument("--lambdas", type=float, nargs="+", default=[0, 25, 50, 100, 200, 500, 1000])
    ap.add_argument("--alphas", type=float, nargs="+", default=[0.01, 0.05, 0.1, 0.25, 0.5, 1.0])
    ap.add_argument("--delta", type=float, default=0.05)
    ap.add_argument("--min-sep", type=float, default=250.0, help="px between any two points of a scenario")
    ap.add_argument("--margin", type=float, default=6.0, help="px from the nearest truth-impassable cell")
    ap.add_argument("--samples", type=int, help="passes T of the job's uncertainty method (default: the job's)")
    ap.add_argument("--method", help="uncertainty method (default: the job's inference.uncertainty)")
    ap.add_argument("--figures", type=Path, default=FIGURES)
    args = ap.parse_args()
    lambdas = sorted({0.0, *map(float, args.lambdas)})
    s = setup(args.data, method=args.method)
    T = default_passes(s.method, s.model, args.samples or s.samples)
    routes, assigned, example, stranded, crossed = [], [], None, 0, []
    t0 = time.perf_counter()
    for im in s.images:
        image, truth = im.read(0, 0, *im.shape)
        stats = s.stats(image, derive_seed(s.seed, "dubai_risk", im.name), T)
        truth_filled = np.where(truth == NODATA_LABEL, stats.label, truth)
        passable = np.isfinite(s.lut[truth])
        for j in range(args.scenarios):
            rng = numpy_rng(s.seed, "dubai_risk", im.name, j)
            points = pick_points(passable, len(VEHICLES) + len(DEMANDS), rng, args.min_sep, args.margin)
            r, a, ex, n = scenario(s, stats, truth_filled, points, lambdas, args.alphas, args.delta, crossed)
            routes += [{**x, "key": (im.name, j)} for x in r]
            assigned += [{**x, "key": (im.name, j)} for x in a]
            if ex and (example is None or ex["distinct"] > example["distinct"]):
                example = {**ex, "label": f"{im.name}, scenario {j}"}
            stranded += n
    seconds = time.perf_counter() - t0
    print(f"tile 6: {len(s.images)} images × {args.scenarios} scenarios of {len(VEHICLES)} vehicles and {len(DEMANDS)} demands, "
          f"{s.method}, T = {T}, temperature {s.temperature:.3f}, λ = {', '.join(f'{v:g}' for v in lambdas)}; {seconds:.0f} s")
    n_points = len(s.images) * args.scenarios * (len(VEHICLES) + len(DEMANDS))
    print(f"{stranded} of {n_points} points lie on predicted-impassable ground with no passable cell within {SNAP_M:g} m\n")
    route_table(routes, lambdas)
    crossing_note(crossed, s.names)
    print()
    shares = assignment_table(assigned, args.alphas)
    found = [r for r in routes if r["path"] is not None]
    save_figure(fig_surprise(found), args.figures / "surprise.png")
    fig = fig_total_efficiency(shares, {a: cvar(x, a) for a, x in shares.items()})
    ax = fig.axes[0]
    ax.set_ylabel("truth total efficiency / best possible among the candidates")
    ax.set_title(f"Assignments on Dubai tile 6 priced on ground truth ({len(shares[args.alphas[0]])} scenarios)")
    save_figure(fig, args.figures / "total_efficiency_truth.png")
    fig = fig_total_efficiency(example["f"], example["cvar"], example["truth"])
    fig.axes[0].set_title(f"{example['label']} ({example['distinct']} distinct assignments): f(S, y) over the T = {T} MC samples")
    save_figure(fig, args.figures / "total_efficiency_example.png")
    print(f"\nwrote {args.figures}/surprise.png, total_efficiency_truth.png, total_efficiency_example.png")


if __name__ == "__main__":
    main()
