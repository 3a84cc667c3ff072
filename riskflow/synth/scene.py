"""Synthetic, seeded, georeferenced aerial scenes with pixel-exact ground truth.

A scene is a procedural city on the infinite pixel plane: a jittered grid of
streets (roads of varying width with sidewalks, canals with bridges) bounds
city blocks that are residential, downtown, park, parking or open/ruined
ground. Every object comes from a generator seeded by (seed, "synth", kind,
grid index), and every noise value is a hash of (seed, global pixel); a
window is rendered from the objects that reach it. So any window of a scene
is the same whatever the window size or order, and huge scenes stream to
disk with bounded memory.

Geometry is in pixels and sized for 0.5 m pixels (roads 12-30 px, cars
~9x4 px, blocks ~100-250 px); ``pixel_size`` only sets the georeferencing.
Shadows (sun in the north-west, shadows cast to the south-east) change
appearance, never labels. With ``shift`` a flood of muddy water, which a
model trained on unshifted scenes has never seen, covers ground near the
scene centre; it is labelled water.

This module renders windows and writes scenes; synth_style holds the classes
and colours, synth_drawing the noise, canvas and primitives, synth_blocks and
synth_streets the procedural city, synth_flood the domain shift.
"""

from __future__ import annotations

import json
import math
import os
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
from rasterio.crs import CRS
from rasterio.transform import Affine
from rasterio.windows import Window

from riskflow.classes import NODATA_LABEL, colormap
from riskflow.raster import gtiff_options
from riskflow.seeding import derive_seed
from riskflow.synth.drawing import (
    Canvas,
    bits_to_unit,
    pixel_hash,
    rgb_array,
    value_noise,
)
from riskflow.synth.flood import Flood, flood_depth, make_flood
from riskflow.synth.streets import scene_layers
from riskflow.synth.style import (
    FLOOD_APPEARANCE,
    FLOODABLE,
    SHADOW_TINT,
    SYNTH_CLASSES,
    TEX,
    TINT,
    WATER,
)

# --- rendering ------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneWindow:
    """One rendered window: image (3, h, w) uint8 RGB, labels (h, w) uint8, shift_mask (h, w) uint8 or None."""

    image: np.ndarray
    labels: np.ndarray
    shift_mask: np.ndarray | None


def render_window(seed: int, window: Window, scene_shape: tuple[int, int], *, shift: bool = False) -> SceneWindow:
    """Render one window of the scene of `seed` (scene_shape = (height, width) places the flood).

    Pure function of (seed, scene_shape, shift) and global pixel position: any tiling of a
    scene into windows gives the same pixels.
    """
    return render(seed, window, make_flood(seed, *scene_shape) if shift else None)


def render(seed: int, window: Window, flood: Flood | None) -> SceneWindow:
    """Draw ground, shadows, then tall objects; flood the ground; add textures and sensor noise."""
    col0, row0 = int(window.col_off), int(window.row_off)
    w, h = int(window.width), int(window.height)
    c = Canvas(col0, row0, w, h)
    layers = scene_layers(seed, col0, row0, col0 + w, row0 + h)
    for p in layers.ground:
        p.draw(c)
    for p in layers.ground + layers.tall:
        if hasattr(p, "shade"):
            p.shade(c)
    for p in layers.tall:
        p.draw(c)

    cols, rows = np.arange(col0, col0 + w), np.arange(row0, row0 + h)
    appearance = c.label.copy()
    mask = None
    if flood is not None:
        depth = flood_depth(flood, cols, rows)
        mask = np.zeros((h, w), np.uint8)
        if depth is not None:
            wet = (depth > 0) & FLOODABLE[c.label]
            mask[wet] = 1
            alpha = (0.55 + 0.45 * np.clip(depth[wet] / 0.15, 0, 1))[:, None]
            darker = (1 - 0.12 * np.clip(depth[wet] / 0.5, 0, 1))[:, None]
            c.rgb[wet] = alpha * darker * rgb_array(flood.colour) + (1 - alpha) * c.rgb[wet]
            c.label[wet] = WATER
            appearance[wet] = FLOOD_APPEARANCE

    def noise(name: str, spacing: float) -> np.ndarray:
        return value_noise(derive_seed(seed, "synth", "noise", name), spacing, cols, rows)

    white = pixel_hash(cols[None, :], rows[:, None], derive_seed(seed, "synth", "noise", "pixel"))
    tex = TEX[appearance]
    factor = (1 + tex[..., 0] * noise("low", 160) + tex[..., 1] * noise("mid", 24) + tex[..., 2] * noise("fine", 4)
              + tex[..., 3] * (bits_to_unit(white, 0) + bits_to_unit(white, 16)) / 2)  # fmt: skip
    factor *= 1 + 0.04 * noise("light", 1024)  # uneven illumination across the mosaic
    rgb = c.rgb * factor[..., None] + TINT[appearance] * noise("hue", 64)[..., None]
    rgb *= 1 - c.shadow[..., None] * SHADOW_TINT
    for band, bits in enumerate((32, 48)):
        rgb[..., band] += 3 * bits_to_unit(white, bits)
    blue = pixel_hash(cols[None, :], rows[:, None], derive_seed(seed, "synth", "noise", "blue"))
    rgb[..., 2] += 3 * bits_to_unit(blue, 0)
    image = np.rint(np.clip(rgb, 0, 255)).astype(np.uint8).transpose(2, 0, 1)
    return SceneWindow(np.ascontiguousarray(image), c.label, mask)


