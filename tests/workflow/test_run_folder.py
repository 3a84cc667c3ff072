"""The run folder: one run at a time, temporaries never trusted, inputs never outputs, report from the folder alone.

One small real run (a 128² scene, an untrained model) with an impassable class
and vehicle and demand names that a CSV or a file system would choke on; the
other tests build on copies of its folder. Kills and concurrent processes are
in tests/workflow/test_faults.py.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import socket
from pathlib import Path

import pytest
from helpers import (
    REPO,
    TEST_CLASSES,
    assert_same_raster,
    make_model,
    make_scene,
    write_job,
)

from workflow.cli import main
from workflow.filenames import MAX_SLUG, slug
from workflow.lock import LOCK_FILE, hold

LONG = "shelter " + "x" * 300  # a figure named after it would be over the 255-byte file-name limit
ODD = 'truck, "A"'  # a comma and quotes: a CSV written by hand would get an extra column
SETTINGS = {
    "classes": [{**c, "cost": "inf"} if c["name"] == "pole" else c for c in TEST_CLASSES],
    "inference": {"tile": 64, "halo": 16, "samples": 2, "chunk": 2},
    "points": {"frame": "pixel", "vehicles": {ODD: [5, 5], "v2": [5, 120]}, "demands": {LONG: [120, 120], "d2": [64, 64]}},
    "planning": {"lambdas": [0]},
    "assignment": {"alphas": [0.5]},
    "scheduler": "synchronous",
    "record": {"mcap": True, "preview_max_px": 64, "tile_previews": 0},
}


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A finished run (inputs in data/, run folder out/)."""
    root = tmp_path_factory.mktemp("folder")
    make_scene(root / "data/scene", size=128)
    make_model(root / "data/model.pt")
    job = write_job(root, "job.yaml", input={"mosaic": "data/scene/image.tif", "labels": "data/scene/labels.tif"},
                    model={"checkpoint": "data/model.pt", "precision": "fp32"}, output="out", **SETTINGS)  # fmt: skip
    assert main(["run", str(job), "--quiet"]) == 0
    return root, job


