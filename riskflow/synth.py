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

from riskflow.classes import NODATA_LABEL, ClassSpec, colormap
from riskflow.geotiff import gtiff_options
from riskflow.seeding import derive_seed, numpy_rng

INF = math.inf

SYNTH_CLASSES: list[ClassSpec] = [
    ClassSpec("road", (0x80, 0x40, 0x80), 1.0),
    ClassSpec("sidewalk", (0xF4, 0x23, 0xE8), 1.0),
    ClassSpec("building", (0xC0, 0x00, 0x00), 3.0),
    ClassSpec("tree", (0x00, 0xA0, 0x00), 2.0),
    ClassSpec("grass", (0xA0, 0xE0, 0x60), 1.5),
    ClassSpec("car", (0x40, 0x40, 0xC0), INF),
    ClassSpec("person", (0xFF, 0xD0, 0x00), INF),
    ClassSpec("fence", (0xBE, 0x99, 0x99), INF),
    ClassSpec("pole", (0x99, 0x99, 0x99), INF),
    ClassSpec("water", (0x20, 0x60, 0xFF), INF),
    ClassSpec("rubble", (0xA0, 0x5A, 0x2C), 2.5),
    ClassSpec("bare_ground", (0xE0, 0xC8, 0x90), 1.5),
]
(ROAD, SIDEWALK, BUILDING, TREE, GRASS, CAR, PERSON, FENCE, POLE, WATER, RUBBLE, BARE) = range(12)
_FLOOD_APPEARANCE = 12  # texture row used for flood water (labelled WATER)
_FLOODABLE = np.zeros(256, bool)  # labels a flood covers (buildings, trees, cars, ... stick out)
_FLOODABLE[[ROAD, SIDEWALK, GRASS, RUBBLE, BARE]] = True

_SPACING = 210  # nominal street spacing (px)
_JITTER = 30  # street position jitter (px)
_MARGIN = 64  # farthest any object's pixels or shadow reach outside its block or street (px)
_SUN = (0.55, 0.835)  # unit direction shadows are cast in (x right, y down): sun in the north-west
_SHADOW_PX_PER_M = 1.4  # shadow length per metre of height at 0.5 m pixels (sun elevation ~55 deg)
_SHADOW_TINT = np.array([0.56, 0.53, 0.44], np.float32)  # darkening of a full shadow per channel (bluish)

# Texture amplitudes per appearance (the 12 labels, then flood): multipliers of the
# low (160 px), mid (24 px) and fine (4 px) value-noise octaves and of pixel noise.
_TEX = np.array(
    [  # low   mid   fine  pixel
        [0.07, 0.04, 0.03, 0.05],  # road
        [0.05, 0.03, 0.04, 0.05],  # sidewalk
        [0.03, 0.02, 0.02, 0.03],  # building
        [0.08, 0.10, 0.24, 0.07],  # tree
        [0.12, 0.10, 0.07, 0.07],  # grass
        [0.00, 0.00, 0.02, 0.03],  # car
        [0.00, 0.00, 0.03, 0.05],  # person
        [0.04, 0.02, 0.04, 0.05],  # fence
        [0.02, 0.00, 0.03, 0.04],  # pole
        [0.05, 0.06, 0.02, 0.02],  # water
        [0.08, 0.14, 0.26, 0.16],  # rubble
        [0.10, 0.10, 0.09, 0.07],  # bare ground
        [0.06, 0.12, 0.05, 0.03],  # flood
    ],
    np.float32,
)
# Hue shift per appearance, times a 64 px value noise (dry vs lush grass, muddy vs clear water ...).
_TINT = np.array(
    [[2, 2, 3], [3, 3, 1], [3, 2, 0], [8, 6, -3], [14, 8, -6], [0, 0, 0], [0, 0, 0],
     [3, 2, 0], [0, 0, 0], [-3, 4, 5], [6, 4, 0], [8, 5, 0], [10, 6, -4]],
    np.float32,
)  # fmt: skip

_ASPHALT = (88, 88, 92)
_CONCRETE = (176, 172, 162)
_GRASS_C = (96, 134, 62)
_TREE_C = (52, 88, 42)
_BARE_C = (164, 140, 106)
_RUBBLE_C = (132, 122, 110)
_POND_C = (40, 74, 84)
_POOL_C = (72, 172, 198)
_PAINT = (214, 214, 204)
_ROOFS_PITCHED = [(165, 82, 58), (140, 70, 50), (110, 78, 62), (78, 78, 84), (96, 104, 114), (150, 150, 146)]
_ROOFS_FLAT = [(186, 182, 175), (160, 158, 152), (206, 206, 201), (120, 120, 118), (94, 95, 97), (170, 160, 140)]
_CARS = [(236, 236, 236), (30, 30, 33), (170, 172, 176), (110, 112, 116), (165, 32, 30), (32, 62, 140),
         (205, 205, 210), (60, 72, 60), (205, 160, 40)]  # fmt: skip
_CLOTHES = [(200, 40, 40), (40, 60, 160), (230, 230, 225), (30, 30, 30), (220, 180, 40), (60, 130, 70)]


# --- noise: pure functions of (salt, global pixel) ------------------------------------------

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)
_M4 = np.uint64(0xD1B54A32D192ED03)


def _hash(cols: np.ndarray, rows: np.ndarray, salt: int) -> np.ndarray:
    """A 64-bit hash per (row, col), broadcast from cols (1, n) and rows (m, 1) (splitmix64 finaliser)."""
    z = (cols.astype(np.uint64) * _M1) ^ (rows.astype(np.uint64) * _M4 + np.uint64(salt))
    z ^= z >> np.uint64(30)
    z *= _M2
    z ^= z >> np.uint64(27)
    z *= _M3
    z ^= z >> np.uint64(31)
    return z


def _bits_to_unit(z: np.ndarray, shift: int) -> np.ndarray:
    """16 bits of z at `shift` as float32 in [-1, 1]."""
    return ((z >> np.uint64(shift)) & np.uint64(0xFFFF)).astype(np.float32) * np.float32(2 / 65535) - 1


