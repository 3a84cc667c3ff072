"""The infer stage: MC-dropout inference per tile on the job's scheduler, stitched into the label/variance COGs,
and novelty.tif where the checkpoint holds novelty statistics.

Finished tiles are durable files under tiles/ (the stage's scratch folder), so
a killed run resumes with the tiles it has; they are dropped once the stitched
COGs exist.
"""

from __future__ import annotations

import dataclasses
import json
import time
import zipfile

import numpy as np

from riskflow.classes import palette
from riskflow.raster import atomic_path, tile_grid
from riskflow.reporting import write_label_styles

from .. import infer as infer_mod
from ..artefacts import LABEL, MOSAIC_PREVIEW, decimated
from ..memory import heap_reuse, release_free_heap
from ..run import Run, Stage, grid_tags
from ..rundir import write_text

TILES = "tiles"
TILE_RECORD = "record/infer_tiles.npz"  # what the stage published per tile, republished when a rerun skips it


def tiles_line(tiles: int, done: int, samples: int, device: str) -> str:
    return f"{tiles} tiles ({done} already done), T={samples}, device {device}"


def publish_tile(run: Run, pal: np.ndarray, result: dict, preview: np.ndarray | None) -> None:
    """One finished tile on /infer/tiles, and its label thumbnail on /infer/tile_preview when it has one."""
    run.rec.json("/infer/tiles", result, "riskflow.TileDone")
    if preview is not None:
        run.rec.image("/infer/tile_preview", pal[preview][..., :3], max_px=infer_mod.PREVIEW_PX, fmt="png")


def write_tile_record(run: Run, results: list[dict]) -> None:
    """The tiles' results and thumbnails as published, so that a rerun that skips the stage can publish them again."""
    arrays = {f"preview_{r['key']}": r["preview"] for r in results if "preview" in r}
    meta = json.dumps([{k: v for k, v in r.items() if k != "preview"} for r in results])
    path = run.dir.file(TILE_RECORD)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, results=np.array(meta), **arrays)



def run(run: Run) -> tuple[list[str], dict]:
    job, grid = run.job, run.grid
    inf = job.inference
    tiles = tile_grid(grid.height, grid.width, inf.tile, inf.halo)
    tile_dir = run.dir.file(TILES)
    stamp = tile_dir / "FINGERPRINT"
    stale = stamp.exists() and stamp.read_text() != run.fps["infer"]
    for p in tile_dir.glob("*.npz"):  # reused only under the same fingerprint, and only if whole (a zip with its directory)
        if stale or not zipfile.is_zipfile(p):
            p.unlink()
    write_text(stamp, run.fps["infer"])
    novelty = checkpoint_novelty(job.model.checkpoint)
    spec = dataclasses.replace(infer_mod.infer_spec(run, inf.samples, tile_dir, with_labels=True), novelty=novelty is not None)
    device = spec.device
    done = [t for t in tiles if infer_mod.tile_path(tile_dir, t).exists()]
    todo = [t for t in tiles if not infer_mod.tile_path(tile_dir, t).exists()]
    core_mp = grid.width * grid.height / 1e6
    run.progress.start("infer", len(tiles), unit="tile", done=len(done))
    run.rec.log("infer", "info", tiles_line(len(tiles), len(done), inf.samples, device))
    # label thumbnails for the record from up to tile_previews tiles spread evenly over those computed now
    n_previews = min(job.record.tile_previews, len(todo)) if job.record.mcap else 0
    with_preview = set(np.linspace(0, len(todo) - 1, n_previews).round().astype(int).tolist()) if n_previews else set()
    pal = palette(job.class_specs)
    t0 = time.perf_counter()
    results: list[dict] = []

    def on_done(i: int, result: dict) -> None:
        run.progress.advance(fresh=not result.get("cached"))
        publish_tile(run, pal, {k: v for k, v in result.items() if k != "preview"}, result.get("preview"))
        if job.record.mcap:
            results.append(result)

    resources = {"GPU": 1} if device == "cuda" and run.sched.distributed else None
    with heap_reuse():  # activations reuse freed heap instead of faulting in fresh pages (workflow.memory)
        run.sched.map(
            infer_mod.infer_tile, [(spec, t, i in with_preview) for i, t in enumerate(todo)], on_done=on_done, name="infer-tile", resources=resources
        )
    run.progress.finish()
    seconds = time.perf_counter() - t0
    if job.record.mcap:
        write_tile_record(run, results)
    release_free_heap()  # the worker threads' arenas, before assembly allocates in the main thread
    rasters = [n for n in infer_mod.RASTERS if (n != "nll" or run.labels is not None) and (n != "novelty" or novelty)]
    run.progress.start("stitch", len(tiles) + 1 + len(rasters), unit="step", note=f"{len(tiles)} tiles, then {1 + len(rasters)} COGs")
    names = infer_mod.assemble(
        tiles,
        tile_dir,
        run.dir.path,
        mosaic=run.mosaic,
        grid_crs=grid.crs,
        grid_transform=grid.transform,
        samples=inf.samples,
        classes=job.class_specs,
        with_nll=run.labels is not None,
        thumb_factor=spec.thumb_factor,
        extra_tags=grid_tags(grid),
        on_step=run.progress.advance,
    )
    run.progress.finish()
    if novelty is None:  # a previous run's, from a checkpoint that had the statistics
        run.dir.file("novelty.tif").unlink(missing_ok=True)
    names += [p.name for p in write_label_styles(run.dir.file(LABEL), job.class_specs)]
    return names, {
        "tiles": len(tiles),
        "tiles_computed": len(todo),
        "tiles_resumed": len(done),
        "megapixels": round(core_mp, 3),
        "mp_per_s": round(core_mp * len(todo) / max(len(tiles), 1) / seconds, 4) if todo else None,
        "device": device,
        "adapt": inf.adapt if inf.adapt == "none" else f"{inf.adapt} (weight {inf.adapt_weight:g})",
        "novelty": novelty,  # None: the checkpoint has no novelty statistics, and there is no novelty.tif
    }


