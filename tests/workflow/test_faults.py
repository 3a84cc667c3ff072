"""Faults a run survives, with real processes and real kills, each rerun to outputs identical to an unbroken run.

kill -9 (of the run's whole process group) during COG finishing and MCAP
writing, and in a chain of runs during stitching and every later stage (the
plan stage's searches run in a process pool: the group kill takes those too);
two runs started into one folder half a second apart; a file-size limit (RLIMIT_FSIZE, what a full disk does to a
write) during inference and while a finished run's figures are rewritten; a
dask worker process killed on a LocalCluster; Ctrl-C (SIGINT to the process group) under `processes` and in the
coarse planner's process pool under `threads`. Killing during inference is in
tests/workflow/test_resume.py. Each "during X" is found by polling for what marks the
phase: a COG being written from `.assemble/` for COG finishing, `.assemble/`
for stitching, a stage's start in run.log for that stage, the manifest's stages
for MCAP writing.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_same_raster, read_all, write_job

from riskflow.recording import is_complete, summarize
from workflow.cli import main
from workflow.stages import NAMES as STAGES

INFER = ["label.tif", "variance.tif", "samples.tif", "entropy.tif", "mutual_info.tif", "confidence.tif", "nll.tif"]
PLAN = ["cost/cost_lambda_0.tif", "cost/cost_lambda_50.tif"]
JSON = ["plan/candidates.json", "assignment.json", "evaluation.json", "paths.geojson"]
SETTINGS = {
    "input": {"mosaic": "scene/image.tif", "labels": "scene/labels.tif"},
    "inference": {"tile": 32, "halo": 16, "samples": 4, "chunk": 2},
    "points": {"frame": "pixel", "vehicles": {"v1": [5, 5], "v2": [5, 120], "v3": [120, 5]},
               "demands": {"d1": [120, 120], "d2": [64, 64]}},
    "scheduler": "synchronous",
}
TILES = 16  # a 128² scene in 32² tiles


@pytest.fixture(scope="module")
def root(inputs):
    """A 128² scene, an untrained model and an uninterrupted run into `baseline/`."""
    root = inputs(128, "faults")
    assert main(["run", str(write_job(root, "baseline.yaml", output="baseline", **SETTINGS)), "--quiet"]) == 0
    return root


def job(root: Path, out: str, **override) -> Path:
    return write_job(root, f"{out}.yaml", output=out, **{**SETTINGS, **override})


def start(args: list[str], root: Path, **kw) -> subprocess.Popen:
    """`riskflow ARGS` in its own process group (so a kill takes its workers too)."""
    return subprocess.Popen([sys.executable, "-m", "workflow.cli", *args], cwd=root, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, **kw)


def wait_until(proc: subprocess.Popen, ready, timeout: float, before: str) -> None:
    """Poll ready() until it holds; fail if the run ends first (naming what it ended `before`) or the phase never comes."""
    deadline = time.monotonic() + timeout
    while not ready():
        if proc.poll() is not None:
            pytest.fail(f"the run ended (status {proc.returncode}) before the {before}: {proc.stderr.read()}")
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail("the phase never came")
        time.sleep(0.002)


def kill_when(proc: subprocess.Popen, ready, timeout: float = 180) -> None:
    """SIGKILL the process group as soon as ready() holds; fail if the run ends first."""
    wait_until(proc, ready, timeout, "fault")
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stderr.close()


def stages(run: Path) -> set[str]:
    try:
        return set(json.loads((run / "manifest.json").read_text())["stages"])
    except (OSError, ValueError):
        return set()


def log_size(run: Path) -> int:
    try:
        return (run / "run.log").stat().st_size
    except OSError:
        return 0


def events(run: Path, since: int = 0) -> list[dict]:
    """run.log's JSON lines from byte `since` on (what one run appended)."""
    try:
        with open(run / "run.log", "rb") as f:
            f.seek(since)
            lines = f.read().decode().splitlines()
    except OSError:
        return []
    out = []
    for x in lines:
        try:
            out.append(json.loads(x))
        except ValueError:  # the line being written
            pass
    return out


def started(run: Path, stage: str, since: int = 0) -> bool:
    """Whether run.log records the start of `stage` (after byte `since`); a substring test, cheap enough to poll."""
    try:
        with open(run / "run.log", "rb") as f:
            f.seek(since)
            return f'"event": "start", "stage": "{stage}"'.encode() in f.read()
    except OSError:
        return False


def skipped(run: Path, since: int) -> set[str]:
    return {e["stage"] for e in events(run, since) if e.get("event") == "skip"}


