"""The evaluate stage: perception, paths and assignments scored against ground-truth labels.

Under sampling.blocking detour (or probability_detour) the ground truth is priced by the same rule as the samples
(riskflow.planning.detour): a candidate is blocked in truth when no detour within sampling.detour_m exists
on the truth labels, and its truth cost is the detour's; "crosses_impassable" keeps the plain
definition (a cell of the route is truth-impassable) and the blocking score reports both.
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import rasterio
from rasterio.windows import Window

from riskflow.assignment import sweep
from riskflow.classes import class_costs
from riskflow.perception import Scores, load_checkpoint
from riskflow.planning import (
    detour,
    footprint_obstacles,
    route_window,
    sample_field,
    window_margin,
)
from riskflow.reporting import auroc, path_label_costs, surprise

from ..artefacts import (
    LABEL,
    Evaluation,
    blocks,
    labels_at,
    load_assignment,
    load_candidates,
    load_evaluation,
    load_samples,
    path_matrix,
    write_evaluation,
)
from ..run import Run, Stage


def train_pixels(run: Run) -> dict[str, int] | None:
    """Training pixels per class, as the checkpoint recorded them (None if it did not)."""
    _, meta = load_checkpoint(run.job.model.checkpoint)
    counts = meta.get("train_class_pixels")
    return dict(zip([c["name"] for c in meta.get("classes", [])], counts)) if counts else None


def evaluate(run: Run) -> Evaluation:
    job, grid = run.job, run.grid
    names = [c.name for c in job.class_specs]
    scores = Scores(len(names))
    with (
        rasterio.open(run.dir.file(LABEL)) as pred_ds,
        rasterio.open(run.labels) as truth_ds,
        rasterio.open(run.dir.file("confidence.tif")) as conf_ds,
        rasterio.open(run.dir.file("nll.tif")) as nll_ds,
    ):
        for win in blocks(grid):
            scores.add(pred_ds.read(1, window=win), truth_ds.read(1, window=win), conf_ds.read(1, window=win), nll_ds.read(1, window=win))
    seg = scores.summary(names)
    seg["train_pixels"] = train_pixels(run)

    cands = load_candidates(run.dir.path).candidates
    lut = class_costs(job.class_specs)
    paths = []
    truth_eff = np.zeros(0)
    if cands:
        W, pixels = path_matrix(grid, cands)
        predicted = labels_at(run.dir.file(LABEL), pixels, grid.width)[0]
        truth_labels = labels_at(run.labels, pixels, grid.width)[0]
        # Unlabelled truth (255) says nothing about the ground: price it as predicted, not as a wall.
        truth_labels = np.where(truth_labels == 255, predicted, truth_labels)
        truth = path_label_costs(W, truth_labels, lut, grid.pixel_size)
        pred = path_label_costs(W, predicted, lut, grid.pixel_size)
        driven = truth_detours(run, cands, lut) if run.blocking.detours else truth
        with np.errstate(divide="ignore"):
            truth_eff = np.where(np.isfinite(driven), 1000.0 / driven, 0.0)
        s = surprise(truth, pred)
        for c, t, d, p, su, e in zip(cands, truth, driven, pred, s, truth_eff):
            paths.append(
                {
                    "path": c.id, "vehicle": c.vehicle, "demand": c.demand, "lambdas": c.lambdas,
                    "length_m": c.length_m, "predicted_cost_m": float(p), "truth_cost_m": float(t),
                    "surprise": float(su), "crosses_impassable": bool(not np.isfinite(t)), "truth_efficiency": float(e),
                    "blocked_in_truth": bool(not np.isfinite(d)), "truth_driven_cost_m": float(d),
                }
            )
    demands = list(job.points.demands)
    ids = {c.id: i for i, c in enumerate(cands)}
    best = best_possible(run, cands, truth_eff)
    per_alpha = []
    for r in load_assignment(run.dir.path).alphas:
        got = np.zeros(len(demands))
        for s in r.assignment:
            j = demands.index(s["demand"])
            got[j] = max(got[j], truth_eff[ids[s["path"]]])
        per_alpha.append({
            "alpha": r.alpha, "truth_total_efficiency": float(got.sum()), "best_possible": best,
            "truth_share": float(got.sum() / best) if best > 0 else None, "demands_unserved_in_truth": int((got == 0).sum()),
            "predicted_cvar": r.cvar, "predicted_mean": r.mean, "tied_at_cvar_zero": r.cvar == 0,
            "tie_break": r.tie_break,
        })
    return Evaluation(seg, paths, per_alpha, blocking_score(run, paths))


def truth_detours(run: Run, cands, lut: np.ndarray) -> np.ndarray:
    """(P,) truth cost in metres of each candidate by the detour rule: the footprint rule on the truth labels
    (unlabelled cells as predicted), a blocked route re-routed within sampling.detour_m; +inf if none exists."""
    grid = run.grid
    r_px, d_px = run.radius_px, run.blocking.detour_px
    m, fill = window_margin(r_px, max(grid.shape)), int(np.argmin(lut))
    out = np.empty(len(cands))
    with rasterio.open(run.labels) as truth_ds, rasterio.open(run.dir.file(LABEL)) as pred_ds:
        for i, c in enumerate(cands):
            rows, cols = np.asarray(c.rows, np.int64), np.asarray(c.cols, np.int64)
            w = route_window(rows, cols, int(np.ceil(d_px)) + 2, grid.shape)
            win = Window(w.col_off - m, w.row_off - m, w.width + 2 * m, w.height + 2 * m)
            truth = truth_ds.read(1, window=win, boundless=True, fill_value=fill)
            truth = np.where(truth == 255, pred_ds.read(1, window=win, boundless=True, fill_value=fill), truth)[None]
            field = sample_field(truth, footprint_obstacles(truth, lut, r_px), lut)[0]
            out[i] = detour(rows - win.row_off, cols - win.col_off, field, d_px) * grid.pixel_size
    return out


def best_possible(run: Run, cands, truth_eff: np.ndarray) -> float:
    """The best ground-truth total efficiency any feasible choice of the candidates reaches (exact solver)."""
    if not cands:
        return 0.0
    vehicles, demands = list(run.job.points.vehicles), list(run.job.points.demands)
    veh = np.array([vehicles.index(c.vehicle) for c in cands], dtype=np.int64)
    dem = np.array([demands.index(c.demand) for c in cands], dtype=np.int64)
    res = sweep(truth_eff[:, None], veh, dem, len(vehicles), len(demands), [1.0], rounds=run.job.assignment.rounds, solver="exact")
    return float(res[1.0].mean)


def blocking_score(run: Run, paths: list[dict]) -> dict:
    """Does P(blocked) predict the ground? Its AUROC for truth-blocked against truth-passable candidates."""
    samples = load_samples(run.dir.path)
    pb = samples.p_blocked
    bad = np.array([p["blocked_in_truth"] for p in paths], dtype=bool)
    crosses = np.array([p["crosses_impassable"] for p in paths], dtype=bool)
    return {
        "rule": run.job.sampling.blocking, "samples": int(samples.efficiency.shape[1]),
        "auroc_p_blocked": auroc(pb, bad) if len(paths) else float("nan"),
        "auroc_p_blocked_crosses_impassable": auroc(pb, crosses) if len(paths) else float("nan"),
        "truth_blocked": int(bad.sum()), "truth_passable": int((~bad).sum()),
        "mean_p_blocked_truth_blocked": float(pb[bad].mean()) if bad.any() else None,
        "mean_p_blocked_truth_passable": float(pb[~bad].mean()) if (~bad).any() else None,
    }


def run(run: Run) -> tuple[list[str], dict]:
    report = evaluate(run)
    return [write_evaluation(run.dir.path, report)], {"miou": report.segmentation["miou"]}


def settings(run: Run) -> tuple:
    return (run.input_hash(run.labels),)


def record(run: Run) -> None:
    run.rec.json("/evaluate/report", asdict(load_evaluation(run.dir.path)), "riskflow.Evaluation")


STAGE = Stage("evaluate", run, settings, record=record, applies=lambda job: job.input.synth is not None or job.input.labels is not None)