def error_line(capfd) -> str:
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_names_with_commas_quotes_and_300_characters_are_safe(done):
    root, _ = done
    with open(root / "out/assignment.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(len(r) == 10 and None not in r for r in rows)  # no extra columns (7 + the certificate)
    assert {r["vehicle"] for r in rows} <= {ODD, "v2"} and {r["demand"] for r in rows} == {LONG, "d2"}
    figure = root / "out/figures" / f"efficiency_{slug(LONG)}.png"
    assert figure.exists() and len(figure.name) < 80
    summary = json.loads((root / "out/summary.json").read_text())
    assert summary["demands"] == [LONG, "d2"], "the real names stay inside the files"


def test_slugs_are_safe_distinct_and_plain_names_unchanged():
    assert slug("d1") == "d1" and slug("shelter_2.b-c") == "shelter_2.b-c"
    names = ["a/b", "a\\b", "a b", "../x", "é", "a" * 300, "a" * 301, "\x00", ".", ""]
    slugs = [slug(n) for n in names]
    assert len(set(slugs)) == len(slugs)
    for s in slugs:
        assert s and len(s) <= MAX_SLUG and all(ch.isascii() and (ch.isalnum() or ch in "._-") for ch in s)
        assert not s.startswith(".")


def test_report_works_from_the_run_folder_alone(done, tmp_path, capfd):
    """Inputs gone and the job file gone: the manifest (with cost inf) and the folder's rasters are enough."""
    root, _ = done
    run = tmp_path / "copy"
    shutil.copytree(root / "out", run)
    manifest = json.loads((run / "manifest.json").read_text())
    assert {c["name"]: c["cost"] for c in manifest["job"]["classes"]}["pole"] == "inf"
    hidden = tmp_path / "elsewhere"
    shutil.move(root / "data", hidden)
    try:
        (run / "summary.md").unlink()
        assert main(["report", str(run)]) == 0
        assert (run / "summary.md").exists()
    finally:
        shutil.move(hidden, root / "data")


def test_report_never_creates_a_folder(tmp_path, capfd):
    missing = tmp_path / "no" / "such"
    assert main(["report", str(missing)]) == 2
    assert error_line(capfd) == f"riskflow report: error: {missing}: no such run folder"
    assert not (tmp_path / "no").exists()


def test_a_held_run_folder_is_refused_at_once_naming_the_holder(done, tmp_path, capfd):
    root, job = done
    run = tmp_path / "held"
    with hold(run):
        assert main(["run", str(job), "--out", str(run), "--quiet"]) == 2
        line = error_line(capfd)
        assert main(["report", str(root / "out")]) == 0  # another folder: not held
        capfd.readouterr()
    assert line.startswith(f"riskflow run: error: {run}: run folder is in use by another riskflow run (pid {os.getpid()} "
                           f"on host {socket.gethostname()}, started 20"), line
    assert line.endswith("; wait for it to finish or give another --out")
    assert sorted(p.name for p in run.iterdir()) == [LOCK_FILE], "the refused run wrote nothing"


def test_temporaries_of_a_killed_run_are_removed_and_force_starts_clean(done, tmp_path):
    """The issue's reproduction: a broken .assemble/samples.tif made every later run fail, --force included."""
    root, job = done
    run = tmp_path / "broken"
    shutil.copytree(root / "out", run)
    (run / ".assemble").mkdir()
    (run / ".assemble/samples.tif").write_bytes(b"II*\0\250\001\0\0")  # a TIFF header pointing past its end
    (run / "cost/.cost_lambda_0.strips.tif").write_bytes(b"II*\0\250\001\0\0")
    (run / "tiles").mkdir()
    (run / "tiles/.00000_00000.npz.abc.partial").write_bytes(b"PK")
    assert main(["run", str(job), "--out", str(run), "--force", "--quiet"]) == 0
    assert not (run / ".assemble").exists() and not (run / "tiles").exists()
    assert not list(run.rglob("*.partial")) and not list(run.rglob(".*.strips.tif"))
    log = [json.loads(x) for x in (run / "run.log").read_text().splitlines()]
    last = log[max(i for i, e in enumerate(log) if e.get("event") == "start" and e["stage"] == "infer"):]
    assert not any(e.get("event") == "skip" for e in last), "--force reran every stage"


@pytest.mark.parametrize("key", ["mosaic", "labels", "model"])
def test_a_run_folder_holding_an_input_is_refused_and_inputs_stay_byte_identical(done, tmp_path, capfd, key):
    root, _ = done
    data = tmp_path / "data"
    inputs = {"mosaic": "data/m/image.tif", "labels": "data/l/label.tif", "model": "data/k/model.pt"}  # label.tif: named like the prediction
    for k, src in (("mosaic", "scene/image.tif"), ("labels", "scene/labels.tif"), ("model", "model.pt")):
        (tmp_path / inputs[k]).parent.mkdir(parents=True)
        shutil.copy(root / "data" / src, tmp_path / inputs[k])
    out = str(Path(inputs[key]).parent)
    job = write_job(tmp_path, "job.yaml", input={"mosaic": inputs["mosaic"], "labels": inputs["labels"]},
                    model={"checkpoint": inputs["model"], "precision": "fp32"}, output=out, **SETTINGS)  # fmt: skip
    before = {p: p.read_bytes() for p in data.rglob("*") if p.is_file()}
    assert main(["run", str(job), "--quiet"]) == 2
    name = {"mosaic": "input.mosaic", "labels": "input.labels", "model": "model.checkpoint"}[key]
    assert error_line(capfd) == (
        f"riskflow run: error: {tmp_path / inputs[key]}: {name} lies inside the run folder {tmp_path / out}, where the run "
        "writes its outputs; give the job another output (or --out) outside the inputs' folders"
    )
    assert {p: p.read_bytes() for p in data.rglob("*") if p.is_file()} == before


def test_inspect_refuses_what_is_not_mcap(tmp_path, capfd):
    png = tmp_path / "x.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    empty = tmp_path / "empty.mcap"
    empty.touch()
    for path in (png, empty):
        assert main(["inspect", str(path)]) == 2
        assert error_line(capfd) == f"riskflow inspect: error: {path}: not an MCAP file (it does not start with the MCAP magic bytes)"
    assert main(["inspect", str(tmp_path)]) == 2
    assert error_line(capfd) == f"riskflow inspect: error: {tmp_path}: is a directory, not an MCAP file"


@pytest.mark.parametrize("argv", [["run"], ["run", "a.yaml", "--bogus"], ["nosuch"], []])
def test_usage_errors_are_one_line(argv, capfd):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    line = error_line(capfd)
    assert line.startswith("riskflow") and ": error: " in line and line.endswith("--help` for usage)")


def test_a_damaged_tile_is_recomputed_not_reused(done, tmp_path):
    """A finished tile is reused only if it is a whole zip under the same inference fingerprint."""
    root, job = done
    run = tmp_path / "tiles"
    shutil.copytree(root / "out", run)
    manifest = json.loads((run / "manifest.json").read_text())
    infer = manifest["stages"].pop("infer")
    (run / "manifest.json").write_text(json.dumps(manifest))
    (run / "tiles").mkdir()
    (run / "tiles/FINGERPRINT").write_text(infer["fingerprint"])
    (run / "tiles/00000_00000.npz").write_bytes(b"PK\x03\x04 not a whole zip")
    assert main(["run", str(job), "--out", str(run), "--quiet"]) == 0
    again = json.loads((run / "manifest.json").read_text())["stages"]["infer"]
    assert again["tiles_resumed"] == 0 and again["tiles_computed"] == infer["tiles"]
    assert_same_raster(root / "out/label.tif", run / "label.tif")


def test_the_demo_job_round_trips_through_the_manifest():
    """The demo job (water costs inf) as manifest.json stores it: strict JSON, read back to the same job."""
    from workflow.job import Job, load_job

    demo = REPO / "configs/demo.yaml"
    job = load_job(demo)
    stored = json.loads(json.dumps(job.model_dump(mode="json"), allow_nan=False))
    assert Job.model_validate(stored, context={"base": demo.parent}) == job
    assert any(c.cost == float("inf") for c in job.classes)
