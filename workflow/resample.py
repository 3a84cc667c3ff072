"""Enough samples for the tail, cheaply: S ≫ T MC passes only on the inference tiles the candidate routes cross.

Each such tile is rerun exactly as the infer stage ran it — same core + halo, same
seed derive_seed(seed, "infer", row, col), pass t's dropout masks from
(seed, "dropout", t) — but with S passes, so its first T passes are samples.tif's
and the result depends on neither the scheduler nor the worker count. A tile
counts as crossed when a route cell lies within the blocking rule's margin
(riskflow.planning.blocking.window_margin) of it, so every cell the rule looks at was
resampled. Tiles are durable files under plan/passes/ (a resumed run keeps them).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
from rasterio.windows import Window

from riskflow.raster import Tile, tile_grid

from . import infer as infer_mod
from .rundir import fingerprint

PASSES = "plan/passes"


def crossed_tiles(tiles: list[Tile], pixels: np.ndarray, shape: tuple[int, int], tile: int, margin: int) -> list[Tile]:
    """The tiles of the grid (row-major, size `tile`) whose core lies within `margin` cells of a pixel (flat indices)."""
    rows, cols = np.asarray(pixels) // shape[1], np.asarray(pixels) % shape[1]
    n_rows, n_cols = -(-shape[0] // tile), -(-shape[1] // tile)
    steps = sorted({*range(-margin, margin + 1, tile), margin})
    keys = set()
    for dr in steps:
        i = np.clip((rows + dr) // tile, 0, n_rows - 1)
        for dc in steps:
            j = np.clip((cols + dc) // tile, 0, n_cols - 1)
            keys |= set(zip(i.tolist(), j.tolist()))
    return [t for t in tiles if (t.row, t.col) in keys]


def resample(run, pixels: np.ndarray, passes: int, margin: int) -> tuple[Path, list[Tile], int]:
    """Run `passes` MC passes on the tiles within `margin` of the route pixels; returns (folder, tiles, tiles computed)."""
    job, grid = run.job, run.grid
    tiles = tile_grid(grid.height, grid.width, job.inference.tile, job.inference.halo)
    crossed = crossed_tiles(tiles, pixels, grid.shape, job.inference.tile, margin)
    folder = run.dir.file(PASSES)
    stamp = folder / "FINGERPRINT"
    key = fingerprint("passes", infer_mod.inference_settings(run), passes)  # what the passes depend on: the inference and S
    if stamp.exists() and stamp.read_text() != key:
        for p in folder.glob("*.npz"):
            p.unlink()
    folder.mkdir(parents=True, exist_ok=True)
    stamp.write_text(key)
    spec = infer_mod.infer_spec(run, passes, folder, with_labels=False)
    todo = [t for t in crossed if not infer_mod.tile_path(folder, t).exists()]
    run.progress.start("sample", len(crossed), unit="tile", done=len(crossed) - len(todo))
    run.sched.map(infer_mod.infer_tile, [(spec, t, False) for t in todo], on_done=lambda i, r: run.progress.advance(), name="resample-tile")
    run.progress.finish()
    return folder, crossed, len(todo)


class PassWindows:
    """Windows of the resampled passes: read(window) → (S, h, w) labels; `fill` where no tile was resampled."""

    def __init__(self, folder: Path, tiles: list[Tile], passes: int, fill: int, cached: int = 4):
        self.folder, self.tiles, self.passes, self.fill = folder, tiles, passes, fill
        self.samples = functools.lru_cache(maxsize=cached)(self.tile_samples)

    def tile_samples(self, tile: Tile) -> np.ndarray:
        """(S, h, w) labels of one resampled tile's core, read from its file."""
        with np.load(infer_mod.tile_path(self.folder, tile)) as z:
            return z["samples"]

    def read(self, win: Window) -> np.ndarray:
        r0, c0, h, w = int(win.row_off), int(win.col_off), int(win.height), int(win.width)
        out = np.full((self.passes, h, w), self.fill, np.uint8)
        for t in self.tiles:
            tr, tc, th, tw = int(t.core.row_off), int(t.core.col_off), int(t.core.height), int(t.core.width)
            rs, re = max(r0, tr), min(r0 + h, tr + th)
            cs, ce = max(c0, tc), min(c0 + w, tc + tw)
            if rs < re and cs < ce:
                out[:, rs - r0 : re - r0, cs - c0 : ce - c0] = self.samples(t)[:, rs - tr : re - tr, cs - tc : ce - tc]
        return out
