"""A run folder holds one job's outputs: another job is refused (or, with --force, replaces them whole), a rerun
that drops a λ drops its map, `riskflow report` writes nothing into a folder it cannot report on, and a rerun
never mixes its GeoPackage with the old one's WAL that a reader holds open.

One small real run (a 128² scene, an untrained model, λ = 0 and 100); the tests work on copies of its folder.
"""

from __future__ import annotations

import json
import shutil

import pytest
import yaml
from helpers import make_model, make_scene, write_job

from workflow.cli import main
from workflow.lock import LOCK_FILE

SETTINGS = {
    "inference": {"tile": 64, "halo": 16, "samples": 2, "chunk": 2},
    "points": {"frame": "pixel", "vehicles": {"v1": [5, 5], "v2": [5, 120]}, "demands": {"d1": [120, 120], "d2": [64, 64]}},
    "planning": {"lambdas": [0, 100]},
    "assignment": {"alphas": [0.5]},
    "scheduler": "synchronous",
    "record": {"mcap": False},
}


def job_file(root, name: str, **override):
    """The job named `name` (in `name`.yaml: write_job's own name argument is the file's)."""
    path = write_job(root, f"{name}.yaml", input={"mosaic": "data/scene/image.tif", "labels": "data/scene/labels.tif"},
                     model={"checkpoint": "data/model.pt", "precision": "fp32"}, output="out", **{**SETTINGS, **override})  # fmt: skip
    path.write_text(yaml.safe_dump({**yaml.safe_load(path.read_text()), "name": name}, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """Job 'first' run into out/ (inputs in data/)."""
    root = tmp_path_factory.mktemp("owner")
    make_scene(root / "data/scene", size=128)
    make_model(root / "data/model.pt")
    assert main(["run", str(job_file(root, "first")), "--quiet"]) == 0
    return root


def snapshot(folder):
    return {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def one_line(capfd) -> str:
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_a_second_job_into_the_folder_is_refused_naming_it_and_its_owner(done, capfd):
    """Main ran it and left the first job's cost/cost_lambda_100.tif beside the second's outputs."""
    before = snapshot(done / "out")
    second = job_file(done, "second", planning={"lambdas": [0]})
    capfd.readouterr()
    assert main(["run", str(second), "--quiet"]) == 2
    assert one_line(capfd) == (f"riskflow run: error: {done / 'out'}: run folder holds the outputs of another job, 'first' "
                               f"({done / 'first.yaml'}); give this job another output (or --out), or --force to replace them")
    assert snapshot(done / "out") == before, "the refused job wrote nothing"


def test_force_replaces_another_jobs_outputs_whole(done, tmp_path):
    run = tmp_path / "out"
    shutil.copytree(done / "out", run)
    assert main(["run", str(job_file(done, "second", planning={"lambdas": [0]})), "--out", str(run), "--force", "--quiet"]) == 0
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["job"]["name"] == "second"
    assert not (run / "cost/cost_lambda_100.tif").exists()
    listed = {o for s in manifest["stages"].values() for o in s["outputs"]}
    kept = {str(p.relative_to(run)) for p in run.rglob("*") if p.is_file()} - listed
    assert all(p in ("manifest.json", "run.log", LOCK_FILE) or p.startswith("record/") for p in kept), sorted(kept)


def test_a_rerun_that_drops_a_lambda_drops_its_map(done, tmp_path):
    run = tmp_path / "out"
    shutil.copytree(done / "out", run)
    assert (run / "cost/cost_lambda_100.tif").exists()
    assert main(["run", str(job_file(done, "first", planning={"lambdas": [0]})), "--out", str(run), "--quiet"]) == 0
    assert not (run / "cost/cost_lambda_100.tif").exists() and (run / "cost/cost_lambda_0.tif").exists()


@pytest.mark.parametrize("what", ["empty", "foreign"])
def test_report_on_an_empty_or_foreign_folder_leaves_nothing(tmp_path, capfd, what):
    folder = tmp_path / what
    folder.mkdir()
    if what == "foreign":
        (folder / "manifest.json").write_text('{"stages": {}, "note": "another program"}')
    before = snapshot(folder)
    assert main(["report", str(folder)]) == 2
    assert one_line(capfd) == (f"riskflow report: error: {folder}: not a finished riskflow run folder "
                               "(manifest.json has no completed assign stage)")
    assert snapshot(folder) == before and not (folder / LOCK_FILE).exists()


def test_report_on_an_older_folder_refuses_before_writing(done, tmp_path, capfd):
    """A folder from before mosaic_preview.tif: main wrote routes.gpkg, then failed on the preview."""
    run = tmp_path / "old"
    shutil.copytree(done / "out", run)
    for name in ("mosaic_preview.tif", "routes.gpkg", "summary.md"):
        (run / name).unlink()
    before = snapshot(run)
    assert main(["report", str(run)]) == 2
    assert one_line(capfd) == (f"riskflow report: error: {run / 'mosaic_preview.tif'}: file not found (the run folder is "
                               "incomplete or from an older riskflow); rerun the job into it to rebuild it")
    assert snapshot(run) == before


def test_a_geopackage_held_open_in_wal_mode_survives_a_rerun(done, tmp_path):
    """QGIS's way: routes.gpkg open in WAL mode with uncheckpointed writes (-wal, -shm) and a read transaction held
    while `riskflow report` replaces the file. Main left the old -wal/-shm beside the new file: "database disk image
    is malformed". Now the new file is whole, in rollback-journal mode, and the reader keeps its old snapshot."""
    import sqlite3

    import pyogrio

    run = tmp_path / "out"
    shutil.copytree(done / "out", run)
    gpkg = run / "routes.gpkg"
    qgis = sqlite3.connect(gpkg, isolation_level=None)
    try:
        assert qgis.execute("PRAGMA journal_mode=WAL").fetchone() == ("wal",)
        qgis.execute("PRAGMA wal_autocheckpoint=0")
        qgis.execute("CREATE TABLE qgis_projects (name TEXT, content BLOB)")
        qgis.execute("INSERT INTO qgis_projects VALUES ('p', zeroblob(20000))")
        qgis.execute("BEGIN")
        held = qgis.execute("SELECT count(*) FROM routes").fetchone()
        assert (run / "routes.gpkg-wal").stat().st_size > 0
        assert main(["report", str(run)]) == 0
        with sqlite3.connect(gpkg) as fresh:
            assert fresh.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
            tables = {r[0] for r in fresh.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            assert "qgis_projects" not in tables, "the old file's WAL was read into the new file"
            assert fresh.execute("SELECT count(*) FROM routes").fetchone() == held
            assert fresh.execute("PRAGMA journal_mode").fetchone() == ("delete",)
        assert pyogrio.read_info(gpkg, layer="routes")["features"] == held[0]
        assert qgis.execute("SELECT count(*) FROM qgis_projects").fetchone() == (1,)  # the reader's snapshot is intact
        qgis.execute("COMMIT")
    finally:
        qgis.close()
    with sqlite3.connect(gpkg) as after:  # and after the reader has gone
        assert after.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
