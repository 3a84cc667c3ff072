"""The state of one run and the `Stage` record every stage module ends with.

A `Stage` holds everything the driver needs about a stage: its body, the
settings its fingerprint hashes, what it publishes to the MCAP record (read
back from its files, so a skipped stage records the same as a fresh one), what
it published while running (replayed from its files when it is skipped) and the
jobs it applies to; which commands plan it is workflow.stages' table.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from riskflow import planning  # lazy: its modules load when a stage first uses them
from riskflow.raster import Grid
from riskflow.recording import Recorder

from .artefacts import ADAPTED
from .checks import Checked
from .job import Job
from .progress import Progress
from .rundir import RunDir, input_hash
from .schedulers import Scheduler


class NullRecorder:
    """Stands in for the recorder when the job turns MCAP off (or a report is regenerated): every call does nothing."""

    def __getattr__(self, name: str) -> Callable[..., None]:
        return lambda *a, **k: None


@dataclass
class Run:
    """The state the driver threads through the stages of one run."""

    job: Job
    job_path: Path
    dir: RunDir
    sched: Scheduler | None  # None when a report is regenerated from a finished run folder
    progress: Progress
    rec: Recorder | NullRecorder
    checked: Checked = field(default_factory=Checked)
    fps: dict[str, str] = field(default_factory=dict)
    hashes: dict[str, str] = field(default_factory=dict)
    ran: dict[str, str] = field(default_factory=dict)  # stage → "ran" / "skipped" in this invocation

    @property
    def mosaic(self) -> Path | str:
        if self.job.input.synth is not None:
            return self.dir.file("scene/image.tif")
        return self.job.input.mosaic

    @property
    def labels(self) -> Path | None:
        if self.job.input.synth is not None:
            return self.dir.file("scene/labels.tif")
        if self.job.input.label_colors and self.job.input.labels is not None:  # the colours may decode only sparse labels
            return self.dir.file("truth/labels.tif")
        return self.job.input.labels

    @property
    def checkpoint(self) -> Path:
        """The checkpoint inference runs: the adapt stage's when the job gives sparse labels, else the job's."""
        if self.job.input is not None and self.job.input.sparse_labels is not None:
            return self.dir.file(ADAPTED)
        return self.job.model.checkpoint

    @property
    def grid(self) -> Grid:
        return self.checked.grid

    @property
    def radius_px(self) -> float:
        """The vehicle's radius (planning.vehicle_radius_m) in cells of the mosaic."""
        return self.job.planning.vehicle_radius_m / self.grid.pixel_size

    @property
    def blocking(self) -> planning.BlockingRule:
        """The job's blocking rule (sampling.blocking) for this vehicle on this grid."""
        s = self.job.sampling
        return planning.BlockingRule(s.blocking, self.radius_px, s.detour_m / self.grid.pixel_size, max(self.grid.shape))

    def input_hash(self, path: Path | str | None) -> str | None:
        """The hash of an input file (or GDAL virtual path), computed once per run (None for no file)."""
        if path is None:
            return None
        key = str(path)
        if key not in self.hashes:
            self.hashes[key] = input_hash(path)
        return self.hashes[key]


def no_record(run: Run) -> None:
    """The record of a stage that publishes nothing to MCAP."""


def always(job: Job) -> bool:
    """A stage that every job has."""
    return True


@dataclass(frozen=True)
class Stage:
    """One stage of a run: what the driver plans, fingerprints, runs, skips and records."""

    name: str
    run: Callable[[Run], tuple[list[str], dict]]  # work → (outputs relative to the run folder, info for the manifest)
    settings: Callable[[Run], tuple]  # what its fingerprint hashes besides the code version and the stage before
    record: Callable[[Run], None] = no_record  # what it publishes to MCAP, read from its files
    replay: Callable[[Run], None] = no_record  # what it published while running, republished from its files when skipped
    applies: Callable[[Job], bool] = always  # e.g. evaluate only with ground truth
    scratch: str | None = None  # a folder kept until the stage completes (dropped on --force / --from)
    needs_grid: bool = True  # checks the job's mosaic before it runs (not synth, which writes the mosaic)


def scene_job(job: Job, run_dir: RunDir) -> Job:
    """The job with a synthetic input replaced by the scene files its synth stage writes in the run folder."""
    if job.input is None or job.input.synth is None:
        return job
    scene = {"mosaic": run_dir.file("scene/image.tif"), "labels": run_dir.file("scene/labels.tif"), "synth": None}
    return job.model_copy(update={"input": job.input.model_copy(update=scene)})


def grid_tags(grid: Grid) -> dict[str, str]:
    """GeoTIFF tags that mark rasters on a nominal grid as not a real location."""
    if grid.nominal:
        return {"riskflow_grid": "NOMINAL grid: not a real location; pixel size is nominal"}
    return {}


def cost_map_name(lam: float) -> str:
    """The run-folder file of the cost map for risk weight λ."""
    return f"cost/cost_lambda_{lam:g}.tif"


def section(obj: Any) -> Any:
    """A job section as JSON-able data for a fingerprint (None when absent)."""
    return obj.model_dump(mode="json") if obj is not None else None
