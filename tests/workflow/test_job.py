"""Job files: every validation error names the key path and what is allowed."""

from __future__ import annotations

import math
import textwrap

import pytest

from workflow.job import JobError, load_job

GOOD = textwrap.dedent(
    """\
    name: t
    seed: 3
    input: {mosaic: img.tif, labels: gt/labels.tif}
    model: {checkpoint: model.pt}
    inference: {tile: 128, halo: 16, samples: 8}
    classes:
      - {name: road, color: "#804080", cost: 1}
      - {name: tree, color: "#00a000", cost: 2.5}
      - {name: car, color: "#4040c0", cost: inf}
    points: {frame: pixel, vehicles: {v1: [1, 2], v2: [5, 5]}, demands: {d1: [3, 4]}}
    planning: {lambdas: [0, 10], vehicle_radius_m: 0.5}
    assignment: {alphas: [0.1, 1], delta: 0.05, gamma: auto}
    scheduler: threads
    output: ../out
    """
)


def write(tmp_path, text, name="job.yaml"):
    p = tmp_path / name
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    return p


def test_good_job_loads_typed_and_resolves_paths(tmp_path):
    job = load_job(write(tmp_path, GOOD))
    assert job.input.mosaic == (tmp_path / "img.tif").resolve()
    assert job.input.labels == (tmp_path / "gt/labels.tif").resolve()
    assert job.output == (tmp_path / "../out").resolve()
    assert job.inference.samples == 8
    assert [c.cost for c in job.class_specs] == [1, 2.5, math.inf]
    assert job.class_specs[0].color == (128, 64, 128)
    assert job.assignment.gamma == "auto"
    assert job.points.vehicles["v2"] == [5, 5]


# (replace this, with that) -> the message must contain these words
BAD = [
    ("alphas: [0.1, 1]", "alphas: [0, 1]", "assignment.alphas.0: input should be greater than 0"),
    ("alphas: [0.1, 1]", "alphas: [0.5, 2]", "assignment.alphas.1: input should be less than or equal to 1"),
    ("alphas: [0.1, 1]", "alphas: []", "assignment.alphas: list should have at least 1 item"),
    ("alphas: [0.1, 1]", "aplhas: [0.1, 1]", "assignment.aplhas: unknown key"),
    ("delta: 0.05", "delta: 0", "assignment.delta: input should be greater than 0"),
    ("delta: 0.05", "delta: .nan", "assignment.delta"),
    ("gamma: auto", "gamma: -1", "assignment.gamma"),
    ("gamma: auto", "gamma: .inf", "assignment.gamma"),
    ("gamma: auto", "gamma: auto, time_limit_s: -1", "assignment.time_limit_s: input should be greater than or equal to 0"),
    ("gamma: auto", "gamma: auto, time_limit_s: .inf", "assignment.time_limit_s"),
    ("gamma: auto", "gamma: auto, solver: best", "assignment.solver"),
    ("samples: 8", "samples: 1", "inference.samples: input should be greater than or equal to 2"),
    ("samples: 8", "samples: 2.5", "inference.samples: input should be a valid integer"),
    ("tile: 128", "tile: 0", "inference.tile"),
    ("halo: 16", "halo: -1", "inference.halo"),
    ("lambdas: [0, 10]", "lambdas: []", "planning.lambdas: list should have at least 1 item"),
    ("lambdas: [0, 10]", "lambdas: [-1]", "planning.lambdas.0"),
    ("lambdas: [0, 10]", "lambdas: [.inf]", "planning.lambdas.0: must be a finite number"),
    ("lambdas: [0, 10]", "lambdas: ten", "planning.lambdas: input should be a valid list"),
    ("cost: 2.5}", "cost: -2}", "classes.1.cost: input should be greater than or equal to 0"),
    ("cost: 2.5}", "cost: .nan}", "classes.1.cost"),
    ('"#00a000"', "green", "classes.1.color: colour 'green' is not of the form #rrggbb"),
    ("name: tree", "name: road", "duplicate class name 'road'"),
    ("frame: pixel", "frame: utm", "points.frame: input should be 'crs', 'lonlat' or 'pixel'"),
    ("v1: [1, 2]", "v1: [1]", "points.vehicles.v1: list should have at least 2 items"),
    ("v1: [1, 2]", "v1: [1, '2']", "points.vehicles.v1.1: input should be a valid number"),
    ("demands: {d1: [3, 4]}", "demands: {}", "points.demands: dictionary should have at least 1 item"),
    ("demands: {d1: [3, 4]}", "demands: {v1: [3, 4]}", "'v1' is both a vehicle and a demand"),
    ("scheduler: threads", "scheduler: fast", "scheduler: must be synchronous, threads, processes"),
    ("scheduler: threads", "scheduler: {local_cluster: {workers: 0}}", "scheduler.local_cluster.workers"),
    ("seed: 3", "seed: three", "seed: input should be a valid integer"),
    ("input: {mosaic: img.tif, labels: gt/labels.tif}", "input: {labels: x.tif}", "input: give exactly one of"),
    ("model: {checkpoint: model.pt}", "model: {}", "model.checkpoint: required key is missing"),
    ("model: {checkpoint: model.pt}", "model: {checkpoint: model.pt, device: tpu}", "model.device"),
    ("name: t", "name: t\nname: u", "line 2, column 1: duplicate key 'name'"),
    ("name: t", "name: t\nextra: &a [1, 2]\nmore: *a", "aliases (*name) are not allowed"),
    ("name: t", "name: t\n\tseed: 1", "job.yaml: line"),
    ("scheduler: threads", "sampling: {blocking: corridor}\nscheduler: threads",
     "sampling.blocking: input should be 'any_pixel', 'footprint', 'probability', 'detour' or 'probability_detour'"),
    ("scheduler: threads", "sampling: {blocking: detour, detour_m: 0}\nscheduler: threads", "sampling.detour_m: input should be greater than 0"),
    ("scheduler: threads", "sampling: {detour_m: .inf}\nscheduler: threads", "sampling.detour_m: input should be less than or equal to 1000"),
    ("scheduler: threads", "sampling: {detour_m: ten}\nscheduler: threads", "sampling.detour_m: input should be a valid number"),
    ("scheduler: threads", "sampling: {passes: 4}\nscheduler: threads", "sampling.passes: 4 is fewer than inference.samples (8)"),
    ("scheduler: threads", "cost: {mode: entropy}\nscheduler: threads", "cost.mode: input should be 'variance'"),
    ("scheduler: threads", "cost: {mode: expected, impassable_penalty: 2}\nscheduler: threads",
     "cost.impassable_penalty: 2 is below the dearest passable class (2.5)"),
]


