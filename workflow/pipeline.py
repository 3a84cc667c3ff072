"""`riskflow run`: the driver that plans, fingerprints, skips or runs, and records the stages of workflow.stages.

Stages run in order because each needs all of the one before it (no cost map
before every tile is stitched); each stage's fan-out is a dask graph on the
job's scheduler. A stage is skipped when manifest.json records the same
fingerprint (its settings, input hashes, the stage before) and its outputs exist.
"""

from __future__ import annotations

import json
import platform
import shutil
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from riskflow import __version__
from riskflow.raster import atomic_path
from riskflow.recording import SKIPPED, Recorder, write_layout

from .artefacts import LABEL, SAMPLES_TIF, VARIANCE
from .checks import Checked, check_job, check_run_folder, folder_owner
from .infer import ASSEMBLE
from .job import Job, JobError
from .lock import hold
from .memory import peak_rss_mb, release_free_heap
from .progress import Progress
from .run import NullRecorder, Run, Stage, scene_job
from .rundir import RunDir, fingerprint
from .schedulers import Scheduler
from .stages import INFER, stages_of

INFER_RASTERS = (LABEL, VARIANCE, SAMPLES_TIF)  # what `riskflow plan` alone starts from
LOG_TIMES = "record/log_times/{stage}.npy"  # the log times of a stage's messages when it ran, reused when a rerun skips it


def planned_stages(job: Job, command: str) -> list[Stage]:
    """The stages a command runs for this job, in order."""
    return [s for s in stages_of(command) if s.applies(job)]


def upstream_of(run: Run, first: Stage) -> str:
    """The fingerprint the first planned stage builds on: none, or (planning alone) the inference rasters."""
    if first.name in INFER:
        return ""
    rec = run.dir.manifest["stages"].get("infer")
    if rec and run.dir.is_done("infer", rec["fingerprint"]):
        return rec["fingerprint"]
    missing = [n for n in INFER_RASTERS if not run.dir.file(n).exists()]
    if missing:
        raise JobError(f"{run.dir.path}: {missing[0]} not found; run `riskflow infer` into this folder first")
    return fingerprint("rasters", *(run.input_hash(run.dir.file(n)) for n in INFER_RASTERS))


def stage_fingerprints(run: Run, stages: list[Stage]) -> None:
    """Fingerprint every stage from its settings, input hashes and the fingerprint of the stage before."""
    up = upstream_of(run, stages[0]) if stages else ""
    for s in stages:
        run.fps[s.name] = up = fingerprint(s.name, __version__, up, *s.settings(run))


def run_job(
    job: Job, job_path: Path, out: Path, *, command: str = "run", force: bool = False, from_stage: str | None = None, quiet: bool = False
) -> dict:
    """Run (or resume) the stages of `command` (run / infer / plan) of a job into run folder `out`; returns the manifest."""
    # Everything that can be checked is checked here (synthetic inputs after synth), before the run folder exists.
    checked = check_job(job, job_path, command) if job.input.synth is None else Checked()
    check_run_folder(job, out, force)
    stages = planned_stages(job, command)
    names = [s.name for s in stages]
    if from_stage is not None and from_stage not in names:
        raise JobError(f"--from {from_stage}: not a stage of this job (stages: {', '.join(names)})")
    with hold(out, command):  # before any write into the folder: one run at a time
        return run_locked(job, job_path, RunDir(out), checked, stages, command=command, force=force, from_stage=from_stage, quiet=quiet)


def run_locked(
    job: Job, job_path: Path, run_dir: RunDir, checked: Checked, stages: list[Stage], *, command: str, force: bool, from_stage: str | None, quiet: bool
) -> dict:
    """run_job's body, run while this process holds the run folder's lock."""
    # A killed run's half-written files (a COG being finished can be gigabytes) and the stitching's work folder.
    run_dir.remove_temporaries((ASSEMBLE,))
    owner = folder_owner(run_dir.path)
    if force and owner is not None and owner[0] != job.name:  # another job's folder: its outputs go, whole
        for done in run_dir.manifest["stages"].values():
            remove_outputs(run_dir, done.get("outputs", []))
        run_dir.manifest = {"stages": {}}
    if force:  # start clean: nothing of the planned stages is reused, even if this run is killed too
        for s in stages:
            run_dir.forget(s.name)
            if s.scratch:
                remove_scratch(run_dir.file(s.scratch))
        run_dir.save()
    progress = Progress(run_dir.file("run.log"), quiet=quiet)
    # `riskflow run` records to run.mcap; `infer` and `plan` alone to infer.mcap / plan.mcap.
    recorder = Recorder(run_dir.file(f"{command}.mcap")) if job.record.mcap else None
    rec = recorder if recorder is not None else NullRecorder()
    if recorder is not None:
        recorder.install_sigterm()
    with Scheduler(job.scheduler) as sched:
        run = Run(job, job_path, run_dir, sched, progress, rec, checked)
        try:
            record_job(run)
            if sched.dashboard:
                progress.say(f"dask dashboard: {sched.dashboard}")
                progress.event(event="dashboard", url=sched.dashboard)
            rerun = force
            for i, stage in enumerate(stages):
                if stage.needs_grid and run.checked.grid is None:
                    run.checked = check_job(scene_job(job, run_dir), job_path, command)
                stage_fingerprints(run, stages[: i + 1])
                rerun = rerun or stage.name == from_stage
                run_stage(run, stage, rerun)
            run_dir.manifest.update(provenance(run), last_run=dict(run.ran))
            run_dir.save()
            rec.attachment("manifest.json", json.dumps(run_dir.manifest, indent=2, default=str).encode(), "application/json")
            rec.metadata("manifest", {k: f"{v['seconds']} s, fingerprint {v['fingerprint']}" for k, v in run_dir.manifest["stages"].items()})
        finally:
            progress.finish()
            if recorder is not None:
                recorder.close()
    if recorder is not None and run.grid is not None:  # the layout for the channels the record now holds
        write_layout(recorder.path, (run.grid.width * run.grid.pixel_size, run.grid.height * run.grid.pixel_size), run.grid.nominal)
    return run_dir.manifest