# --- writing --------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneFiles:
    """Paths of a written scene; shift_mask is None without a domain shift."""

    image: Path
    labels: Path
    shift_mask: Path | None


def _class_table() -> str:
    """The class table as JSON, in the form of a job's `classes` (cost inf as the string "inf")."""
    table = [{"name": k.name, "color": "#%02x%02x%02x" % k.color, "cost": "inf" if math.isinf(k.cost) else k.cost}
             for k in SYNTH_CLASSES]  # fmt: skip
    return json.dumps(table)


def write_scene(
    out_dir: str | os.PathLike,
    width: int,
    height: int,
    seed: int,
    *,
    shift: bool = False,
    crs: str = "EPSG:32633",
    pixel_size: float = 0.5,
    origin: tuple[float, float] = (500000.0, 4_650_000.0),
    block: int = 1024,
) -> SceneFiles:
    """Write image.tif (RGB), labels.tif (ground truth) and, with shift, shift_mask.tif into out_dir.

    All on one north-up grid whose top-left corner is origin (x, y) in the projected crs,
    rendered and written window by window (block x block px) so memory stays bounded; the
    pixels do not depend on block. Files appear atomically (temporary names, then rename);
    a stale shift_mask.tif is removed when shift is False.
    """
    if not (isinstance(width, int) and isinstance(height, int)) or width < 1 or height < 1:
        raise ValueError(f"scene size must be positive integers, got width={width!r} height={height!r}")
    if block < 16:
        raise ValueError(f"block must be at least 16 px, got {block}")
    if not pixel_size > 0:
        raise ValueError(f"pixel_size must be positive, got {pixel_size}")
    crs_obj = CRS.from_user_input(crs)
    if not crs_obj.is_projected:
        raise ValueError(f"crs {crs!r} is not a projected CRS")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = ["image", "labels"] + (["shift_mask"] if shift else [])
    final = {n: out / f"{n}.tif" for n in names}
    tag = uuid.uuid4().hex[:12]
    tmp = {n: out / f".{n}.{tag}.tif.tmp" for n in names}
    transform = Affine(pixel_size, 0.0, origin[0], 0.0, -pixel_size, origin[1])  # north up, origin = top-left corner
    common = dict(width=width, height=height, crs=crs_obj, transform=transform, **gtiff_options("uint8"))
    profiles = {
        "image": dict(common, count=3, photometric="rgb", interleave="pixel"),
        "labels": dict(common, count=1, nodata=NODATA_LABEL),
        "shift_mask": dict(common, count=1),
    }
    tags = dict(generator="riskflow.synth.scene", seed=str(seed), shift=str(bool(shift)).lower(), classes=_class_table(),
                class_names=",".join(k.name for k in SYNTH_CLASSES))  # fmt: skip
    flood = make_flood(seed, height, width) if shift else None
    try:
        with rasterio.Env():
            dsts = {n: rasterio.open(tmp[n], "w", **profiles[n]) for n in names}
            try:
                dsts["labels"].write_colormap(1, colormap(SYNTH_CLASSES))
                dsts["image"].descriptions = ("red", "green", "blue")
                dsts["labels"].descriptions = ("label",)
                if shift:
                    dsts["shift_mask"].descriptions = ("shift_mask",)
                for ds in dsts.values():
                    ds.update_tags(**tags)
                for r in range(0, height, block):
                    for col in range(0, width, block):
                        win = Window(col, r, min(block, width - col), min(block, height - r))
                        part = render(seed, win, flood)
                        dsts["image"].write(part.image, window=win)
                        dsts["labels"].write(part.labels, 1, window=win)
                        if shift:
                            dsts["shift_mask"].write(part.shift_mask, 1, window=win)
            finally:
                for ds in dsts.values():
                    ds.close()
        for n in names:
            os.replace(tmp[n], final[n])
    except BaseException:
        for p in tmp.values():
            p.unlink(missing_ok=True)
        raise
    if not shift:
        (out / "shift_mask.tif").unlink(missing_ok=True)
    return SceneFiles(final["image"], final["labels"], final.get("shift_mask"))