def same_outputs(a: Path, b: Path, rasters=INFER + PLAN, docs=JSON) -> None:
    for name in rasters:
        assert_same_raster(a / name, b / name)
    for name in docs:
        assert json.loads((a / name).read_text()) == json.loads((b / name).read_text()), name
    if "plan/candidates.json" in docs:
        with np.load(a / "plan/samples.npz") as za, np.load(b / "plan/samples.npz") as zb:
            assert za.files == zb.files and all(np.array_equal(za[k], zb[k]) for k in za.files)


def no_temporaries(run: Path) -> None:
    assert not list(run.rglob("*.partial")) and not (run / ".assemble").exists() and not (run / "tiles").exists()


def complete_rasters(run: Path) -> list[str]:
    """The final rasters present, each read in full (a torn file raises)."""
    present = [n for n in INFER if (run / n).exists()]
    for n in present:
        read_all(run / n)
    return present


def test_kill_during_cog_finishing(root):
    run = root / "cog"
    proc = start(["infer", str(job(root, "cog")), "--quiet"], root)
    kill_when(proc, lambda: any(run.glob(".*.tif.*.partial")))  # a stitched raster being written as a COG
    assert "infer" not in stages(run) and (run / ".assemble").exists()
    assert len(list((run / "tiles").glob("*.npz"))) == TILES, "every tile was finished before stitching"
    finished = complete_rasters(run)  # what had been finished before the kill is whole
    assert len(finished) < len(INFER)

    assert main(["infer", str(job(root, "cog")), "--quiet"]) == 0
    info = json.loads((run / "manifest.json").read_text())["stages"]["infer"]
    assert info["tiles_resumed"] == TILES and info["tiles_computed"] == 0
    same_outputs(root / "baseline", run, rasters=INFER, docs=[])
    no_temporaries(run)


def test_kill_during_mcap_writing_then_recover(root, capsys):
    run = root / "mcap"
    proc = start(["run", str(job(root, "mcap")), "--quiet"], root)
    kill_when(proc, lambda: "sample" in stages(run))
    done = stages(run)
    partial = run / "run.mcap.partial"
    assert partial.exists() and not (run / "run.mcap").exists()
    killed = root / "killed.mcap"
    shutil.copy(partial, killed)

    assert main(["inspect", str(killed)]) == 2
    assert "has no summary (its writer was killed?); try `riskflow inspect --recover" in capsys.readouterr().err
    assert main(["inspect", "--recover", str(killed)]) == 0
    recovered = root / "killed.recovered.mcap"
    assert f"messages from {killed} into {recovered}" in capsys.readouterr().out
    assert is_complete(recovered)
    d = summarize(recovered)  # reads the indexed file; every chunk's CRC is checked below
    from mcap.reader import make_reader

    with open(recovered, "rb") as f:
        ended = {json.loads(m.data)["stage"] for _, _, m in make_reader(f, validate_crcs=True).iter_messages(topics=["/stages"])
                 if json.loads(m.data)["event"] == "end"}
    # A stage's end is flushed to disk before the next stage starts, so all but the last one done must be there.
    flushed = [s for s in STAGES if s in done][:-1]
    assert {"infer", "cost", "plan"} <= set(flushed) and set(flushed) <= ended
    assert "riskflow.recovered" in d["metadata"] and "job.yaml" in d["attachments"]

    header_only = root / "header-only.mcap"
    header_only.write_bytes(killed.read_bytes()[:12])
    assert main(["inspect", "--recover", str(header_only)]) == 2
    assert "no complete header record; nothing to recover" in capsys.readouterr().err

    assert main(["run", str(job(root, "mcap")), "--quiet"]) == 0
    same_outputs(root / "baseline", run)
    assert is_complete(run / "run.mcap")
    no_temporaries(run)


def limited(nbytes: int):
    """A child's file-size limit, as a full disk would stop its writes; EFBIG instead of SIGXFSZ."""

    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))

    return apply


def one_error_line(proc: subprocess.Popen) -> str:
    err = proc.communicate(timeout=180)[1]
    assert proc.returncode == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_full_disk_during_inference(root):
    run = root / "full"
    limit = 12_000  # under a tile's results (32² pixels × 25 bytes), over what a run writes before them
    proc = start(["run", str(job(root, "full")), "--quiet"], root, preexec_fn=limited(limit))
    line = one_error_line(proc)
    assert line.startswith(f"riskflow run: error: cannot write {run}/tiles/") and ".npz: File too large" in line, line
    assert f"files are limited to {limit:,} bytes by ulimit -f); make room and rerun" in line, line
    assert not complete_rasters(run) and not stages(run) and not list(run.rglob("*.partial"))

    assert main(["run", str(job(root, "full")), "--quiet"]) == 0
    same_outputs(root / "baseline", run)
    no_temporaries(run)