def run_stage(run: Run, stage: Stage, rerun: bool) -> None:
    """Skip a stage that is up to date, else run it; either way publish its outputs to the record."""
    name, fp, run_dir, progress, rec = stage.name, run.fps[stage.name], run.dir, run.progress, run.rec
    skipped = not rerun and run_dir.is_done(name, fp)
    run.ran[name] = "skipped" if skipped else "ran"
    times_path = run_dir.file(LOG_TIMES.format(stage=name))
    if skipped:  # republished with the times it had when it ran: a rerun's record keeps the run's timeline
        rec.segment(np.load(times_path) if times_path.exists() else ())
    else:
        times_path.unlink(missing_ok=True)  # never another run's times for this run's messages
        rec.segment()
    if skipped:
        progress.event(event="skip", stage=name)
        progress.say(f"{name}: up to date, skipped")
        done = run_dir.manifest["stages"][name]
        rec.stage_start(name, SKIPPED)
        if run.job.record.mcap:
            stage.replay(run)
        rec.stage_end(name, done["seconds"], SKIPPED, finished=done["finished"])
    else:
        if rerun:
            run_dir.forget(name)
            if stage.scratch:  # --force / --from recompute every tile, not only the stitching
                remove_scratch(run_dir.file(stage.scratch))
        progress.event(event="start", stage=name)
        rec.stage_start(name)
        t0 = time.perf_counter()
        before = run_dir.manifest["stages"].get(name, {}).get("outputs", [])
        outputs, info = stage.run(run)
        remove_outputs(run_dir, set(before) - set(outputs))  # a λ or demand dropped: its map or figure goes too
        seconds = time.perf_counter() - t0
        release_free_heap()
        info["peak_rss_mb"] = peak_rss_mb()
        run_dir.mark_done(name, fp, outputs, seconds, **info)
        if stage.scratch:  # the stage's outputs are now the durable record
            remove_scratch(run_dir.file(stage.scratch))
        rec.stage_end(name, seconds, **{k: v for k, v in info.items() if np.isscalar(v)})
        progress.event(event="end", stage=name, seconds=round(seconds, 3), **info)
        progress.say(f"{name}: done in {seconds:.1f} s")
    if run.job.record.mcap:
        stage.record(run)
    times = rec.end_segment()
    rec.flush()
    if times and not skipped:
        write_log_times(times_path, times)


def write_log_times(path: Path, times: list[int]) -> None:
    """A stage's message log times (int64 ns, in order), written atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, np.asarray(times, dtype=np.int64))


def remove_outputs(run_dir: RunDir, names) -> None:
    """Delete files a stage wrote before and no longer writes (never anything outside the run folder)."""
    for name in names:
        path = run_dir.file(name)
        if path.is_file():
            path.unlink()


def remove_scratch(folder: Path, tries: int = 5) -> None:
    """Delete a stage's scratch folder, again if a late writer (a task of a worker that died, rerun) refilled it."""
    for _ in range(tries):
        shutil.rmtree(folder, ignore_errors=True)
        if not folder.exists():
            return
        time.sleep(0.2)


def provenance(run: Run) -> dict:
    """What the manifest records besides the stages: the resolved job, input hashes, versions, scheduler, grid."""
    pkgs = {}
    for p in ("riskflow", "numpy", "torch", "rasterio", "dask", "distributed", "scikit-image", "scipy", "foxglove-sdk", "mcap"):
        try:
            pkgs[p] = version(p)
        except PackageNotFoundError:
            pkgs[p] = None
    return {
        "job": run.job.model_dump(mode="json"),
        "job_file": str(run.job_path),
        "inputs": dict(run.hashes),
        "packages": pkgs,
        "python": platform.python_version(),
        "scheduler": run.sched.name,
        "grid": {
            "crs": run.grid.crs.to_wkt() if run.grid and run.grid.crs else None,
            "transform": list(run.grid.transform)[:6] if run.grid else None,
            "nominal": bool(run.grid and run.grid.nominal),
        },
    }


def record_job(run: Run) -> None:
    """The job file, the resolved job and its name and seed, attached to the record."""
    text = run.job_path.read_text(encoding="utf-8")
    run.rec.attachment("job.yaml", text.encode(), "application/yaml")
    resolved = run.job.model_dump(mode="json")
    run.rec.attachment("job.resolved.json", json.dumps(resolved, indent=2).encode(), "application/json")
    run.rec.metadata("job", {"name": run.job.name, "seed": str(run.job.seed), "file": str(run.job_path)})
