"""The sample stage: each candidate path's cost and efficiency under every MC sample (sample s = MC pass s everywhere)."""

from __future__ import annotations

import numpy as np

from riskflow.classes import class_costs
from riskflow.path_samples import (
    efficiency,
    independent_sample_costs,
    p_blocked,
    sample_costs,
)
from riskflow.risk import cvar
from riskflow.seeding import numpy_rng

from ..artefacts import (
    PathSamples,
    labels_at,
    load_candidates,
    load_samples,
    path_matrix,
    write_samples,
)
from ..run import Run, Stage


def run(run: Run) -> tuple[list[str], dict]:
    job, grid = run.job, run.grid
    cands = load_candidates(run.dir.path).candidates
    lut = class_costs(job.class_specs)
    W, pixels = path_matrix(grid, cands)
    if cands:
        at = labels_at(run.dir.file("samples.tif"), pixels, grid.width)
        if job.planning.path_sampling == "joint":
            costs = sample_costs(W, at, lut, grid.pixel_size)
        else:
            rng = numpy_rng(job.seed, "sample", "independent")
            costs = independent_sample_costs(W, at, lut, grid.pixel_size, job.planning.independent_samples, rng)
    else:
        costs = np.zeros((0, job.inference.samples))
    out = write_samples(run.dir.path, PathSamples(costs, efficiency(costs), p_blocked(costs) if len(cands) else np.zeros(0)))
    return [out], {"paths": len(cands), "samples": int(costs.shape[1]), "pixels": int(pixels.size)}


def settings(run: Run) -> tuple:
    p = run.job.planning
    return (p.path_sampling, p.independent_samples, run.job.seed)


def record(run: Run) -> None:
    cands = load_candidates(run.dir.path).candidates
    s = load_samples(run.dir.path)
    for i, c in enumerate(cands):
        e = s.efficiency[i]
        run.rec.json(
            "/sample/path_efficiency",
            {
                "path": c.id, "vehicle": c.vehicle, "demand": c.demand, "lambdas": c.lambdas,
                "p_blocked": float(s.p_blocked[i]), "mean": float(np.mean(e)),
                "cvar": {f"{a:g}": float(cvar(e, a)) for a in run.job.assignment.alphas},
                "efficiency": e.tolist(),
            },
            "riskflow.PathEfficiency",
        )


STAGE = Stage("sample", run, settings, commands=frozenset({"run", "plan"}), record=record)