def _value_noise(salt: int, spacing: float, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Smooth value noise in [-1, 1] on a lattice of `spacing` px, at global pixels rows x cols (1-D int)."""
    gx = (cols + 0.5) / spacing
    gy = (rows + 0.5) / spacing
    ix = np.floor(gx).astype(np.int64)
    iy = np.floor(gy).astype(np.int64)
    tx = (gx - ix).astype(np.float32)
    ty = (gy - iy).astype(np.float32)[:, None]
    tx = tx * tx * (3 - 2 * tx)
    ty = ty * ty * (3 - 2 * ty)
    lx = np.arange(ix[0], ix[-1] + 2)
    ly = np.arange(iy[0], iy[-1] + 2)
    lattice = _bits_to_unit(_hash(lx[None, :], ly[:, None], salt), 40)
    a = lattice[:, ix - lx[0]]
    vx = a + (lattice[:, ix + 1 - lx[0]] - a) * tx
    top = vx[iy - ly[0]]
    return top + (vx[iy + 1 - ly[0]] - top) * ty


# --- the canvas a window is drawn on --------------------------------------------------------


class _Canvas:
    """One window being drawn: labels, base colours (row, col, rgb) and shadow strength."""

    def __init__(self, col0: int, row0: int, width: int, height: int):
        self.col0, self.row0, self.width, self.height = col0, row0, width, height
        self.label = np.full((height, width), NODATA_LABEL, np.uint8)
        self.rgb = np.zeros((height, width, 3), np.float32)
        self.shadow = np.zeros((height, width), np.float32)

    def view(self, x0: float, y0: float, x1: float, y1: float):
        """Slices of the pixels of box [x0, x1) x [y0, y1) in this window, with their global
        centres xs (1, n) and ys (m, 1) and global indices; None if the box misses the window."""
        c0 = max(math.floor(x0), self.col0)
        c1 = min(math.ceil(x1), self.col0 + self.width)
        r0 = max(math.floor(y0), self.row0)
        r1 = min(math.ceil(y1), self.row0 + self.height)
        if c0 >= c1 or r0 >= r1:
            return None
        cols = np.arange(c0, c1)
        rows = np.arange(r0, r1)
        sl = (slice(r0 - self.row0, r1 - self.row0), slice(c0 - self.col0, c1 - self.col0))
        return sl, (cols + 0.5)[None, :], (rows + 0.5)[:, None], cols, rows

    def paint(self, sl, mask: np.ndarray, label: int, colour: np.ndarray) -> None:
        """Set label and base colour where mask; colour is (3,) or per pixel (m, n, 3)."""
        self.label[sl][mask] = label
        self.rgb[sl][mask] = colour if colour.ndim == 1 else colour[mask]

    def cast(self, sl, mask: np.ndarray, strength: float) -> None:
        sh = self.shadow[sl]
        sh[mask] = np.maximum(sh[mask], strength)


def _sweep_shadow(c: _Canvas, box: tuple[float, float, float, float], height: float, strength: float) -> None:
    """Shadow of a prism of `height` m over box: the box swept along the sun direction, minus the box."""
    x0, y0, x1, y1 = box
    length = height * _SHADOW_PX_PER_M
    dx, dy = _SUN[0] * length, _SUN[1] * length
    v = c.view(x0, y0, x1 + dx, y1 + dy)
    if v is None:
        return
    sl, xs, ys, _, _ = v
    tmin = np.maximum(np.maximum((xs - x1) / dx, (ys - y1) / dy), 0.0)
    tmax = np.minimum(np.minimum((xs - x0) / dx, (ys - y0) / dy), 1.0)
    foot = (xs >= x0) & (xs < x1) & (ys >= y0) & (ys < y1)
    c.cast(sl, (tmin <= tmax) & ~foot, strength)


def _shadow_reach(height: float) -> float:
    return height * _SHADOW_PX_PER_M + 1


# --- primitives -----------------------------------------------------------------------------


def _rgb(colour) -> np.ndarray:
    return np.asarray(colour, np.float32)


@dataclass(frozen=True)
class _Rect:
    """An axis-aligned box of one label and colour; casts a shadow if height > 0 (fences, poles)."""

    x0: int
    y0: int
    x1: int
    y1: int
    label: int
    colour: tuple
    height: float = 0.0

    @property
    def bbox(self):
        r = _shadow_reach(self.height) if self.height else 0
        return (self.x0, self.y0, self.x1 + r, self.y1 + r)

    def draw(self, c: _Canvas) -> None:
        v = c.view(self.x0, self.y0, self.x1, self.y1)
        if v is not None:
            c.label[v[0]] = self.label
            c.rgb[v[0]] = _rgb(self.colour)

    def shade(self, c: _Canvas) -> None:
        if self.height:
            _sweep_shadow(c, (self.x0, self.y0, self.x1, self.y1), self.height, 0.8)


@dataclass(frozen=True)
class _Blob:
    """An ellipse with a noisy edge (ponds, rubble heaps, patches); `deepen` darkens its centre."""

    cx: float
    cy: float
    rx: float
    ry: float
    label: int
    colour: tuple
    jag: float
    salt: int
    deepen: float = 0.0

    @property
    def bbox(self):
        k = 1 + self.jag
        return (self.cx - k * self.rx, self.cy - k * self.ry, self.cx + k * self.rx, self.cy + k * self.ry)

    def draw(self, c: _Canvas) -> None:
        v = c.view(*self.bbox)
        if v is None:
            return
        sl, xs, ys, cols, rows = v
        q = np.sqrt(((xs - self.cx) / self.rx) ** 2 + ((ys - self.cy) / self.ry) ** 2)
        spacing = max(4.0, min(self.rx, self.ry) / 2)
        edge = 1 + self.jag * _value_noise(self.salt, spacing, cols, rows)
        mask = q < edge
        colour = _rgb(self.colour)
        if self.deepen:
            depth = np.clip(1 - q / edge, 0, 1).astype(np.float32)
            colour = colour * (1 - self.deepen * depth)[..., None]
        c.paint(sl, mask, self.label, colour)


@dataclass(frozen=True)
class _Car:
    """A car seen from above: body, windscreen and rear window; `front` is '+x', '-x', '+y' or '-y'."""

    x0: int
    y0: int
    x1: int
    y1: int
    colour: tuple
    front: str

    @property
    def bbox(self):
        r = _shadow_reach(1.5)
        return (self.x0, self.y0, self.x1 + r, self.y1 + r)

    def draw(self, c: _Canvas) -> None:
        box = (self.x0, self.y0, self.x1, self.y1)
        _Rect(*box, CAR, self.colour).draw(c)
        axis, sign = self.front[1], self.front[0]
        lo, hi = (self.x0, self.x1) if axis == "x" else (self.y0, self.y1)
        glass = (45, 50, 60)
        # windscreen two pixels in from the front, rear window one pixel in from the back
        ws = (hi - 3, hi - 1) if sign == "+" else (lo + 1, lo + 3)
        rw = (lo + 1, lo + 2) if sign == "+" else (hi - 2, hi - 1)
        for a0, a1 in (ws, rw):
            if axis == "x":
                _Rect(a0, self.y0, a1, self.y1, CAR, glass).draw(c)
            else:
                _Rect(self.x0, a0, self.x1, a1, CAR, glass).draw(c)

    def shade(self, c: _Canvas) -> None:
        _sweep_shadow(c, (self.x0, self.y0, self.x1, self.y1), 1.5, 0.8)


@dataclass(frozen=True)
class _Person:
    """A person: a disc of ~1.3 px radius."""

    cx: float
    cy: float
    colour: tuple

    @property
    def bbox(self):
        r = _shadow_reach(1.7)
        return (self.cx - 1.5, self.cy - 1.5, self.cx + 1.5 + r, self.cy + 1.5 + r)

    def draw(self, c: _Canvas) -> None:
        v = c.view(self.cx - 1.5, self.cy - 1.5, self.cx + 1.5, self.cy + 1.5)
        if v is not None:
            sl, xs, ys, _, _ = v
            c.paint(sl, (xs - self.cx) ** 2 + (ys - self.cy) ** 2 < 1.3**2, PERSON, _rgb(self.colour))

    def shade(self, c: _Canvas) -> None:
        _sweep_shadow(c, (self.cx - 0.6, self.cy - 0.6, self.cx + 0.6, self.cy + 0.6), 1.7, 0.7)


@dataclass(frozen=True)
class _Tree:
    """A round canopy with a noisy edge, lit from the north-west; its shadow is the canopy shifted."""

    cx: float
    cy: float
    r: float
    height: float
    colour: tuple
    salt: int

    @property
    def bbox(self):
        k = 1.2 * self.r
        s = _shadow_reach(self.height)
        return (self.cx - k, self.cy - k, self.cx + k + s, self.cy + k + s)

    def _disc(self, c: _Canvas, cx: float, cy: float):
        k = 1.2 * self.r
        v = c.view(cx - k, cy - k, cx + k, cy + k)
        if v is None:
            return None
        sl, xs, ys, cols, rows = v
        d = np.sqrt((xs - cx) ** 2 + (ys - cy) ** 2) / self.r
        # the same edge noise for the canopy and its shifted shadow
        edge = 1 + 0.18 * _value_noise(self.salt, 3.0, cols - round(cx - self.cx), rows - round(cy - self.cy))
        return sl, xs, ys, d < edge

    def draw(self, c: _Canvas) -> None:
        got = self._disc(c, self.cx, self.cy)
        if got is None:
            return
        sl, xs, ys, mask = got
        lit = np.sqrt((xs - self.cx + 0.35 * self.r) ** 2 + (ys - self.cy + 0.35 * self.r) ** 2) / self.r
        shade = np.clip(1.2 - 0.45 * lit, 0.55, 1.2).astype(np.float32)
        c.paint(sl, mask, TREE, _rgb(self.colour) * shade[..., None])
        c.shadow[sl][mask] = 0

    def shade(self, c: _Canvas) -> None:
        length = self.height * _SHADOW_PX_PER_M
        got = self._disc(c, self.cx + _SUN[0] * length, self.cy + _SUN[1] * length)
        if got is not None:
            c.cast(got[0], got[3], 0.85)


@dataclass(frozen=True)
class _Building:
    """A building footprint; a pitched roof (two faces, ridge on the long axis) or a flat one
    with a parapet, a slight gradient and rooftop units."""

    x0: int
    y0: int
    x1: int
    y1: int
    height: float
    colour: tuple
    pitched: bool
    units: tuple = ()

    @property
    def bbox(self):
        r = _shadow_reach(self.height)
        return (self.x0, self.y0, self.x1 + r, self.y1 + r)

    def draw(self, c: _Canvas) -> None:
        v = c.view(self.x0, self.y0, self.x1, self.y1)
        if v is None:
            return
        sl, xs, ys, _, _ = v
        base = _rgb(self.colour)
        w, h = self.x1 - self.x0, self.y1 - self.y0
        if self.pitched:
            # faces towards the sun (north or west) are lit, the others shaded; ridge line brighter
            xx, yy = np.broadcast_arrays(xs, ys)
            u = yy - (self.y0 + self.y1) / 2 if w >= h else xx - (self.x0 + self.x1) / 2
            factor = np.where(np.abs(u) < 0.6, 1.25, np.where(u < 0, 1.12, 0.8))
            eave = (xs < self.x0 + 1) | (xs > self.x1 - 1) | (ys < self.y0 + 1) | (ys > self.y1 - 1)
            factor = np.where(eave, factor * 0.88, factor)
        else:
            g = 1 + 0.06 * ((xs - self.x0) / w - (ys - self.y0) / h)
            parapet = (xs < self.x0 + 1) | (xs > self.x1 - 1) | (ys < self.y0 + 1) | (ys > self.y1 - 1)
            factor = np.where(parapet, 0.78, g)
        colour = base * factor.astype(np.float32)[..., None]
        c.label[sl] = BUILDING
        c.rgb[sl] = colour
        c.shadow[sl] = 0
        for ux0, uy0, ux1, uy1 in self.units:
            _Rect(ux0, uy0, ux1, uy1, BUILDING, tuple(base * 1.3)).draw(c)
            _Rect(ux0 + 1, uy1, ux1 + 1, uy1 + 1, BUILDING, tuple(base * 0.6)).draw(c)
            _Rect(ux1, uy0 + 1, ux1 + 1, uy1 + 1, BUILDING, tuple(base * 0.6)).draw(c)

    def shade(self, c: _Canvas) -> None:
        _sweep_shadow(c, (self.x0, self.y0, self.x1, self.y1), self.height, 1.0)


# --- the procedural city --------------------------------------------------------------------


def _vary(rng: np.random.Generator, colour, amount: float) -> tuple:
    """A colour with a common brightness change and a small per-channel one."""
    k = 1 + rng.uniform(-amount, amount) / 100
    return tuple(float(np.clip(v * k + rng.uniform(-4, 4), 0, 255)) for v in colour)


def _pick(rng: np.random.Generator, options: list) -> tuple:
    return options[rng.integers(len(options))]


def _salt(rng: np.random.Generator) -> int:
    return int(rng.integers(1 << 62))


@dataclass(frozen=True)
class _Street:
    """One street line (vertical at x or horizontal at y): the road [lo, hi) and walks either side."""

    lo: int
    hi: int
    walk: int
    canal: bool
    colour: tuple
    walk_colour: tuple
    marking: bool
    paint: tuple

    @property
    def outer_lo(self) -> int:
        return self.lo - self.walk

    @property
    def outer_hi(self) -> int:
        return self.hi + self.walk


def _street(seed: int, axis: str, k: int) -> _Street:
    """Street number k of an axis ('x': vertical streets, 'y': horizontal ones; some of these are canals)."""
    rng = numpy_rng(seed, "synth", "street", axis, k)
    centre = k * _SPACING + int(rng.integers(-_JITTER, _JITTER + 1))
    if axis == "y" and rng.random() < 0.1:
        width = int(rng.integers(18, 36))
        lo = centre - width // 2
        return _Street(lo, lo + width, int(rng.integers(4, 9)), True, _vary(rng, (45, 82, 92), 10),
                       _vary(rng, _GRASS_C, 10), False, ())  # fmt: skip
    width = int(rng.choice([12, 14, 16, 18, 20, 22, 24, 26, 30], p=[.08, .14, .16, .16, .14, .12, .09, .06, .05]))
    lo = centre - width // 2
    paint = _PAINT if rng.random() < 0.7 else (212, 180, 60)
    g = rng.uniform(-16, 16)
    return _Street(lo, lo + width, int(rng.integers(3, 7)), False, _vary(rng, (88 + g, 88 + g, 92 + g), 4),
                   _vary(rng, _CONCRETE, 8), width >= 18, paint)  # fmt: skip


@dataclass
class _Layers:
    """Primitives in painting order: ground first, then shadows of every caster, then tall things."""

    ground: list
    tall: list


def _overlaps(a, b, pad: float = 0) -> bool:
    return a[0] < b[2] + pad and b[0] < a[2] + pad and a[1] < b[3] + pad and b[1] < a[3] + pad


def _tree(rng, cx, cy, r, colour=_TREE_C) -> _Tree:
    return _Tree(float(cx), float(cy), float(r), float(rng.uniform(5, 14)), _vary(rng, colour, 14), _salt(rng))


def _scatter_trees(rng, box, n, avoid, out, rmin=4, rmax=9, centre=None, spread=None) -> None:
    """Up to n trees inside box, not over any box in avoid (each tried 3 times)."""
    bx0, by0, bx1, by1 = box
    for _ in range(n):
        for _try in range(3):
            r = rng.uniform(rmin, rmax)
            if bx1 - bx0 <= 2 * r or by1 - by0 <= 2 * r:
                break
            if centre is None:
                cx, cy = rng.uniform(bx0 + r, bx1 - r), rng.uniform(by0 + r, by1 - r)
            else:
                cx = float(np.clip(rng.normal(centre[0], spread), bx0 + r, bx1 - r))
                cy = float(np.clip(rng.normal(centre[1], spread), by0 + r, by1 - r))
            disc = (cx - r, cy - r, cx + r, cy + r)
            if not any(_overlaps(disc, a, 1) for a in avoid):
                out.append(_tree(rng, cx, cy, r))
                avoid.append(disc)
                break


def _rubble(rng, box) -> _Blob:
    x0, y0, x1, y1 = box
    return _Blob((x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2 + 2, (y1 - y0) / 2 + 2, RUBBLE,
                 _vary(rng, _RUBBLE_C, 12), 0.25, _salt(rng))  # fmt: skip


def _residential(rng, box, L: _Layers, trees: list) -> None:
    """Houses with pitched roofs in rows along the block edges, yards, driveways, pools, yard trees."""
    bx0, by0, bx1, by1 = box
    bw, bh = bx1 - bx0, by1 - by0
    L.ground.append(_Rect(*box, GRASS, _vary(rng, _GRASS_C, 12)))
    houses: list[tuple[tuple, str]] = []  # (box, side facing the street)
    dmax = min(30, bh // 2 - 6)
    if dmax >= 14 and bw >= 30:
        for side in ("top", "bottom"):
            x = bx0 + int(rng.integers(2, 10))
            while True:
                w, d = int(rng.integers(18, 38)), int(rng.integers(14, dmax + 1))
                sb = int(rng.integers(3, max(4, min(15, bh // 2 - 3 - d))))
                if x + w > bx1 - 3:
                    break
                y0 = by0 + sb if side == "top" else by1 - sb - d
                houses.append(((x, y0, x + w, y0 + d), side))
                x += w + int(rng.integers(4, 14))
        top = max((b[3] for b, s in houses if s == "top"), default=by0)
        bottom = min((b[1] for b, s in houses if s == "bottom"), default=by1)
        dmax_x = min(28, bw // 2 - 6)
        if dmax_x >= 14:
            for side in ("left", "right"):
                y = top + int(rng.integers(4, 10))
                while True:
                    w, d = int(rng.integers(18, 36)), int(rng.integers(14, dmax_x + 1))
                    sb = int(rng.integers(3, max(4, min(15, bw // 2 - 3 - d))))
                    if y + w > bottom - 4:
                        break
                    x0 = bx0 + sb if side == "left" else bx1 - sb - d
                    houses.append(((x0, y, x0 + d, y + w), side))
                    y += w + int(rng.integers(4, 14))
    avoid = [b for b, _ in houses]
    for (hx0, hy0, hx1, hy1), side in houses:
        if rng.random() < 0.07:  # collapsed
            L.ground.append(_rubble(rng, (hx0, hy0, hx1, hy1)))
        else:
            roof = _vary(rng, _pick(rng, _ROOFS_PITCHED), 10)
            L.tall.append(_Building(hx0, hy0, hx1, hy1, float(rng.uniform(4, 9)), roof, rng.random() < 0.85))
        if rng.random() < 0.5:  # driveway to the street, sometimes with a car
            concrete = _vary(rng, _CONCRETE, 10)
            if side in ("top", "bottom"):
                off = int(rng.integers(1, max(2, hx1 - hx0 - 7)))
                a0, a1 = (by0, hy0) if side == "top" else (hy1, by1)
                L.ground.append(_Rect(hx0 + off, a0, hx0 + off + 6, a1, SIDEWALK, concrete))
                if a1 - a0 >= 11 and rng.random() < 0.5:
                    L.ground.append(_Car(hx0 + off + 1, a0 + 1, hx0 + off + 5, a0 + 10, _pick(rng, _CARS),
                                         "+y" if side == "bottom" else "-y"))  # fmt: skip
            else:
                off = int(rng.integers(1, max(2, hy1 - hy0 - 7)))
                a0, a1 = (bx0, hx0) if side == "left" else (hx1, bx1)
                L.ground.append(_Rect(a0, hy0 + off, a1, hy0 + off + 6, SIDEWALK, concrete))
                if a1 - a0 >= 11 and rng.random() < 0.5:
                    L.ground.append(_Car(a0 + 1, hy0 + off + 1, a0 + 10, hy0 + off + 5, _pick(rng, _CARS),
                                         "+x" if side == "right" else "-x"))  # fmt: skip
        if rng.random() < 0.22:  # a pool in the back yard, with a paved rim
            pw, ph = int(rng.integers(8, 15)), int(rng.integers(6, 11))
            gap = int(rng.integers(3, 7))
            if side == "top":
                px, py = hx0 + int(rng.integers(0, max(1, hx1 - hx0 - pw))), hy1 + gap
            elif side == "bottom":
                px, py = hx0 + int(rng.integers(0, max(1, hx1 - hx0 - pw))), hy0 - gap - ph
            elif side == "left":
                px, py = hx1 + gap, hy0 + int(rng.integers(0, max(1, hy1 - hy0 - ph)))
            else:
                px, py = hx0 - gap - pw, hy0 + int(rng.integers(0, max(1, hy1 - hy0 - ph)))
            rim = (px - 1, py - 1, px + pw + 1, py + ph + 1)
            inside = rim[0] > bx0 and rim[1] > by0 and rim[2] < bx1 and rim[3] < by1
            if inside and not any(_overlaps(rim, a, 1) for a in avoid):
                L.ground.append(_Rect(*rim, SIDEWALK, _vary(rng, (200, 196, 186), 6)))
                L.ground.append(_Rect(px, py, px + pw, py + ph, WATER, _vary(rng, _POOL_C, 8)))
                avoid.append(rim)
    _scatter_trees(rng, box, int(rng.integers(3, 12)), avoid, trees)


def _downtown(rng, box, L: _Layers, trees: list) -> None:
    """A paved block split into parcels, each with a tall flat-roofed building."""
    bx0, by0, bx1, by1 = box
    L.ground.append(_Rect(*box, SIDEWALK, _vary(rng, _CONCRETE, 10)))
    parcels = [box]
    target = int(rng.integers(1, 7))
    while len(parcels) < target:
        k = max(range(len(parcels)), key=lambda t: (parcels[t][2] - parcels[t][0]) * (parcels[t][3] - parcels[t][1]))
        x0, y0, x1, y1 = parcels[k]
        if max(x1 - x0, y1 - y0) < 60:
            break
        parcels.pop(k)
        if x1 - x0 >= y1 - y0:
            s = int(x0 + (x1 - x0) * rng.uniform(0.35, 0.65))
            parcels += [(x0, y0, s, y1), (s, y0, x1, y1)]
        else:
            s = int(y0 + (y1 - y0) * rng.uniform(0.35, 0.65))
            parcels += [(x0, y0, x1, s), (x0, s, x1, y1)]
    avoid = []
    for x0, y0, x1, y1 in parcels:
        m = int(rng.integers(3, 11))
        b = (x0 + m, y0 + m, x1 - m, y1 - m)
        if b[2] - b[0] < 14 or b[3] - b[1] < 14:
            continue
        avoid.append(b)
        if rng.random() < 0.06:
            L.ground.append(_rubble(rng, b))
            continue
        units = []
        for _ in range(int(rng.integers(0, 6))):
            uw, uh = int(rng.integers(3, 7)), int(rng.integers(3, 7))
            if b[2] - b[0] > uw + 6 and b[3] - b[1] > uh + 6:
                ux, uy = int(rng.integers(b[0] + 2, b[2] - uw - 3)), int(rng.integers(b[1] + 2, b[3] - uh - 3))
                units.append((ux, uy, ux + uw, uy + uh))
        roof = _vary(rng, _pick(rng, _ROOFS_FLAT), 8)
        L.tall.append(_Building(*b, float(rng.uniform(10, 30)), roof, False, tuple(units)))
    _scatter_trees(rng, box, int(rng.integers(0, 7)), avoid, trees, 3, 6)


def _fence(rng, box, gates, out) -> None:
    """A 2 px fence just inside box with gaps at the gates (positions along the perimeter sides)."""
    x0, y0, x1, y1 = box
    colour = _vary(rng, (88, 82, 76) if rng.random() < 0.6 else (128, 98, 70), 10)
    sides = {"top": (x0, x1), "bottom": (x0, x1), "left": (y0 + 2, y1 - 2), "right": (y0 + 2, y1 - 2)}
    for side, (a0, a1) in sides.items():
        cuts = sorted(g for s, g in gates if s == side)
        pieces, start = [], a0
        for g in cuts:
            pieces.append((start, g - 4))
            start = g + 4
        pieces.append((start, a1))
        for p0, p1 in pieces:
            if p1 - p0 < 2:
                continue
            if side == "top":
                out.append(_Rect(p0, y0, p1, y0 + 2, FENCE, colour, 1.5))
            elif side == "bottom":
                out.append(_Rect(p0, y1 - 2, p1, y1, FENCE, colour, 1.5))
            elif side == "left":
                out.append(_Rect(x0, p0, x0 + 2, p1, FENCE, colour, 1.5))
            else:
                out.append(_Rect(x1 - 2, p0, x1, p1, FENCE, colour, 1.5))


def _park(rng, box, L: _Layers, trees: list) -> None:
    """Grass with a pond, footpaths, clusters of trees, sometimes a fence with gates, a few people."""
    bx0, by0, bx1, by1 = box
    bw, bh = bx1 - bx0, by1 - by0
    L.ground.append(_Rect(*box, GRASS, _vary(rng, _GRASS_C, 14)))
    avoid: list = []
    pond = None
    if rng.random() < 0.75:
        rx, ry = bw * rng.uniform(0.14, 0.3), bh * rng.uniform(0.14, 0.3)
        cx, cy = bx0 + bw * rng.uniform(0.38, 0.62), by0 + bh * rng.uniform(0.38, 0.62)
        pond = (cx - 1.15 * rx, cy - 1.15 * ry, cx + 1.15 * rx, cy + 1.15 * ry)
        if rng.random() < 0.5:  # a sandy shore
            L.ground.append(_Blob(cx, cy, rx + 4, ry + 4, BARE, _vary(rng, (176, 158, 120), 8), 0.12, _salt(rng)))
        L.ground.append(_Blob(cx, cy, rx, ry, WATER, _vary(rng, _POND_C, 12), 0.12, _salt(rng), 0.3))
        avoid.append(pond)
    gates = []
    path_colour = _vary(rng, (188, 174, 148), 8)
    for axis in ("x", "y"):
        if rng.random() < 0.6:
            w = int(rng.integers(3, 6))
            lo, hi = (by0, by1) if axis == "x" else (bx0, bx1)
            # the pond's extent across the path (rows for a path along x)
            lo_p, hi_p = ((pond[1], pond[3]) if axis == "x" else (pond[0], pond[2])) if pond else (0.0, 0.0)
            for _ in range(4):  # a path position that misses the pond
                p = int(rng.integers(lo + 10, max(lo + 11, hi - 10 - w)))
                if pond is None or not (lo_p - 3 < p + w and p < hi_p + 3):
                    break
            else:
                continue
            if axis == "x":  # runs along x at row p
                b = (bx0, p, bx1, p + w)
                gates += [("left", p + w // 2), ("right", p + w // 2)]
            else:
                b = (p, by0, p + w, by1)
                gates += [("top", p + w // 2), ("bottom", p + w // 2)]
            L.ground.append(_Rect(*b, SIDEWALK, path_colour))
            for _ in range(int(rng.poisson(0.8))):
                if axis == "x":
                    L.ground.append(_Person(rng.uniform(bx0 + 4, bx1 - 4), p + w / 2, _pick(rng, _CLOTHES)))
                else:
                    L.ground.append(_Person(p + w / 2, rng.uniform(by0 + 4, by1 - 4), _pick(rng, _CLOTHES)))
    for _ in range(int(rng.integers(2, 6))):
        centre = (rng.uniform(bx0, bx1), rng.uniform(by0, by1))
        _scatter_trees(rng, box, int(rng.integers(3, 10)), avoid, trees, 4, 10, centre, 14)
    if rng.random() < 0.45:
        side = ("top", "bottom", "left", "right")[rng.integers(4)]
        lo, hi = (bx0, bx1) if side in ("top", "bottom") else (by0, by1)
        gates.append((side, int(rng.integers(lo + 10, hi - 10))))
        _fence(rng, (bx0 + 1, by0 + 1, bx1 - 1, by1 - 1), gates, L.ground)


def _parking(rng, box, L: _Layers, trees: list) -> None:
    """An asphalt lot with painted stalls in back-to-back rows, mostly full of cars."""
    bx0, by0, bx1, by1 = box
    L.ground.append(_Rect(*box, ROAD, _vary(rng, _ASPHALT, 10)))
    paint = _vary(rng, _PAINT, 5)
    fill = rng.uniform(0.4, 0.9)
    y = by0 + 6
    while y + 20 <= by1 - 6:
        for row, front in ((y, "-y"), (y + 10, "+y")):
            x = bx0 + 6
            while x + 6 <= bx1 - 6:
                L.ground.append(_Rect(x, row, x + 1, row + 10, ROAD, paint))
                if rng.random() < fill:
                    L.ground.append(_Car(x + 1, row + 1, x + 5, row + 10, _pick(rng, _CARS), front))
                x += 6
            L.ground.append(_Rect(x, row, x + 1, row + 10, ROAD, paint))
        y += 32
    avoid = [(bx0 + 3, by0 + 3, bx1 - 3, by1 - 3)]
    _scatter_trees(rng, (bx0 - 2, by0 - 2, bx1 + 2, by1 + 2), int(rng.integers(0, 8)), avoid, trees, 3, 5)


def _open_ground(rng, box, L: _Layers, trees: list) -> None:
    """Bare ground with rubble heaps, ruins, grass patches, a few trees and sometimes a fence."""
    bx0, by0, bx1, by1 = box
    bw, bh = bx1 - bx0, by1 - by0
    L.ground.append(_Rect(*box, BARE, _vary(rng, _BARE_C, 14)))
    avoid = []
    for _ in range(int(rng.integers(0, 4))):
        cx, cy = rng.uniform(bx0, bx1), rng.uniform(by0, by1)
        rx, ry = rng.uniform(0.1, 0.3) * bw, rng.uniform(0.1, 0.3) * bh
        L.ground.append(_Blob(cx, cy, rx, ry, GRASS, _vary(rng, _GRASS_C, 15), 0.3, _salt(rng)))
    for _ in range(int(rng.integers(1, 5))):
        rx, ry = rng.uniform(0.06, 0.18) * bw, rng.uniform(0.06, 0.18) * bh
        cx, cy = rng.uniform(bx0 + rx, bx1 - rx), rng.uniform(by0 + ry, by1 - ry)
        L.ground.append(_Blob(cx, cy, rx, ry, RUBBLE, _vary(rng, _RUBBLE_C, 14), 0.3, _salt(rng)))
        avoid.append((cx - rx, cy - ry, cx + rx, cy + ry))
    if rng.random() < 0.5:  # a damaged low building
        w, d = int(rng.integers(16, 40)), int(rng.integers(14, 30))
        if bw > w + 16 and bh > d + 16:
            x, y = int(rng.integers(bx0 + 6, bx1 - w - 6)), int(rng.integers(by0 + 6, by1 - d - 6))
            L.ground.append(_rubble(rng, (x - 4, y - 4, x + w + 4, y + d + 4)))
            roof = _vary(rng, (150, 146, 140), 10)
            L.tall.append(_Building(x, y, x + w, y + d, float(rng.uniform(3, 6)), roof, False))
            avoid.append((x - 4, y - 4, x + w + 4, y + d + 4))
    _scatter_trees(rng, box, int(rng.integers(0, 6)), avoid, trees, 3, 8)
    if rng.random() < 0.3:
        gates = [("left", (by0 + by1) // 2), ("top", (bx0 + bx1) // 2)]
        _fence(rng, (bx0 + 1, by0 + 1, bx1 - 1, by1 - 1), gates, L.ground)


_BLOCK_KINDS = (_residential, _downtown, _park, _parking, _open_ground)
_BLOCK_P = (0.32, 0.2, 0.22, 0.07, 0.19)


def _block_kind(seed: int, rng: np.random.Generator, box) -> int:
    """Kind of the block at box: a slowly varying 'district' field favours a downtown core
    in some parts of a large scene and suburbs or open ground in others."""
    cx, cy = (box[0] + box[2]) // 2, (box[1] + box[3]) // 2
    district = float(_value_noise(derive_seed(seed, "synth", "district"), 1600, np.array([cx]), np.array([cy]))[0, 0])
    p = np.array(_BLOCK_P) * np.clip(1 + np.array([-0.6, 1.5, -0.3, 0.5, -0.6]) * district, 0.1, None)
    return int(rng.choice(len(_BLOCK_KINDS), p=p / p.sum()))


def _block(seed: int, i: int, j: int, box) -> tuple[_Layers, list]:
    """The contents of city block (i, j) occupying box: (ground and buildings, trees)."""
    rng = numpy_rng(seed, "synth", "block", i, j)
    layers, trees = _Layers([], []), []
    _BLOCK_KINDS[_block_kind(seed, rng, box)](rng, box, layers, trees)
    return layers, trees


def _segment(seed: int, axis: str, k: int, m: int, st: _Street, a0: int, a1: int) -> tuple[list, list]:
    """Street furniture on street k of `axis` between crossings m and m+1 (along-coordinates a0..a1):
    lane markings, parked and moving cars, poles and people on the walks, street trees."""
    rng = numpy_rng(seed, "synth", "segment", axis, k, m)
    ground, trees = [], []

    def box(p0, p1, q0, q1):  # along (p) and across (q) the street -> (x0, y0, x1, y1)
        return (q0, p0, q1, p1) if axis == "x" else (p0, q0, p1, q1)

    def point(p, q):
        return (q, p) if axis == "x" else (p, q)

    if a1 - a0 < 12:
        return ground, trees
    axis2 = "y" if axis == "x" else "x"  # cars face along the street
    width = st.hi - st.lo
    if st.marking:
        mid = (st.lo + st.hi) // 2
        for p in range(-(-a0 // 16) * 16, a1 - 8, 16):
            ground.append(_Rect(*box(p, p + 8, mid, mid + 1), ROAD, st.paint))
    inner_lo, inner_hi = st.lo, st.hi
    if width >= 20:  # parking along both kerbs
        inner_lo, inner_hi = st.lo + 5, st.hi - 5
        for q, front in ((st.lo + 1, "-"), (st.hi - 5, "+")):
            p = a0 + 2 + int(rng.integers(0, 6))
            while p + 10 < a1 - 2:
                if rng.random() < 0.35:
                    length = int(rng.integers(8, 11))
                    ground.append(_Car(*box(p, p + length, q, q + 4), _pick(rng, _CARS), front + axis2))
                p += 12
    quarter = (inner_hi - inner_lo) / 4
    lanes = [(int(inner_lo + quarter) - 2, "+"), (int(inner_lo + 3 * quarter) - 2, "-")]
    for q, sign in lanes:
        p = a0 + 4 + int(rng.integers(0, 30))
        while p + 10 < a1 - 4:
            if rng.random() < 0.18:
                length = int(rng.integers(8, 11))
                ground.append(_Car(*box(p, p + length, q, q + 4), _pick(rng, _CARS), sign + axis2))
            p += int(rng.integers(24, 48))
    side = int(rng.integers(2))
    q = st.lo - 2 if side == 0 else st.hi
    pole_colour = _vary(rng, (70, 70, 74), 15)
    for p in range(a0 + int(rng.integers(6, 20)), a1 - 4, int(rng.integers(36, 53))):
        ground.append(_Rect(*box(p, p + 2, q, q + 2), POLE, pole_colour, float(rng.uniform(7, 9))))
    for _ in range(int(rng.poisson(0.7))):
        s = rng.integers(2)
        qc = st.lo - st.walk / 2 if s == 0 else st.hi + st.walk / 2
        where = point(rng.uniform(a0 + 3, a1 - 3), qc + rng.uniform(-0.8, 0.8))
        ground.append(_Person(*where, _pick(rng, _CLOTHES)))
    if rng.random() < 0.35:
        s = rng.integers(2)
        qc = st.outer_lo + 1 if s == 0 else st.outer_hi - 1
        p = a0 + rng.uniform(6, 14)
        step = rng.uniform(16, 24)
        while p < a1 - 6:
            trees.append(_tree(rng, *point(p, qc), rng.uniform(4, 7)))
            p += step
    return ground, trees


def _crosswalks(seed: int, i: int, j: int, vx: _Street, hy: _Street) -> list:
    """Zebra stripes where the walks of crossing streets continue over the roads (sometimes)."""
    rng = numpy_rng(seed, "synth", "crossing", i, j)
    if hy.canal or rng.random() > 0.35:
        return []
    out, paint = [], _vary(rng, _PAINT, 4)
    for y0, y1 in ((hy.lo - max(hy.walk, 5), hy.lo), (hy.hi, hy.hi + max(hy.walk, 5))):
        out += [_Rect(x, y0, x + 2, y1, ROAD, paint) for x in range(vx.lo + 1, vx.hi - 2, 4)]
    for x0, x1 in ((vx.lo - max(vx.walk, 5), vx.lo), (vx.hi, vx.hi + max(vx.walk, 5))):
        out += [_Rect(x0, y, x1, y + 2, ROAD, paint) for y in range(hy.lo + 1, hy.hi - 2, 4)]
    return out


def _scene_layers(seed: int, x0: int, y0: int, x1: int, y1: int) -> _Layers:
    """Every primitive that can reach window [x0, x1) x [y0, y1), in painting order.

    The order is canonical (by kind, then grid index), so the overlap of any two primitives
    is painted the same way in every window that holds both.
    """
    reach = (x0 - _MARGIN, y0 - _MARGIN, x1 + _MARGIN, y1 + _MARGIN)
    ix = range((x0 - _MARGIN) // _SPACING - 2, (x1 + _MARGIN) // _SPACING + 3)
    iy = range((y0 - _MARGIN) // _SPACING - 2, (y1 + _MARGIN) // _SPACING + 3)
    xs = {i: _street(seed, "x", i) for i in ix}
    ys = {j: _street(seed, "y", j) for j in iy}
    ground, buildings, trees, furniture = [], [], [], []
    for i in ix[:-1]:
        for j in iy[:-1]:
            box = (xs[i].outer_hi, ys[j].outer_hi, xs[i + 1].outer_lo, ys[j + 1].outer_lo)
            if _overlaps(box, reach):
                layers, t = _block(seed, i, j, box)
                ground += layers.ground
                buildings += layers.tall
                trees += t
    span_x, span_y = (reach[0], reach[2]), (reach[1], reach[3])
    streets = [_Rect(span_x[0], s.outer_lo, span_x[1], s.outer_hi, GRASS if s.canal else SIDEWALK, s.walk_colour)
               for s in ys.values()]  # fmt: skip
    streets += [_Rect(s.outer_lo, span_y[0], s.outer_hi, span_y[1], SIDEWALK, s.walk_colour) for s in xs.values()]
    streets += [_Rect(span_x[0], s.lo, span_x[1], s.hi, WATER if s.canal else ROAD, s.colour) for s in ys.values()]
    for s in ys.values():  # bridges: the vertical streets' walks continue over canals
        if s.canal:
            streets += [_Rect(v.outer_lo, s.outer_lo, v.outer_hi, s.outer_hi, SIDEWALK, v.walk_colour)
                        for v in xs.values()]  # fmt: skip
    streets += [_Rect(s.lo, span_y[0], s.hi, span_y[1], ROAD, s.colour) for s in xs.values()]
    for i in ix[:-1]:
        for j in iy[:-1]:
            v, h = xs[i], ys[j]
            seg_v = (v.outer_lo, h.outer_hi, v.outer_hi, ys[j + 1].outer_lo)
            if _overlaps(seg_v, reach):
                g, t = _segment(seed, "x", i, j, v, h.outer_hi, ys[j + 1].outer_lo)
                furniture += g
                trees += t
            seg_h = (v.outer_hi, h.outer_lo, xs[i + 1].outer_lo, h.outer_hi)
            if not h.canal and _overlaps(seg_h, reach):
                g, t = _segment(seed, "y", j, i, h, v.outer_hi, xs[i + 1].outer_lo)
                furniture += g
                trees += t
            if _overlaps((v.outer_lo, h.outer_lo, v.outer_hi, h.outer_hi), reach):
                streets += _crosswalks(seed, i, j, v, h)
    window = (x0, y0, x1, y1)

    def keep(prims: list) -> list:
        return [p for p in prims if _overlaps(p.bbox, window)]

    return _Layers(keep(ground + streets + furniture), keep(buildings + trees))


# --- domain shift: a flood ------------------------------------------------------------------


@dataclass(frozen=True)
class _Flood:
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

    def streets(axis: str, lo: float, hi: float) -> tuple[range, list[_Street]]:
        ks = range(math.floor(lo / _SPACING) - 2, math.floor(hi / _SPACING) + 3)
        return ks, [_street(seed, axis, k) for k in ks]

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
            layers, trees = _block(seed, i, j, box)
            blocks[i, j] = layers.ground + layers.tall + trees
        c = _Canvas(math.floor(px[n]), math.floor(py[n]), 1, 1)
        here = (c.col0, c.row0, c.col0 + 1, c.row0 + 1)
        for p in blocks[i, j]:
            if _overlaps(p.bbox, here):
                p.draw(c)
        wet[n] = _FLOODABLE[c.label[0, 0]]
    return float(wet.mean())


def _flood(seed: int, height: int, width: int) -> _Flood:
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
        blobs.append((cx, cy, rx, ry, _salt(rng)))
    return _Flood(tuple(blobs), _vary(rng, (118, 96, 62), 10))


def _flood_depth(fl: _Flood, cols: np.ndarray, rows: np.ndarray) -> np.ndarray | None:
    """Relative depth (> 0 inside the flood, growing inwards) at rows x cols; None if dry."""
    depth = None
    xs, ys = (cols + 0.5)[None, :], (rows + 0.5)[:, None]
    window = (cols[0], rows[0], cols[-1] + 1, rows[-1] + 1)
    for cx, cy, rx, ry, salt in fl.blobs:
        if not _overlaps((cx - 1.5 * rx, cy - 1.5 * ry, cx + 1.5 * rx, cy + 1.5 * ry), window):
            continue
        q = np.sqrt(((xs - cx) / rx) ** 2 + ((ys - cy) / ry) ** 2).astype(np.float32)
        r = min(rx, ry)
        edge = 1 + 0.28 * _value_noise(salt, max(8.0, r / 2), cols, rows)
        edge += 0.1 * _value_noise(salt ^ 1, max(4.0, r / 6), cols, rows)
        d = edge - q
        depth = d if depth is None else np.maximum(depth, d)
    return depth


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
    return _render(seed, window, _flood(seed, *scene_shape) if shift else None)


def _render(seed: int, window: Window, flood: _Flood | None) -> SceneWindow:
    """Draw ground, shadows, then tall objects; flood the ground; add textures and sensor noise."""
    col0, row0 = int(window.col_off), int(window.row_off)
    w, h = int(window.width), int(window.height)
    c = _Canvas(col0, row0, w, h)
    layers = _scene_layers(seed, col0, row0, col0 + w, row0 + h)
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
        depth = _flood_depth(flood, cols, rows)
        mask = np.zeros((h, w), np.uint8)
        if depth is not None:
            wet = (depth > 0) & _FLOODABLE[c.label]
            mask[wet] = 1
            alpha = (0.55 + 0.45 * np.clip(depth[wet] / 0.15, 0, 1))[:, None]
            darker = (1 - 0.12 * np.clip(depth[wet] / 0.5, 0, 1))[:, None]
            c.rgb[wet] = alpha * darker * _rgb(flood.colour) + (1 - alpha) * c.rgb[wet]
            c.label[wet] = WATER
            appearance[wet] = _FLOOD_APPEARANCE

    def noise(name: str, spacing: float) -> np.ndarray:
        return _value_noise(derive_seed(seed, "synth", "noise", name), spacing, cols, rows)

    white = _hash(cols[None, :], rows[:, None], derive_seed(seed, "synth", "noise", "pixel"))
    tex = _TEX[appearance]
    factor = (1 + tex[..., 0] * noise("low", 160) + tex[..., 1] * noise("mid", 24) + tex[..., 2] * noise("fine", 4)
              + tex[..., 3] * (_bits_to_unit(white, 0) + _bits_to_unit(white, 16)) / 2)  # fmt: skip
    factor *= 1 + 0.04 * noise("light", 1024)  # uneven illumination across the mosaic
    rgb = c.rgb * factor[..., None] + _TINT[appearance] * noise("hue", 64)[..., None]
    rgb *= 1 - c.shadow[..., None] * _SHADOW_TINT
    for band, bits in enumerate((32, 48)):
        rgb[..., band] += 3 * _bits_to_unit(white, bits)
    blue = _hash(cols[None, :], rows[:, None], derive_seed(seed, "synth", "noise", "blue"))
    rgb[..., 2] += 3 * _bits_to_unit(blue, 0)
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
    tags = dict(generator="riskflow.synth", seed=str(seed), shift=str(bool(shift)).lower(), classes=_class_table(),
                class_names=",".join(k.name for k in SYNTH_CLASSES))  # fmt: skip
    flood = _flood(seed, height, width) if shift else None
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
                        part = _render(seed, win, flood)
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
