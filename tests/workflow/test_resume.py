"""Full-mosaic reliability: kill -9 mid-inference and resume; a real LocalCluster gives identical outputs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import assert_same_raster, write_job

from workflow.cli import main

OUTPUTS = ["label.tif", "variance.tif", "samples.tif", "entropy.tif", "mutual_info.tif", "confidence.tif", "nll.tif",
           "cost/cost_lambda_0.tif", "cost/cost_lambda_50.tif"]
SMALL_TILES = {"tile": 32, "halo": 16, "samples": 4, "chunk": 2}


@pytest.fixture(scope="module")
def base(inputs):
    root = inputs(name="resume")
    job = write_job(root, "job.yaml", inference=SMALL_TILES, output="uninterrupted")
    assert main(["run", str(job), "--quiet"]) == 0
    return root


def same_outputs(a, b) -> None:
    for name in OUTPUTS:
        assert_same_raster(a / name, b / name)
    for name in ("plan/candidates.json", "assignment.json"):
        assert json.loads((a / name).read_text()) == json.loads((b / name).read_text()), name
    with np.load(a / "plan/samples.npz") as za, np.load(b / "plan/samples.npz") as zb:
        assert all(np.array_equal(za[k], zb[k]) for k in za.files)


def test_kill_during_inference_then_resume(base):
    root = base
    job = write_job(root, "job_killed.yaml", inference=SMALL_TILES, output="killed")
    tiles = root / "killed" / "tiles"
    proc = subprocess.Popen([sys.executable, "-m", "workflow.cli", "run", str(job), "--quiet"], env={**os.environ})
    deadline = time.time() + 120
    while time.time() < deadline and len(list(tiles.glob("*.npz"))) < 20:
        if proc.poll() is not None:
            pytest.fail("the run finished before it could be killed")
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = {p.name for p in tiles.glob("*.npz")}
    assert 20 <= len(finished) < 64
    assert not (root / "killed" / "label.tif").exists()

    assert main(["run", str(job), "--quiet"]) == 0
    info = json.loads((root / "killed/manifest.json").read_text())["stages"]["infer"]
    assert info["tiles_resumed"] == len(finished), "every finished tile is reused"
    assert info["tiles_computed"] == 64 - len(finished), "no finished tile is recomputed"
    same_outputs(root / "uninterrupted", root / "killed")


def test_local_cluster_matches_threads(base):
    root = base
    job = write_job(
        root, "job_cluster.yaml", inference=SMALL_TILES, output="cluster",
        scheduler={"local_cluster": {"workers": 2, "threads_per_worker": 1, "memory_limit": "2GiB"}},
    )
    assert main(["run", str(job), "--quiet"]) == 0
    same_outputs(root / "uninterrupted", root / "cluster")
    log = [json.loads(line) for line in (root / "cluster/run.log").read_text().splitlines()]
    assert any(e.get("event") == "dashboard" and e["url"].startswith("http://127.0.0.1") for e in log)
    progress = [e for e in log if e.get("event") == "progress" and e["stage"] == "infer"]
    assert progress[-1]["done"] == progress[-1]["total"] == 64
