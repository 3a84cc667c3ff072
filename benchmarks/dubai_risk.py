"""Does the risk riskflow predicts show up on the ground? Routes and assignments on one Dubai tile, scored on ground truth.

    OMP_NUM_THREADS=1 python benchmarks/dubai_risk.py --tile 5     # validate: choose settings here
    OMP_NUM_THREADS=1 python benchmarks/dubai_risk.py --tile 6     # test: report once per final setting
                                                                   # → data/dubai/figures/{surprise,total_efficiency_*}.png
    python benchmarks/scribbles.py --tile 6 --method tta --save /tmp/adapted && \
    OMP_NUM_THREADS=1 python benchmarks/dubai_risk.py --tile 6 --adapted /tmp/adapted   # each image adapted to its scribbles

For each image of the tile: one MC-dropout inference (whole image, T from configs/dubai.yaml) and,
with the same seed, S ≫ T passes (the first T identical) for the path efficiencies; then
`--scenarios` seeded scenarios of 3 vehicles and 2 demands on ground-truth-passable cells of the
image's largest passable region (≥ `--margin` px from anything impassable, points ≥ `--min-sep` px
apart). Per cost mode (riskflow.planning.cost) and λ: one search per demand on the cost map inflated by the
vehicle radius, as the pipeline plans. Per sampling configuration (blocking rule of
riskflow.planning.blocking, number of samples, or the seed authors' independent pixels): every candidate's
P(blocked), whose AUROC against "blocked in ground truth" says whether the samples predict the
ground, and the assignment (SGA + local search) per α, priced on the ground truth as a share of the
best ground-truth total efficiency any choice of candidates reaches. Ground-truth pixels without a
class (unlabeled, black) are priced at the predicted label.

What "blocked in truth" means depends on the rule, so that P(blocked) is scored against the event it
estimates. For the detour rules (`--rules detour probability_detour`, "detour D m", riskflow.planning.detour)
the truth is priced by the same rule: a route is blocked in truth when no detour within D exists on
the truth labels seen through the footprint rule, and its truth cost (hence the assignment shares)
is the detour's. For every other rule it is the old definition: the route crosses a truth-impassable
cell. The candidate table reports the AUROC against both ("crosses truth-impassable", "AUROC for
that"), so a detour AUROC is never compared unawares with a footprint AUROC on other positives.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from dubai_common import DATA, FIGURES, adapted_path, adapted_setup, hash_model, setup
from scipy import ndimage as ndi

from riskflow.assignment import break_ties, gamma_auto, sweep, total_efficiency
from riskflow.classes import NODATA_LABEL
from riskflow.perception import apply_lut, default_passes, grid_windows, novelty_map, stored_novelty
from riskflow.planning import (
    crossing_cost,
    detour,
    detour_costs,
    efficiency,
    expected_cost,
    footprint_cost,
    footprint_obstacles,
    impassable_probability,
    independent_sample_costs,
    inflate_obstacles,
    merge_candidates,
    novel_samples,
    novelty_cost,
    obstacles,
    path_weights,
    probability_obstacles,
    risk_cost,
    sample_costs,
    sample_field,
    sample_frequencies,
    sample_levels,
    search_demand,
    snap_to_passable,
)
from riskflow.reporting import (
    auroc,
    fig_surprise,
    fig_total_efficiency,
    path_label_costs,
    save_figure,
    surprise,
    truth_shares,
)
from riskflow.seeding import derive_seed, numpy_rng

VEHICLES, DEMANDS = ("v1", "v2", "v3"), ("d1", "d2")
SNAP_M = 2.0  # the pipeline's default points.snap_radius_m
MODES = ("variance", "p_impassable", "p_impassable_votes", "expected")
TILE_PX = 512  # configs/dubai.yaml inference.tile: what a resampling step would rerun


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


def perceive(s, im, T: int, S: int, cache: Path | None) -> dict:
    """One image's perception: label, variance and p_impassable of the first T passes, all S passes' labels.

    Both runs are the shipped setup's (s.stats: the job's method and temperature, same seed: the first T
    passes of the S are the inference's); cached on disk by (tile, image, T, S, model) when `cache` is
    given, so other settings rerun only planning and assignment.
    """
    adapt = "" if s.adapt == "none" else f"_{s.adapt}{s.adapt_weight:g}"
    stem, model = f"tile{s.tile}_{Path(im.name).stem}_{s.method}{adapt}_T{T}", hash_model(s)
    path = cache / f"{stem}_S{S}_{model}.npz" if cache else None
    for have in sorted(cache.glob(f"{stem}_S*_{model}.npz")) if cache else []:
        if int(have.stem.split("_S")[-1].split("_")[0]) >= S:  # more passes than asked: their first S are the same
            with np.load(have) as z:
                return {**{k: z[k] for k in z.files}, "samples": z["samples"][:S], "cached": np.array(True)}
    image, _ = im.read(0, 0, *im.shape)
    seed = derive_seed(s.seed, "dubai_risk", im.name)
    t0 = time.perf_counter()
    first = s.stats(image, seed, T)
    t1 = time.perf_counter()
    samples = s.stats(image, seed, S).samples if S > T else first.samples
    t2 = time.perf_counter()
    mismatch = float((samples[:T] != first.samples).mean())
    if mismatch > 1e-3:
        raise AssertionError(f"{im.name}: {mismatch:.2%} of the first {T} of {S} passes' labels differ from the inference's")
    out = {"label": first.label, "variance": first.variance, "p_imp": first.p_impassable, "samples": samples,
           "seconds": np.array([t1 - t0, t2 - t1]), "mismatch": np.array(mismatch)}
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **out)
    return out


def novelty_of(s, im, image: np.ndarray, cache: Path | None) -> np.ndarray:
    """The image's novelty (riskflow.perception.novelty, the checkpoint's statistics) as the infer stage makes it:
    on the colour-adapted image; cached beside the passes."""
    path = cache / f"tile{s.tile}_{Path(im.name).stem}_novelty_{hash_model(s)}.npy" if cache else None
    if path and path.exists():
        return np.load(path)
    _, lut = s.adaptation(grid_windows(image), s.adapt, s.adapt_weight)
    out = novelty_map(s.model, image if lut is None else apply_lut(image, lut), stored_novelty(s.meta))
    if path:
        np.save(path, out)
    return out


def cost_maps(s, stats: dict, T: int, lambdas: dict, penalty: float, radius_px: float, plan: str) -> dict[str, dict[float, np.ndarray]]:
    """Per cost mode and λ the planning map: obstacles inflated by the vehicle radius (the pipeline's cost stage),
    after dropping specks smaller than the vehicle (riskflow.planning.blocking.footprint_cost) when `plan` is footprint."""
    votes = sample_frequencies(stats["samples"][:T], len(s.names))
    p_imp, p_votes = stats["p_imp"], impassable_probability(votes, s.lut)
    label, var = stats["label"], stats["variance"]
    make = {
        "variance": lambda lam: risk_cost(label, var, s.lut, lam),
        "p_impassable": lambda lam: risk_cost(label, p_imp, s.lut, lam),
        "p_impassable_votes": lambda lam: risk_cost(label, p_votes, s.lut, lam),
        "expected": lambda lam: expected_cost(votes, var, s.lut, penalty, lam),  # class shares of the T samples, as the pipeline
    }
    finish = footprint_cost if plan == "footprint" else inflate_obstacles
    return {m: {lam: finish(make[m](lam), radius_px) for lam in lambdas[m]} for m in lambdas}


def detour_px(rule: str, pixel_size: float) -> float | None:
    """D in px of a rule named "detour D m" or "probability_detour D m", else None."""
    return float(rule.split()[1]) / pixel_size if "detour" in rule else None


def sampled(config: tuple[str, int], W, rows, cols, samples, obst, s, T: int, rng_key, cands=None, timing=None) -> np.ndarray:
    """(P, n) efficiency samples of the candidates under one sampling configuration (rule, n)."""
    rule, n = config
    if (d := detour_px(rule, s.pixel_size)) is not None:  # footprint (or probability) blocking, then a detour within D
        base = "probability" if rule.startswith("probability") else "footprint"
        costs = sample_costs(W, samples[:n, rows, cols], s.lut, s.pixel_size, obst[base][:n, rows, cols])
        t0, searched = time.perf_counter(), int(np.isinf(costs).sum())

        def field(win, idx):
            at = (idx, slice(win.row_off, win.row_off + win.height), slice(win.col_off, win.col_off + win.width))
            return sample_field(samples[at], obst[base][at], s.lut)

        out = efficiency(detour_costs(costs, cands, field, samples.shape[1:], d, s.pixel_size))
        if timing is not None:
            timing.append((rule, searched, time.perf_counter() - t0, int((out == 0).sum())))
        return out
    if rule == "independent":  # the seed authors' code: every pixel draws its own pass among the T
        rng = numpy_rng(s.seed, "dubai_risk", "independent", *rng_key)
        return efficiency(independent_sample_costs(W, samples[:T, rows, cols], s.lut, s.pixel_size, n, rng))
    return efficiency(sample_costs(W, samples[:n, rows, cols], s.lut, s.pixel_size, obst[rule][:n, rows, cols]))


def scenario(s, label, samples, obst, maps, truth_filled, truth_field, points, configs, alphas, delta, radius_m, T, key, timing,
             fb_map=None):
    """Candidates and assignments of one scenario for every cost mode and sampling configuration.

    label: the predicted label (from the first T passes); samples (S, H, W): every pass's labels. truth_field:
    the truth cost map by the footprint rule (+inf blocked), which prices the detour rules' truth (same rule as
    the samples); every other rule's truth is "crosses a truth-impassable cell" (the old definition, reported
    for the detour rules too as `truth_crosses`).
    fb_map: the fallback map (riskflow.planning.fallback, inflated as the others), searched for the pairs no λ connects.
    Returns (candidate rows, assignment rows, pair rows without a route, route rows for Fig. 9, crossed tiles).
    """
    shape = truth_filled.shape
    cands_out, assigned, missing, fig9, tiles = [], [], [], [], set()
    for mode, by_lam in maps.items():
        lams = sorted(by_lam)
        pts = {k: snapped(by_lam[lams[0]], p, SNAP_M / s.pixel_size) for k, p in zip(VEHICLES + DEMANDS, points)}
        starts = {v: pts[v] for v in VEHICLES}
        per_lambda = {lam: {d: search_demand(by_lam[lam], pts[d], starts) for d in DEMANDS} for lam in lams}
        cands, unreachable = merge_candidates(per_lambda)
        pairs = {(v, d) for v, d, _ in unreachable} - {(c.vehicle, c.demand) for c in cands}
        n_planned = len(cands)
        if fb_map is not None and pairs:  # the pipeline's plan stage: one fallback search per walled-off pair's demand
            per_d = {d: search_demand(fb_map, pts[d], {v: starts[v] for v, dd in pairs if dd == d}) for d in {d for _, d in pairs}}
            cands += merge_candidates({lams[0]: per_d})[0]
            pairs -= {(c.vehicle, c.demand) for c in cands}
        missing += [{"mode": mode, "key": key, "vehicle": v, "demand": d} for v, d in sorted(pairs)]
        if not cands:
            continue
        W, pixels = path_weights(cands, shape)
        rows, cols = np.unravel_index(pixels, shape)
        tiles |= set(zip(rows // TILE_PX, cols // TILE_PX))
        true = path_label_costs(W, truth_filled[rows, cols], s.lut, s.pixel_size)
        crosses = ~np.isfinite(true)
        if mode == "variance":
            pred = path_label_costs(W, label[rows, cols], s.lut, s.pixel_size)
            sur = surprise(true[:n_planned], pred[:n_planned])
            fig9 += [{"lam": lam, "surprise": sur[k], "vehicle": c.vehicle, "demand": c.demand}
                     for k, c in enumerate(cands[:n_planned]) for lam in c.lambdas]  # a fallback's predicted cost is +inf
        veh = np.array([VEHICLES.index(c.vehicle) for c in cands])
        dem = np.array([DEMANDS.index(c.demand) for c in cands])
        nv, nd = len(VEHICLES), len(DEMANDS)
        truths = {}
        for config in configs:
            d = detour_px(config[0], s.pixel_size)
            if d not in truths:
                t = true if d is None else np.array([detour(c.rows, c.cols, truth_field, d) * s.pixel_size for c in cands])
                truths[d] = (efficiency(t)[:, None], sweep(efficiency(t)[:, None], veh, dem, nv, nd, [1.0], solver="exact")[1.0].mean)
            true_e, oracle = truths[d]
            E = sampled(config, W, rows, cols, samples, obst, s, T, (*key, mode), cands, timing)
            pb = (E == 0).mean(axis=1)
            cands_out += [{"mode": mode, "config": config, "key": key, "p_blocked": float(pb[k]),
                           "truth_blocked": bool(true_e[k, 0] == 0), "truth_crosses": bool(crosses[k]),
                           "length_m": c.length_m(s.pixel_size), "fallback": k >= n_planned, "truth_e": float(true_e[k, 0])}
                          for k, c in enumerate(cands)]
            solved = sweep(E, veh, dem, nv, nd, alphas, delta, gamma_auto(E, dem, nd))
            pool = [solved[float(a)].selected for a in alphas]
            for a in alphas:
                r = solved[float(a)]
                tb = break_ties(E, dem, nd, a, [r.selected, *pool])
                sel = list([r.selected, *pool][tb.index])
                best = np.zeros(nd)
                np.maximum.at(best, dem[sel], true_e[sel, 0])
                assigned.append({
                    "mode": mode, "config": config, "key": key, "alpha": a, "pred_cvar": r.cvar, "pred_mean": r.mean,
                    "true": float(total_efficiency(true_e, dem, sel, nd)[0]), "oracle": oracle,
                    "true_solver": float(total_efficiency(true_e, dem, r.selected, nd)[0]), "tie_by": tb.by,
                    "unserved": int((best == 0).sum()), "blocked_paths": int(sum(true_e[k, 0] == 0 for k in sel)),
                    "f": r.f.tolist(),
                })
    return cands_out, assigned, missing, fig9, tiles


def config_name(config: tuple[str, int]) -> str:
    return f"{config[0]}, S = {config[1]}"


def blocking_table(cands: list[dict], modes, configs) -> None:
    """Per cost mode and sampling configuration: how P(blocked) separates truth-blocked from truth-passable routes."""
    print("| cost mode | sampling | candidates | blocked in truth | AUROC of P(blocked) | mean P(blocked): truth-blocked / "
          "truth-passable | P(blocked) > 0: truth-blocked / truth-passable | crosses truth-impassable | AUROC for that |"
          "\n|---|---|---|---|---|---|---|---|---|")
    for m in modes:
        for c in configs:
            rs = [r for r in cands if r["mode"] == m and r["config"] == c]
            if not rs:
                continue
            pb = np.array([r["p_blocked"] for r in rs])
            bad = np.array([r["truth_blocked"] for r in rs])
            cross = np.array([r["truth_crosses"] for r in rs])
            print(f"| {m} | {config_name(c)} | {len(rs)} | {bad.sum()} | {auroc(pb, bad):.3f} | "
                  f"{pb[bad].mean() if bad.any() else float('nan'):.3f} / {pb[~bad].mean():.3f} | "
                  f"{(pb[bad] > 0).sum()}/{bad.sum()} / {(pb[~bad] > 0).sum()}/{(~bad).sum()} | {cross.sum()} | {auroc(pb, cross):.3f} |")


def assignment_table(rows: list[dict], modes, configs, alphas, shown, tol: float = 0.01) -> dict:
    """Per cost mode, sampling configuration and α: truth efficiency as a share of the best possible, over scenarios.

    The assignment is the solver's with CVaR ties broken (riskflow.assignment.tie_breaking, pool: the solver's answers for
    every α); the solver's own pick is shown as its mean share.

    Also the paired count of scenarios where α's assignment does better / the same / worse on the truth than
    α = 1's (within `tol`), and the scenarios whose best predicted CVaR_α is 0 (every assignment ties at 0).
    """
    print("| cost mode | sampling | α | scenarios | truth / best possible: mean | worst | CVaR_α over scenarios "
          "| vs α = 1: better / same / worse | ties at CVaR 0 | solver's pick without tie-breaking: mean "
          "| demands unserved in truth | assigned paths blocked in truth |\n|---|---|---|---|---|---|---|---|---|---|---|---|")
    out = {}
    for m in modes:
        for c in configs:
            neutral = {r["key"]: r["true"] for r in rows if r["mode"] == m and r["config"] == c and r["alpha"] == 1.0}
            for a in alphas:
                rs = [r for r in rows if r["mode"] == m and r["config"] == c and r["alpha"] == a and r["oracle"] > 0]
                if not rs:
                    continue
                t = truth_shares([r["true"] for r in rs], [r["oracle"] for r in rs], a)
                better = sum(r["true"] > (1 + tol) * neutral[r["key"]] for r in rs) if neutral else 0
                worse = sum(r["true"] < (1 - tol) * neutral[r["key"]] for r in rs) if neutral else 0
                ties = sum(r["pred_cvar"] == 0 for r in rs)
                out[(m, c, a)] = {**t, "better": better, "worse": worse, "ties": ties}
                if a not in shown:
                    continue
                print(f"| {m} | {config_name(c)} | {a:g} | {t['n']} | {t['mean']:.3f} | {t['worst']:.3f} | {t['cvar']:.3f} "
                      f"| {better} / {len(rs) - better - worse} / {worse} | {ties} ({ties / len(rs):.0%}) "
                      f"| {np.mean([r['true_solver'] / r['oracle'] for r in rs]):.3f} "
                      f"| {sum(r['unserved'] for r in rs)} | {sum(r['blocked_paths'] for r in rs)} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA, help="the dubai-aerial folder")
    ap.add_argument("--tile", type=int, default=6, help="5 validates (choose here), 6 tests (report)")
    ap.add_argument("--scenarios", type=int, default=3, help="scenarios (3 vehicles, 2 demands) per image")
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    rules = ["any_pixel", "footprint", "independent", "probability", "detour", "probability_detour"]
    ap.add_argument("--rules", nargs="+", default=rules[:5], choices=rules, help="per-sample blocking rules compared")
    ap.add_argument("--detour-m", type=float, nargs="+", default=[5.0], help="rule detour: the corridor bounds D compared")
    ap.add_argument("--lambdas", type=float, nargs="+", default=[0, 50, 200, 1000], help="λ of cost mode variance")
    ap.add_argument("--p-lambdas", type=float, nargs="+", default=[0, 2, 5, 20], help="λ of the p_impassable modes")
    ap.add_argument("--e-lambdas", type=float, nargs="+", default=[0, 200, 1000], help="λ of cost mode expected")
    ap.add_argument("--penalty", type=float, default=10.0, help="expected mode: cost per unit impassable probability")
    ap.add_argument("--fallback", choices=("probable_crossing", "none"), default="probable_crossing", help="planning.fallback")
    ap.add_argument("--fallback-penalty", type=float, default=20.0, help="planning.fallback_penalty")
    ap.add_argument("--fallback-sure", type=float, default=0.99, help="planning.fallback_sure")
    ap.add_argument("--novelty-weight", type=float, default=0.0,
                    help="cost: + weight·(novelty − 1)⁺ on every map (riskflow.planning.novelty_cost)")
    ap.add_argument("--novel-prior", action="store_true",
                    help="path samples: a novel cell's class drawn from the training class shares (riskflow.planning.novel_samples)")
    ap.add_argument("--novel-block", type=int, default=8, help="--novel-prior: one draw per block of this many px a side")
    ap.add_argument("--radius-m", type=float, default=1.0, help="vehicle radius (planning.vehicle_radius_m)")
    ap.add_argument("--plan", choices=("inflate", "footprint"), default="inflate",
                    help="planning map: predicted obstacles inflated, or specks < π r² dropped first")
    ap.add_argument("--full", action="store_true", help="the assignment table for every α (else α = 0.01, 0.1, 1)")
    ap.add_argument("--alphas", type=float, nargs="+", default=[0.01, 0.05, 0.1, 0.25, 0.5, 1.0])
    ap.add_argument("--delta", type=float, default=0.05)
    ap.add_argument("--min-sep", type=float, default=250.0, help="px between any two points of a scenario")
    ap.add_argument("--margin", type=float, default=6.0, help="px from the nearest truth-impassable cell")
    ap.add_argument("--samples", type=int, help="MC-dropout passes T of the inference (default: the job's)")
    ap.add_argument("--passes", type=int, default=200, help="MC passes S ≥ T for the path efficiencies")
    ap.add_argument("--method", help="uncertainty method (default: the job's inference.uncertainty)")
    ap.add_argument("--checkpoint", type=Path, help="a model other than the job's (data/dubai/model.pt)")
    ap.add_argument("--adapt", choices=("none", "colour"), help="test-time adaptation (default: the job's inference.adapt)")
    ap.add_argument("--adapt-weight", type=float, help="its weight (default: the job's inference.adapt_weight)")
    ap.add_argument("--images", type=int, help="only the first N images (quick looks)")
    ap.add_argument("--cache", type=Path, help="keep each image's MC passes here (reruns skip inference)")
    ap.add_argument("--adapted", type=Path, help="each image with its own model adapted to its scribbles, from this "
                    "folder of benchmarks/scribbles.py --save (the share and seed below)")
    ap.add_argument("--adapted-share", type=float, default=0.01, help="--adapted: the scribbles' share")
    ap.add_argument("--adapted-seed", type=int, default=0, help="--adapted: the annotator's seed")
    ap.add_argument("--json", type=Path, help="write every candidate and assignment row here")
    ap.add_argument("--figures", type=Path, default=FIGURES)
    args = ap.parse_args()
    s = setup(args.data, tile=args.tile, method=args.method, checkpoint=args.checkpoint)
    s.adapt = args.adapt or s.adapt
    s.adapt_weight = s.adapt_weight if args.adapt_weight is None else args.adapt_weight
    T = default_passes(s.method, s.model, args.samples or s.samples)
    S = max(T, default_passes(s.method, s.model, args.passes))
    lambdas = {"variance": args.lambdas, "p_impassable": args.p_lambdas, "p_impassable_votes": args.p_lambdas,
               "expected": args.e_lambdas}
    lambdas = {m: sorted({0.0, *map(float, lambdas[m])}) for m in args.modes}
    all_configs = {"any_pixel": [("any_pixel", T), ("any_pixel", S)], "footprint": [("footprint", T), ("footprint", S)],
                   "independent": [("independent", S)], "probability": [("probability", S)],
                   "detour": [(f"detour {d:g} m", n) for d in args.detour_m for n in (T, S)],
                   "probability_detour": [(f"probability_detour {d:g} m", S) for d in args.detour_m]}
    configs = list(dict.fromkeys(c for rule in args.rules for c in all_configs[rule]))  # S = T: one of each
    radius_px = args.radius_m / s.pixel_size
    images = s.images[: args.images]
    cands, assigned, missing, fig9, times, tiles, timing, novel_share = [], [], [], [], [], [0, 0], [], []
    t_all = time.perf_counter()
    adapted = {im.name: adapted_path(args.adapted, args.tile, im.name, args.adapted_share, args.adapted_seed) for im in images} if args.adapted else {}
    if missing_models := [str(p) for p in adapted.values() if not p.exists()]:
        raise SystemExit(f"--adapted: no adapted model {missing_models[0]} (benchmarks/scribbles.py --save {args.adapted})")
    base = s
    for im in images:
        s = adapted_setup(base, adapted[im.name]) if adapted else base
        pixels, truth = im.read(0, 0, *im.shape)
        stats = perceive(s, im, T, S, args.cache)
        nov = novelty_of(s, im, pixels, args.cache) if args.novelty_weight > 0 or args.novel_prior else None
        samples = stats["samples"]  # the path samples' labels; the cost maps keep the network's
        if args.novel_prior:
            samples = novel_samples(samples, nov, stored_novelty(s.meta).counts,
                                    numpy_rng(s.seed, "dubai_risk", "novel_prior", im.name), block_px=args.novel_block)  # fmt: skip
        novel_share.append(None if nov is None else float((nov > 1).mean()))
        t2 = time.perf_counter()
        obst = {rule: obstacles(samples, s.lut, radius_px, rule) for rule in ("any_pixel", "footprint")
                if rule in args.rules or (rule == "footprint" and "detour" in args.rules)}
        if "probability" in args.rules or "probability_detour" in args.rules:
            levels = sample_levels(S, numpy_rng(s.seed, "dubai_risk", "levels", im.name))
            obst["probability"] = probability_obstacles(stats["p_imp"], levels, radius_px)
        t3 = time.perf_counter()
        times.append((*stats["seconds"], t3 - t2))
        maps = cost_maps(s, stats, T, lambdas, args.penalty, radius_px, args.plan)
        fb_map = None if args.fallback == "none" else (footprint_cost if args.plan == "footprint" else inflate_obstacles)(
            crossing_cost(stats["label"], stats["p_imp"], s.lut, args.fallback_penalty, args.fallback_sure), radius_px)
        if args.novelty_weight > 0:
            maps = {m: {lam: novelty_cost(c, nov, args.novelty_weight) for lam, c in by.items()} for m, by in maps.items()}
            fb_map = None if fb_map is None else novelty_cost(fb_map, nov, args.novelty_weight)
        truth_filled = np.where(truth == NODATA_LABEL, stats["label"], truth)
        truth_field = sample_field(truth_filled[None], footprint_obstacles(truth_filled[None], s.lut, radius_px), s.lut)[0]
        passable = np.isfinite(s.lut[truth])
        crossed = set()
        for j in range(args.scenarios):
            rng = numpy_rng(s.seed, "dubai_risk", im.name, j)
            points = pick_points(passable, len(VEHICLES) + len(DEMANDS), rng, args.min_sep, args.margin)
            c, a, m, f9, t = scenario(s, stats["label"], samples, obst, maps, truth_filled, truth_field, points, configs,
                                      args.alphas, args.delta, args.radius_m, T, (im.name, j), timing, fb_map)
            cands += c
            assigned += a
            missing += m
            fig9 += f9
            crossed |= t
        tiles[0] += len(crossed)
        tiles[1] += -(-im.shape[0] // TILE_PX) * -(-im.shape[1] // TILE_PX)
        made = " (cached: times of the run that made it)" if "cached" in stats else ""
        print(f"{im.name}: {im.shape[0]}×{im.shape[1]}{made}, T = {T} passes {times[-1][0]:.1f} s, S passes {times[-1][1]:.1f} s, "
              f"blocking masks {t3 - t2:.1f} s, labels of {float(stats['mismatch']):.1e} of the first T differ, routes cross {len(crossed)} of its {TILE_PX}² tiles", flush=True)
    s = base
    seconds = time.perf_counter() - t_all
    tT, tS, tB = np.sum(times, axis=0)
    n_scen = len(images) * args.scenarios
    adapt_note = s.adapt if s.adapt == "none" else f"{s.adapt} weight {s.adapt_weight:g}"
    print(f"\ntile {args.tile}: {len(images)} images × {args.scenarios} scenarios of {len(VEHICLES)} vehicles and "
          f"{len(DEMANDS)} demands ({n_scen} scenarios), {s.method} (temperature {s.temperature:.3f}, adapt {adapt_note}), T = {T}, S = {S}, vehicle radius {args.radius_m:g} m "
          f"{f'; each image adapted to its scribbles ({args.adapted_share:g}, seed {args.adapted_seed}, its own temperature) ' if adapted else ''}"
          f"({radius_px:g} px), planning map: {args.plan}; {seconds:.0f} s in all")
    if args.novelty_weight > 0 or args.novel_prior:
        print(f"novel ground: novelty weight {args.novelty_weight:g}, novel prior {'on, block ' + str(args.novel_block) + ' px' if args.novel_prior else 'off'}; "
              f"novel share per image {', '.join(f'{v:.1%}' for v in novel_share)}")
    print(f"MC passes: T = {T} over whole images {tT:.0f} s, S = {S} {tS:.0f} s ({tS / tT:.1f}×); per-sample blocking "
          f"masks of both rules {tB:.0f} s. Candidate routes cross {tiles[0]} of {tiles[1]} {TILE_PX}² tiles "
          f"({tiles[0] / max(tiles[1], 1):.0%}): a resampling step on those only would cost ≈ "
          f"{tS * tiles[0] / max(tiles[1], 1):.0f} s")
    for mode, lams in lambdas.items():
        pairs = n_scen * len(VEHICLES) * len(DEMANDS)
        print(f"cost mode {mode} (λ = {', '.join(f'{v:g}' for v in lams)}"
              f"{f', penalty {args.penalty:g}' if mode == 'expected' else ''}): "
              f"{sum(r['mode'] == mode for r in missing)} of {pairs} pairs without any route")
        fb = [r for r in cands if r["mode"] == mode and r["fallback"] and r["config"] == configs[-1]]
        if fb:
            e = np.array([r["truth_e"] for r in fb])
            print(f"  fallback routes ({args.fallback}, penalty {args.fallback_penalty:g}, sure {args.fallback_sure:g}): {len(fb)}, "
                  f"truth-passable {np.mean(e > 0):.0%}, truth efficiency mean {e.mean():.2f} (of the passable {e[e > 0].mean() if (e > 0).any() else 0:.2f}), "
                  f"mean P(blocked) {np.mean([r['p_blocked'] for r in fb]):.2f}")
    for rule in dict.fromkeys(t[0] for t in timing):
        n, sec, left = (sum(t[k] for t in timing if t[0] == rule) for k in (1, 2, 3))
        print(f"rule {rule}: {n} blocked route-samples searched in {sec:.1f} s ({1e3 * sec / max(n, 1):.1f} ms each), "
              f"{left} still blocked (no detour within D)")
    print()
    blocking_table(cands, args.modes, configs)
    print()
    shown = args.alphas if args.full else [a for a in args.alphas if a in (0.01, 0.1, 1.0)]
    summary = assignment_table(assigned, args.modes, configs, args.alphas, shown)
    if args.json:
        args.json.write_text(json.dumps({"candidates": cands, "assigned": [{k: v for k, v in r.items() if k != "f"} for r in assigned],
                                         "missing": missing, "args": {k: str(v) for k, v in vars(args).items()}}))
    main_cfg = ("variance", next((c for c in configs if c[0].startswith("detour") and c[1] == S), ("footprint", S)))
    if args.tile == 6 and fig9 and (*main_cfg, args.alphas[0]) in summary:
        save_figure(fig_surprise(fig9), args.figures / "surprise.png")
        shares = {a: np.array([r["true"] / r["oracle"] for r in assigned if (r["mode"], r["config"]) == main_cfg
                               and r["alpha"] == a and r["oracle"] > 0]) for a in args.alphas}
        fig = fig_total_efficiency(shares, {a: summary[(*main_cfg, a)]["cvar"] for a in args.alphas if (*main_cfg, a) in summary})
        fig.axes[0].set_ylabel("truth total efficiency / best possible among the candidates")
        fig.axes[0].set_title(f"Dubai tile 6 priced on ground truth, {main_cfg[0]} costs, {main_cfg[1][0]} blocking, S = {S}")
        save_figure(fig, args.figures / "total_efficiency_truth.png")
        print(f"\nwrote {args.figures}/surprise.png, total_efficiency_truth.png")


if __name__ == "__main__":
    main()
