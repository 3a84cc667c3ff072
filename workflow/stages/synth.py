"""The synth stage: a synthetic scene (image and ground truth) written into the run folder, for `input.synth` jobs."""

from __future__ import annotations

from riskflow.synth import write_scene

from ..run import Run, Stage, section


def run(run: Run) -> tuple[list[str], dict]:
    s = run.job.input.synth
    files = write_scene(run.dir.file("scene"), s.width, s.height, s.seed, shift=s.shift)
    outs = ["scene/image.tif", "scene/labels.tif"] + (["scene/shift_mask.tif"] if files.shift_mask else [])
    return outs, {"width": s.width, "height": s.height}


def settings(run: Run) -> tuple:
    return (section(run.job.input.synth),)


STAGE = Stage("synth", run, settings, applies=lambda job: job.input.synth is not None,
              needs_grid=False)
