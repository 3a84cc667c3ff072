"""Stages called on their own, on a tiny run folder made here, without the command line or the driver."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from helpers import make_model, make_scene, write_job

from riskflow.classes import class_costs
from workflow.artefacts import (
    PathSamples,
    load_assignment,
    load_candidates,
    write_samples,
)
from workflow.checks import check_job
from workflow.job import load_job
from workflow.progress import Progress
from workflow.run import NullRecorder, Run, cost_map_name
from workflow.rundir import RunDir
from workflow.schedulers import Scheduler
from workflow.stages import assign, cost, plan


@pytest.fixture
def run(tmp_path):
    """A run of a 64² scene whose run folder holds a label and a variance raster written here."""
    make_scene(tmp_path / "scene", size=64)
    make_model(tmp_path / "model.pt")
    path = write_job(tmp_path, points={"vehicles": {"v1": [2, 2], "v2": [2, 60]}, "demands": {"d1": [60, 60]}},
                     planning={"lambdas": [0, 50], "vehicle_radius_m": 0.0})  # fmt: skip
    job = load_job(path)
    rd = RunDir(tmp_path / "out")
    with Scheduler("synchronous") as sched:
        r = Run(job, path, rd, sched, Progress(rd.file("run.log"), quiet=True), NullRecorder(), check_job(job, path, "run"))
        g = r.grid
        rng = np.random.default_rng(0)
        label = rng.integers(0, len(job.classes), (g.height, g.width)).astype(np.uint8)
        var = rng.random((g.height, g.width)).astype(np.float32) * 0.1
        for name, a in (("label.tif", label), ("variance.tif", var)):
            with rasterio.open(rd.file(name), "w", driver="GTiff", width=g.width, height=g.height, count=1, dtype=a.dtype,
                               crs=g.crs, transform=g.transform) as ds:  # fmt: skip
                ds.write(a[None])
        yield r, label, var


def test_cost_stage_writes_class_cost_plus_lambda_variance(run):
    r, label, var = run
    outs, info = cost.run(r)
    assert outs == [cost_map_name(0), cost_map_name(50)] and info["vehicle_radius_px"] == 0
    lut = class_costs(r.job.class_specs)
    for lam, name in zip([0, 50], outs):
        with rasterio.open(r.dir.file(name)) as ds:
            np.testing.assert_allclose(ds.read(1), (lut[label] + lam * var).astype(np.float32), rtol=1e-6)


def test_plan_stage_finds_a_path_from_every_vehicle_to_the_demand(run):
    r, _, _ = run
    cost.run(r)
    outs, info = plan.run(r)
    cands = load_candidates(r.dir.path)
    assert outs == ["plan/candidates.json"] and info["searches"] == 2 and info["unreachable"] == 0
    assert {c.vehicle for c in cands.candidates} == {"v1", "v2"}
    for c in cands.candidates:
        start = cands.points["vehicles"][c.vehicle]
        assert [c.rows[0], c.cols[0]] == start and [c.rows[-1], c.cols[-1]] == cands.points["demands"]["d1"]
        assert c.length_m >= np.hypot(60 - start[0], 60 - start[1]) * r.grid.pixel_size - 1e-9


def test_assign_stage_picks_the_best_mean_path_at_alpha_one(run):
    r, _, _ = run
    cost.run(r)
    plan.run(r)
    n = len(load_candidates(r.dir.path).candidates)
    E = np.random.default_rng(1).random((n, 8))
    E[n - 1] += 2.0  # the last candidate is best in every sample
    write_samples(r.dir.path, PathSamples(1000 / E, E, np.zeros(n)))
    outs, _ = assign.run(r)
    assert outs == ["assignment.json", "assignment.csv"]
    a = {x.alpha: x for x in load_assignment(r.dir.path).alphas}
    best = load_candidates(r.dir.path).candidates[n - 1].id
    assert best in [s["path"] for s in a[1.0].assignment]
    np.testing.assert_allclose(a[1.0].cvar, np.mean(a[1.0].f_samples), rtol=1e-9)
    assert r.dir.file("assignment.csv").read_text().count("\n") == 1 + sum(len(x.assignment) for x in a.values())


def test_a_synth_job_writes_its_scene_before_the_mosaic_is_checked(tmp_path):
    """input.synth: the synth stage needs no grid; the stages after it check the scene it wrote."""
    import json

    import yaml

    from workflow.cli import main

    make_model(tmp_path / "model.pt")
    path = write_job(tmp_path, points={"vehicles": {"v1": [5, 5]}, "demands": {"d1": [60, 60]}}, record={"mcap": False})
    job = yaml.safe_load(path.read_text())
    job["input"] = {"synth": {"width": 64, "height": 64, "seed": 4, "shift": True}}
    path.write_text(yaml.safe_dump(job, sort_keys=False))
    assert main(["run", str(path), "--quiet"]) == 0
    stages = json.loads((tmp_path / "out/manifest.json").read_text())["stages"]
    assert list(stages)[:2] == ["synth", "infer"] and "evaluate" in stages  # the scene's labels are its ground truth
    assert (tmp_path / "out/scene/shift_mask.tif").exists()


def test_assign_stage_writes_a_certificate_and_refuses_a_gamma_below_the_reachable_f(run):
    from workflow.job import JobError

    r, _, _ = run
    cost.run(r)
    plan.run(r)
    n = len(load_candidates(r.dir.path).candidates)
    E = np.random.default_rng(2).random((n, 8)) + 1.0
    write_samples(r.dir.path, PathSamples(1000 / E, E, np.zeros(n)))
    assign.run(r)
    for a in load_assignment(r.dir.path).alphas:  # enumeration proves every α of so small an instance
        assert a.optimal and a.gap == 0 and a.certificate == "optimal" and a.bound >= a.cvar - 1e-12
        assert a.tail_samples == a.alpha * 8 and (a.warning is not None) == (a.alpha * 8 < 5)
    assert r.dir.file("assignment.csv").read_text().splitlines()[0].endswith(",optimal,bound,gap")
    low = r.job.model_copy(update={"assignment": r.job.assignment.model_copy(update={"gamma": 0.5})})
    r2 = Run(low, r.job_path, r.dir, r.sched, r.progress, r.rec, r.checked)
    with pytest.raises(JobError, match="assignment.gamma"):
        assign.run(r2)


def test_assign_stage_breaks_ties_at_cvar_zero_by_the_mean(run):
    from riskflow.assignment import total_efficiency
    from workflow.artefacts import AlphaAssignment

    r, _, _ = run
    cost.run(r)
    plan.run(r)
    cands = load_candidates(r.dir.path).candidates
    n = len(cands)
    E = np.random.default_rng(2).random((n, 8)) + 0.1
    E[0] += 2.0  # candidate 0 is best on average
    E[:, 0] = 0.0  # every route blocked in sample 0: at α = 0.1 (0.8 samples) every assignment has CVaR 0
    write_samples(r.dir.path, PathSamples(np.where(E > 0, 1000 / np.maximum(E, 1e-12), np.inf), E, (E == 0).mean(1)))
    assign.run(r)
    a = {x.alpha: x for x in load_assignment(r.dir.path).alphas}
    assert a[0.1].cvar == 0.0 and a[1.0].cvar > 0
    assert a[0.1].mean == pytest.approx(a[1.0].mean)  # the tie goes to the best mean: α = 1's assignment
    assert a[0.1].tie_break["all_at_zero"] and a[1.0].tie_break is None
    # a solver pick that is tied at 0 but worse on average is replaced, and the record says so
    dem = np.zeros(n, dtype=np.int64)
    veh = np.array([["v1", "v2"].index(c.vehicle) for c in cands])
    worst = tuple(int(np.argmin(np.where(veh == v, E.mean(1), np.inf))) for v in range(2))
    f = total_efficiency(E, dem, worst, 1)
    picked = AlphaAssignment(0.1, "sga", 0.0, 0.0, float("nan"), float(f.mean()), [], f.tolist())
    best = tuple(int(np.argmax(np.where(veh == v, E.mean(1), -np.inf))) for v in range(2))
    out = assign.tie_broken(picked, E, dem, 1, worst, [worst, best], cands, ["v1", "v2"])
    assert out.tie_break == {"tied": 2, "all_at_zero": True, "by": "mean", "solver_pick": [cands[k].id for k in worst]}
    assert sorted(s["path"] for s in out.assignment) == sorted(cands[k].id for k in best) and out.solver == "sga+tie-break"