@pytest.mark.parametrize("old,new,message", BAD, ids=[b[2][:40] for b in BAD])
def test_bad_value_names_key(tmp_path, old, new, message):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(JobError) as e:
        load_job(path)
    text = str(e.value)
    assert message in text, text
    assert "\n" not in text
    assert str(path) in text


def test_not_utf8(tmp_path):
    with pytest.raises(JobError, match="not UTF-8 text"):
        load_job(write(tmp_path, GOOD.encode() + b"\n# \xff\xfe\n"))


def test_not_a_mapping(tmp_path):
    with pytest.raises(JobError, match="must be a mapping"):
        load_job(write(tmp_path, "- a\n- b\n"))


def test_missing_file(tmp_path):
    with pytest.raises(JobError, match="cannot read job file"):
        load_job(tmp_path / "nope.yaml")


def test_absent_sections_are_allowed(tmp_path):
    job = load_job(write(tmp_path, "name: only\n"))
    assert job.model is None and job.points is None


def test_gamma_and_tau_count_checked_against_the_samples(tmp_path):
    import numpy as np

    from workflow.checks import check_assignment_samples

    E = np.array([[1.0, 3.0], [2.0, 0.5]])  # v1→d1, v2→d1: the largest f is 3
    v, d = np.array([0, 1]), np.array([0, 0])
    for text, message in (("gamma: auto", None), ("gamma: 3", None), ("gamma: 2.5", "assignment.gamma: Γ = 2.5 is below"),
                          ):
        job = load_job(write(tmp_path, GOOD.replace("gamma: auto", text)))
        if message is None:
            check_assignment_samples(job, "job.yaml", E, v, d)
        else:
            with pytest.raises(JobError, match=message):
                check_assignment_samples(job, "job.yaml", E, v, d)
    fine = load_job(write(tmp_path, GOOD.replace("delta: 0.05", "delta: 0.00001")))
    with pytest.raises(JobError, match=r"assignment.delta: .* τ values, over the limit"):
        check_assignment_samples(fine, "job.yaml", E, v, d)
