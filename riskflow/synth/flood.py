"""The domain shift: a flood of muddy water near the scene centre, labelled water, that a model trained on
unshifted scenes has never seen."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from riskflow.seeding import numpy_rng
from riskflow.synth.blocks import (
    Street,
    city_block,
    new_salt,
    overlaps,
    street_line,
    vary,
)
from riskflow.synth.drawing import Canvas, value_noise
from riskflow.synth.style import FLOODABLE, SPACING


@dataclass(frozen=True)
class Flood:
    blobs: tuple  # (cx, cy, rx, ry, salt) per blob
    colour: tuple


def _floodable_share(seed: int, cx: float, cy: float, rx: float, ry: float, blocks: dict) -> float:
    """Share of floodable ground under an ellipse, from the labels at a 32 x 32 grid of points:
    streets from their geometry, block points by drawing only that block's primitives there.
    `blocks` caches generated blocks between calls."""
    g = np.linspace(-1, 1, 32)
    u, v = np.meshgrid(g, g)
    inside = u**2 + v**2 <= 1
    px, py = cx + rx * u[inside], cy + ry * v[inside]

    def streets(axis: str, lo: float, hi: float) -> tuple[range, list[Street]]:
        ks = range(math.floor(lo / SPACING) - 2, math.floor(hi / SPACING) + 3)
        return ks, [street_line(seed, axis, k) for k in ks]

    kx, sx = streets("x", px.min(), px.max())
    ky, sy = streets("y", py.min(), py.max())
    # index of the last street whose outer edge is at or before the point; on that street's
    # far side lies a block unless the point is already on the next street
    bi = np.searchsorted([s.outer_hi for s in sx], px, side="right") - 1
    bj = np.searchsorted([s.outer_hi for s in sy], py, side="right") - 1
    on_x = px >= np.array([s.outer_lo for s in sx])[bi + 1]
    on_y = py >= np.array([s.outer_lo for s in sy])[bj + 1]
    wet = np.ones(px.size, bool)
    for n in np.flatnonzero(on_y & ~on_x):  # on a horizontal street: canal water stays water
        st = sy[bj[n] + 1]
        wet[n] = not (st.canal and st.lo <= py[n] < st.hi)
    for n in np.flatnonzero(~on_x & ~on_y):
        i, j = kx[bi[n]], ky[bj[n]]
        if (i, j) not in blocks:
            box = (sx[bi[n]].outer_hi, sy[bj[n]].outer_hi, sx[bi[n] + 1].outer_lo, sy[bj[n] + 1].outer_lo)
            layers, trees = city_block(seed, i, j, box)
            blocks[i, j] = layers.ground + layers.tall + trees
        c = Canvas(math.floor(px[n]), math.floor(py[n]), 1, 1)
        here = (c.col0, c.row0, c.col0 + 1, c.row0 + 1)
        for p in blocks[i, j]:
            if overlaps(p.bbox, here):
                p.draw(c)
        wet[n] = FLOODABLE[c.label[0, 0]]
    return float(wet.mean())


def make_flood(seed: int, height: int, width: int) -> Flood:
    """One or two irregular flood blobs near the scene centre, sized so that the ground they
    cover (buildings, trees and cars poke out) is 10-14% of the scene."""
    rng = numpy_rng(seed, "synth", "flood")
    n = 1 if rng.random() < 0.5 else 2
    target = rng.uniform(0.10, 0.14) * width * height
    shares = [1.0] if n == 1 else [0.6, 0.4]
    cx, cy = width * rng.uniform(0.4, 0.6), height * rng.uniform(0.4, 0.6)
    blobs = []
    for k, share in enumerate(shares):
        aspect = rng.uniform(0.7, 1.4)
        if k == 1:  # next to the first blob, still well inside the scene
            a = rng.uniform(0, 2 * math.pi)
            r = math.sqrt(share * target / math.pi)
            d = 0.9 * (blobs[0][2] + r)
            cx = float(np.clip(blobs[0][0] + d * math.cos(a), 0.25 * width, 0.75 * width))
            cy = float(np.clip(blobs[0][1] + d * math.sin(a), 0.25 * height, 0.75 * height))
        floodable, blocks = 1.0, {}
        for _ in range(4):  # fixed-point sizing: area * floodable share = this blob's target
            area = min(share * target / max(floodable, 0.25), 0.4 * width * height)
            rx = math.sqrt(area / math.pi * aspect)
            ry = area / (math.pi * rx)
            floodable = _floodable_share(seed, cx, cy, rx, ry, blocks)
        blobs.append((cx, cy, rx, ry, new_salt(rng)))
    return Flood(tuple(blobs), vary(rng, (118, 96, 62), 10))


def flood_depth(fl: Flood, cols: np.ndarray, rows: np.ndarray) -> np.ndarray | None:
    """Relative depth (> 0 inside the flood, growing inwards) at rows x cols; None if dry."""
    depth = None
    xs, ys = (cols + 0.5)[None, :], (rows + 0.5)[:, None]
    window = (cols[0], rows[0], cols[-1] + 1, rows[-1] + 1)
    for cx, cy, rx, ry, salt in fl.blobs:
        if not overlaps((cx - 1.5 * rx, cy - 1.5 * ry, cx + 1.5 * rx, cy + 1.5 * ry), window):
            continue
        q = np.sqrt(((xs - cx) / rx) ** 2 + ((ys - cy) / ry) ** 2).astype(np.float32)
        r = min(rx, ry)
        edge = 1 + 0.28 * value_noise(salt, max(8.0, r / 2), cols, rows)
        edge += 0.1 * value_noise(salt ^ 1, max(4.0, r / 6), cols, rows)
        d = edge - q
        depth = d if depth is None else np.maximum(depth, d)
    return depth
