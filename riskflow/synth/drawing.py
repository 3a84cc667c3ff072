"""Drawing a synthetic scene: noise that is a pure function of (salt, global pixel), the canvas a window is
drawn on, and the primitives (rectangles, blobs, cars, people, trees, buildings) with their shadows."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from riskflow.classes import NODATA_LABEL
from riskflow.synth.style import BUILDING, CAR, PERSON, SHADOW_PX_PER_M, SUN, TREE

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)
_M4 = np.uint64(0xD1B54A32D192ED03)


def pixel_hash(cols: np.ndarray, rows: np.ndarray, salt: int) -> np.ndarray:
    """A 64-bit hash per (row, col), broadcast from cols (1, n) and rows (m, 1) (splitmix64 finaliser)."""
    z = (cols.astype(np.uint64) * _M1) ^ (rows.astype(np.uint64) * _M4 + np.uint64(salt))
    z ^= z >> np.uint64(30)
    z *= _M2
    z ^= z >> np.uint64(27)
    z *= _M3
    z ^= z >> np.uint64(31)
    return z


def bits_to_unit(z: np.ndarray, shift: int) -> np.ndarray:
    """16 bits of z at `shift` as float32 in [-1, 1]."""
    return ((z >> np.uint64(shift)) & np.uint64(0xFFFF)).astype(np.float32) * np.float32(2 / 65535) - 1


def value_noise(salt: int, spacing: float, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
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
    lattice = bits_to_unit(pixel_hash(lx[None, :], ly[:, None], salt), 40)
    a = lattice[:, ix - lx[0]]
    vx = a + (lattice[:, ix + 1 - lx[0]] - a) * tx
    top = vx[iy - ly[0]]
    return top + (vx[iy + 1 - ly[0]] - top) * ty


# --- the canvas a window is drawn on --------------------------------------------------------


class Canvas:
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


def sweep_shadow(c: Canvas, box: tuple[float, float, float, float], height: float, strength: float) -> None:
    """Shadow of a prism of `height` m over box: the box swept along the sun direction, minus the box."""
    x0, y0, x1, y1 = box
    length = height * SHADOW_PX_PER_M
    dx, dy = SUN[0] * length, SUN[1] * length
    v = c.view(x0, y0, x1 + dx, y1 + dy)
    if v is None:
        return
    sl, xs, ys, _, _ = v
    tmin = np.maximum(np.maximum((xs - x1) / dx, (ys - y1) / dy), 0.0)
    tmax = np.minimum(np.minimum((xs - x0) / dx, (ys - y0) / dy), 1.0)
    foot = (xs >= x0) & (xs < x1) & (ys >= y0) & (ys < y1)
    c.cast(sl, (tmin <= tmax) & ~foot, strength)


def shadow_reach(height: float) -> float:
    return height * SHADOW_PX_PER_M + 1


# --- primitives -----------------------------------------------------------------------------


def rgb_array(colour) -> np.ndarray:
    return np.asarray(colour, np.float32)


@dataclass(frozen=True)
class Rect:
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
        r = shadow_reach(self.height) if self.height else 0
        return (self.x0, self.y0, self.x1 + r, self.y1 + r)

    def draw(self, c: Canvas) -> None:
        v = c.view(self.x0, self.y0, self.x1, self.y1)
        if v is not None:
            c.label[v[0]] = self.label
            c.rgb[v[0]] = rgb_array(self.colour)

    def shade(self, c: Canvas) -> None:
        if self.height:
            sweep_shadow(c, (self.x0, self.y0, self.x1, self.y1), self.height, 0.8)


@dataclass(frozen=True)
class Blob:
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

    def draw(self, c: Canvas) -> None:
        v = c.view(*self.bbox)
        if v is None:
            return
        sl, xs, ys, cols, rows = v
        q = np.sqrt(((xs - self.cx) / self.rx) ** 2 + ((ys - self.cy) / self.ry) ** 2)
        spacing = max(4.0, min(self.rx, self.ry) / 2)
        edge = 1 + self.jag * value_noise(self.salt, spacing, cols, rows)
        mask = q < edge
        colour = rgb_array(self.colour)
        if self.deepen:
            depth = np.clip(1 - q / edge, 0, 1).astype(np.float32)
            colour = colour * (1 - self.deepen * depth)[..., None]
        c.paint(sl, mask, self.label, colour)


@dataclass(frozen=True)
class Car:
    """A car seen from above: body, windscreen and rear window; `front` is '+x', '-x', '+y' or '-y'."""

    x0: int
    y0: int
    x1: int
    y1: int
    colour: tuple
    front: str

    @property
    def bbox(self):
        r = shadow_reach(1.5)
        return (self.x0, self.y0, self.x1 + r, self.y1 + r)

    def draw(self, c: Canvas) -> None:
        box = (self.x0, self.y0, self.x1, self.y1)
        Rect(*box, CAR, self.colour).draw(c)
        axis, sign = self.front[1], self.front[0]
        lo, hi = (self.x0, self.x1) if axis == "x" else (self.y0, self.y1)
        glass = (45, 50, 60)
        # windscreen two pixels in from the front, rear window one pixel in from the back
        ws = (hi - 3, hi - 1) if sign == "+" else (lo + 1, lo + 3)
        rw = (lo + 1, lo + 2) if sign == "+" else (hi - 2, hi - 1)
        for a0, a1 in (ws, rw):
            if axis == "x":
                Rect(a0, self.y0, a1, self.y1, CAR, glass).draw(c)
            else:
                Rect(self.x0, a0, self.x1, a1, CAR, glass).draw(c)

    def shade(self, c: Canvas) -> None:
        sweep_shadow(c, (self.x0, self.y0, self.x1, self.y1), 1.5, 0.8)


@dataclass(frozen=True)
class Person:
    """A person: a disc of ~1.3 px radius."""

    cx: float
    cy: float
    colour: tuple

    @property
    def bbox(self):
        r = shadow_reach(1.7)
        return (self.cx - 1.5, self.cy - 1.5, self.cx + 1.5 + r, self.cy + 1.5 + r)

    def draw(self, c: Canvas) -> None:
        v = c.view(self.cx - 1.5, self.cy - 1.5, self.cx + 1.5, self.cy + 1.5)
        if v is not None:
            sl, xs, ys, _, _ = v
            c.paint(sl, (xs - self.cx) ** 2 + (ys - self.cy) ** 2 < 1.3**2, PERSON, rgb_array(self.colour))

    def shade(self, c: Canvas) -> None:
        sweep_shadow(c, (self.cx - 0.6, self.cy - 0.6, self.cx + 0.6, self.cy + 0.6), 1.7, 0.7)


@dataclass(frozen=True)
class Tree:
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
        s = shadow_reach(self.height)
        return (self.cx - k, self.cy - k, self.cx + k + s, self.cy + k + s)

    def _disc(self, c: Canvas, cx: float, cy: float):
        k = 1.2 * self.r
        v = c.view(cx - k, cy - k, cx + k, cy + k)
        if v is None:
            return None
        sl, xs, ys, cols, rows = v
        d = np.sqrt((xs - cx) ** 2 + (ys - cy) ** 2) / self.r
        # the same edge noise for the canopy and its shifted shadow
        edge = 1 + 0.18 * value_noise(self.salt, 3.0, cols - round(cx - self.cx), rows - round(cy - self.cy))
        return sl, xs, ys, d < edge

    def draw(self, c: Canvas) -> None:
        got = self._disc(c, self.cx, self.cy)
        if got is None:
            return
        sl, xs, ys, mask = got
        lit = np.sqrt((xs - self.cx + 0.35 * self.r) ** 2 + (ys - self.cy + 0.35 * self.r) ** 2) / self.r
        shade = np.clip(1.2 - 0.45 * lit, 0.55, 1.2).astype(np.float32)
        c.paint(sl, mask, TREE, rgb_array(self.colour) * shade[..., None])
        c.shadow[sl][mask] = 0

    def shade(self, c: Canvas) -> None:
        length = self.height * SHADOW_PX_PER_M
        got = self._disc(c, self.cx + SUN[0] * length, self.cy + SUN[1] * length)
        if got is not None:
            c.cast(got[0], got[3], 0.85)


@dataclass(frozen=True)
class Building:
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
        r = shadow_reach(self.height)
        return (self.x0, self.y0, self.x1 + r, self.y1 + r)

    def draw(self, c: Canvas) -> None:
        v = c.view(self.x0, self.y0, self.x1, self.y1)
        if v is None:
            return
        sl, xs, ys, _, _ = v
        base = rgb_array(self.colour)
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
            Rect(ux0, uy0, ux1, uy1, BUILDING, tuple(base * 1.3)).draw(c)
            Rect(ux0 + 1, uy1, ux1 + 1, uy1 + 1, BUILDING, tuple(base * 0.6)).draw(c)
            Rect(ux1, uy0 + 1, ux1 + 1, uy1 + 1, BUILDING, tuple(base * 0.6)).draw(c)

    def shade(self, c: Canvas) -> None:
        sweep_shadow(c, (self.x0, self.y0, self.x1, self.y1), self.height, 1.0)