def test_full_disk_while_rewriting_a_finished_run_keeps_its_files(root, tmp_path):
    run = tmp_path / "report"
    shutil.copytree(root / "baseline", run)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    big = [p for p in before if p.suffix in (".png", ".geojson") and p.stat().st_size > 50_000]
    assert big
    proc = start(["report", str(run)], root, preexec_fn=limited(min(p.stat().st_size for p in big) // 2))
    line = one_error_line(proc)
    assert line.startswith(f"riskflow report: error: cannot write {run}/") and ": File too large" in line, line
    failed = Path(line.split("cannot write ")[1].split(": File too large")[0])
    assert before[failed] == failed.read_bytes(), "the file being rewritten keeps its old content"
    assert {p for p in run.rglob("*") if p.is_file()} == set(before), "no temporary left, nothing lost"
    for p in before:
        if p.suffix in (".json", ".geojson"):
            json.loads(p.read_text())


def test_worker_killed_on_local_cluster(root):
    run = root / "cluster"
    psutil = pytest.importorskip("psutil")
    cluster = {"local_cluster": {"workers": 2, "threads_per_worker": 1, "memory_limit": "2GiB"}}
    proc = start(["infer", str(job(root, "cluster", scheduler=cluster)), "--quiet"], root)
    killed = []

    def kill_a_worker() -> bool:
        tiles = len(list((run / "tiles").glob("*.npz"))) if (run / "tiles").exists() else 0
        if not 2 <= tiles < TILES - 4:
            return False
        workers = [p for p in psutil.Process(proc.pid).children() if "spawn_main" in " ".join(p.cmdline())]
        if len(workers) < 2:
            return False
        workers[0].kill()
        killed.append(workers[0].pid)
        return True

    deadline = time.monotonic() + 180
    while not kill_a_worker():
        assert proc.poll() is None, "the run ended before a worker could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert proc.wait(timeout=300) == 0, proc.stderr.read()
    assert not psutil.pid_exists(killed[0]) or psutil.Process(killed[0]).status() == psutil.STATUS_ZOMBIE
    same_outputs(root / "baseline", run, rasters=INFER, docs=[])
    no_temporaries(run)


# (the stage a run is killed in, whether that run was started with --force); each run reruns the one killed before
KILLS = [("stitching", False), ("cost", True), ("plan", False), ("sample", False), ("assign", False), ("evaluate", False), ("report", False)]


def whole(run: Path) -> list[str]:
    """The stages manifest.json records, after checking each is in order and its every output whole."""
    if not (run / "manifest.json").exists():
        return []
    manifest = json.loads((run / "manifest.json").read_text())
    done = list(manifest["stages"])
    assert done == [s for s in STAGES if s in done]
    for name in done:
        for out in manifest["stages"][name]["outputs"]:
            path = run / out
            if path.suffix == ".tif":
                read_all(path)
            elif path.suffix in (".json", ".geojson"):
                json.loads(path.read_text())
            elif path.suffix == ".npz":
                with np.load(path) as z:
                    [z[k] for k in z.files]
            else:
                assert path.exists(), out
    return done


def test_kill_during_stitching_and_every_later_stage_then_rerun(root):
    """Each run is killed in the next phase; what it leaves is whole, and the last reruns to an unbroken run's outputs."""
    run = root / "chain"
    # threads: the plan searches run in a process pool; no MCAP record (its kill is test_kill_during_mcap_writing_then_recover)
    args = ["run", str(job(root, "chain", scheduler="threads", record={"mcap": False})), "--quiet"]
    for phase, force in KILLS:
        since = log_size(run)
        proc = start(args + ["--force"] * force, root)
        if phase == "stitching":
            kill_when(proc, lambda: (run / ".assemble").exists())
        else:
            kill_when(proc, lambda: started(run, phase, since))
        done = whole(run)
        stage = "infer" if phase == "stitching" else phase
        assert stage not in done or phase in ("assign", "evaluate"), f"killed after {phase}"  # those two take milliseconds
    since = log_size(run)
    assert main(args) == 0
    assert skipped(run, since) == set(done), "a rerun reuses every stage the killed run finished"
    same_outputs(root / "baseline", run)
    no_temporaries(run)
    since = log_size(run)
    assert main(args + ["--force"]) == 0
    assert not skipped(run, since)
    same_outputs(root / "baseline", run)
    no_temporaries(run)


def test_two_runs_into_one_folder_half_a_second_apart(root):
    """One completes as an unbroken run would; the other is refused at once naming the first; a third skips all."""
    run = root / "twice"
    args = ["run", str(job(root, "twice")), "--quiet"]
    first = start(args, root)
    time.sleep(0.5)
    second = start(args, root)
    deadline = time.monotonic() + 180
    while first.poll() is None and second.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    refused, ran = (first, second) if first.poll() is not None else (second, first)
    assert ran.poll() is None, "the refused run ended while the other still ran"
    err = refused.stderr.read().strip().splitlines()
    assert refused.returncode == 2 and len(err) == 1, err
    assert err[0].startswith(f"riskflow run: error: {run}: run folder is in use by another riskflow run (pid {ran.pid} on host "), err
    assert ran.wait(timeout=300) == 0, ran.stderr.read()
    ran.stderr.close()
    refused.stderr.close()
    same_outputs(root / "baseline", run)
    since = log_size(run)
    assert main(args) == 0
    assert skipped(run, since) == set(whole(run))


def interrupt_when(proc: subprocess.Popen, ready, delay: float, timeout: float = 180) -> tuple[int, list[str]]:
    """SIGINT to the process group (what Ctrl-C in a terminal does) `delay` s after ready() holds: (status, stderr lines)."""
    wait_until(proc, ready, timeout, "interrupt")
    time.sleep(delay)
    os.killpg(proc.pid, signal.SIGINT)
    try:
        err = proc.communicate(timeout=60)[1]
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail(f"still running 60 s after Ctrl-C: {proc.communicate()[1]}")
    assert not left_in_group(proc.pid), "a worker outlived the interrupted run"
    return proc.returncode, err.strip().splitlines()


def left_in_group(pgid: int) -> list[str]:
    """The live processes (zombies aside: an orphan's reaper may be slow) of a process group."""
    psutil = pytest.importorskip("psutil")
    left = []
    for p in psutil.process_iter(["pid", "status", "cmdline"]):
        try:
            if os.getpgid(p.info["pid"]) == pgid and p.info["status"] != psutil.STATUS_ZOMBIE:
                left.append(" ".join(p.info["cmdline"] or []))
        except ProcessLookupError:
            pass
    return left


def tiles_done(run: Path, n: int):
    return lambda: (run / "tiles").is_dir() and len(list((run / "tiles").glob("*.npz"))) >= n


def test_ctrl_c_under_processes_exits_130_with_one_line_and_the_rerun_completes(root):
    """Ctrl-C in inference, then four times in the plan stage at different moments (worker start-up, mid-search):
    every time status 130, one line, no worker traceback, the stage not recorded; the rerun equals an unbroken run."""
    run = root / "ctrl-c"
    args = ["run", str(job(root, "ctrl-c", scheduler="processes", record={"mcap": False})), "--quiet"]
    tries = [(tiles_done(run, 2), 0.0, "infer")] + [(None, delay, "plan") for delay in (0.0, 0.3, 0.8, 1.5)]
    for ready, delay, stage in tries:
        since = log_size(run)
        status, err = interrupt_when(start(args, root), ready or (lambda: started(run, stage, since)), delay)
        assert status == 130 and err == ["riskflow run: interrupted"], (stage, delay, status, err)
        assert stage not in whole(run), (stage, delay)
    since = log_size(run)
    assert main(args) == 0
    assert skipped(run, since) == {"infer", "cost"}
    same_outputs(root / "baseline", run)
    no_temporaries(run)


def plan_fingerprint(run: Path) -> str:
    return json.loads((run / "manifest.json").read_text())["stages"]["plan"]["fingerprint"]


def test_ctrl_c_in_the_coarse_planners_process_pool_under_threads(root):
    """planning.coarsen > 1 under `threads` runs the searches in a process pool: Ctrl-C there is the same one line."""
    coarse = {"scheduler": "threads", "planning": {"coarsen": 2}, "record": {"mcap": False}}
    for out in ("coarse-ref", "coarse"):  # the baseline's inference is reused: only the plan and later stages run
        shutil.copytree(root / "baseline", root / out)
    assert main(["run", str(job(root, "coarse-ref", **coarse)), "--quiet"]) == 0
    run = root / "coarse"
    args = ["run", str(job(root, "coarse", **coarse)), "--quiet"]
    for delay in (0.0, 0.5):
        since = log_size(run)
        status, err = interrupt_when(start(args, root), lambda: started(run, "plan", since), delay)
        assert status == 130 and err == ["riskflow run: interrupted"], (delay, status, err)
        assert plan_fingerprint(run) == plan_fingerprint(root / "baseline"), "the interrupted plan is not recorded"
        whole(run)
    since = log_size(run)
    assert main(args) == 0
    assert {"infer", "cost"} <= skipped(run, since)
    same_outputs(root / "coarse-ref", run)
