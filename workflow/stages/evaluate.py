"""The evaluate stage: perception, paths and assignments scored against ground-truth labels."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import rasterio

from riskflow.checkpoint import load_checkpoint
from riskflow.classes import class_costs
from riskflow.evaluation import Scores, path_label_costs, surprise

from ..artefacts import (
    Evaluation,
    blocks,
    labels_at,
    load_assignment,
    load_candidates,
    load_evaluation,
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
        rasterio.open(run.dir.file("label.tif")) as pred_ds,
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
        predicted = labels_at(run.dir.file("label.tif"), pixels, grid.width)[0]
        truth_labels = labels_at(run.labels, pixels, grid.width)[0]
        # Unlabelled truth (255) says nothing about the ground: price it as predicted, not as a wall.
        truth_labels = np.where(truth_labels == 255, predicted, truth_labels)
        truth = path_label_costs(W, truth_labels, lut, grid.pixel_size)
        pred = path_label_costs(W, predicted, lut, grid.pixel_size)
        with np.errstate(divide="ignore"):
            truth_eff = np.where(np.isfinite(truth), 1000.0 / truth, 0.0)
        s = surprise(truth, pred)
        for c, t, p, su, e in zip(cands, truth, pred, s, truth_eff):
            paths.append(
                {
                    "path": c.id, "vehicle": c.vehicle, "demand": c.demand, "lambdas": c.lambdas,
                    "length_m": c.length_m, "predicted_cost_m": float(p), "truth_cost_m": float(t),
                    "surprise": float(su), "crosses_impassable": bool(not np.isfinite(t)), "truth_efficiency": float(e),
                }
            )
    demands = list(job.points.demands)
    ids = {c.id: i for i, c in enumerate(cands)}
    per_alpha = []
    for r in load_assignment(run.dir.path).alphas:
        best = np.zeros(len(demands))
        for s in r.assignment:
            j = demands.index(s["demand"])
            best[j] = max(best[j], truth_eff[ids[s["path"]]])
        per_alpha.append({"alpha": r.alpha, "truth_total_efficiency": float(best.sum()), "predicted_cvar": r.cvar, "predicted_mean": r.mean})
    return Evaluation(seg, paths, per_alpha)


def run(run: Run) -> tuple[list[str], dict]:
    report = evaluate(run)
    return [write_evaluation(run.dir.path, report)], {"miou": report.segmentation["miou"]}


def settings(run: Run) -> tuple:
    return (run.input_hash(run.labels),)


def record(run: Run) -> None:
    run.rec.json("/evaluate/report", asdict(load_evaluation(run.dir.path)), "riskflow.Evaluation")


STAGE = Stage("evaluate", run, settings, commands=frozenset({"run"}), record=record, applies=lambda job: job.input.synth is not None or job.input.labels is not None)