def checkpoint_novelty(path) -> dict | None:
    """{method, threshold, quantile} of the checkpoint's novelty statistics (checked before work), or None."""
    from riskflow.perception import load_checkpoint

    stats = load_checkpoint(path)[1].get("novelty")
    return None if stats is None else {k: stats[k] for k in ("method", "threshold", "quantile")}


def record(run: Run) -> None:
    rec, job, max_px = run.rec, run.job, run.job.record.preview_max_px
    rgb = decimated(run.dir.file(MOSAIC_PREVIEW), max_px, band=None)[0]
    rec.image("/input/mosaic", np.moveaxis(rgb, 0, -1), max_px=max_px)
    labels, t = decimated(run.dir.file(LABEL), max_px)
    rec.label_grid("/maps/label", labels, palette(job.class_specs), t, max_px=max_px)
    names = [n for n in ("variance", "entropy", "mutual_info", "novelty") if run.dir.file(f"{n}.tif").exists()]
    run.progress.start("record maps", len(names), unit="raster")
    for name in names:
        a, t = decimated(run.dir.file(f"{name}.tif"), max_px)
        rec.float_grid(f"/maps/{name}", a, t, max_px=max_px, field=name)
        run.progress.advance()
    run.progress.finish()


def replay(run: Run) -> None:
    """The tile messages of the run that computed the tiles, from record/infer_tiles.npz."""
    info, path = run.dir.manifest["stages"]["infer"], run.dir.file(TILE_RECORD)
    run.rec.log("infer", "info", tiles_line(info["tiles"], info["tiles_resumed"], run.job.inference.samples, info["device"]))
    if not path.exists():
        run.rec.log("infer", "warning", f"{TILE_RECORD} not found: this run folder kept no per-tile record to republish")
        return
    pal = palette(run.job.class_specs)
    with np.load(path) as z:
        results = json.loads(str(z["results"]))
        run.progress.start("record infer", len(results), unit="tile")
        for r in results:
            key = f"preview_{r['key']}"
            publish_tile(run, pal, r, z[key] if key in z.files else None)
            run.progress.advance()
    run.progress.finish()


STAGE = Stage("infer", run, infer_mod.inference_settings, record=record, replay=replay, scratch=TILES)
