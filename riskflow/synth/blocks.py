"""The procedural city's street lines and city blocks (residential, downtown, park, parking, open ground),
each object from a generator seeded by (seed, "synth", kind, grid index)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from riskflow.seeding import derive_seed, numpy_rng
from riskflow.synth.drawing import Blob, Building, Car, Person, Rect, Tree, value_noise
from riskflow.synth.style import (
    ASPHALT,
    BARE,
    BARE_C,
    CARS,
    CLOTHES,
    CONCRETE,
    FENCE,
    GRASS,
    GRASS_C,
    JITTER,
    PAINT,
    POND_C,
    POOL_C,
    ROAD,
    ROOFS_FLAT,
    ROOFS_PITCHED,
    RUBBLE,
    RUBBLE_C,
    SIDEWALK,
    SPACING,
    TREE_C,
    WATER,
)


def vary(rng: np.random.Generator, colour, amount: float) -> tuple:
    """A colour with a common brightness change and a small per-channel one."""
    k = 1 + rng.uniform(-amount, amount) / 100
    return tuple(float(np.clip(v * k + rng.uniform(-4, 4), 0, 255)) for v in colour)


def pick(rng: np.random.Generator, options: list) -> tuple:
    return options[rng.integers(len(options))]


def new_salt(rng: np.random.Generator) -> int:
    return int(rng.integers(1 << 62))


@dataclass(frozen=True)
class Street:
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


def street_line(seed: int, axis: str, k: int) -> Street:
    """Street number k of an axis ('x': vertical streets, 'y': horizontal ones; some of these are canals)."""
    rng = numpy_rng(seed, "synth", "street", axis, k)
    centre = k * SPACING + int(rng.integers(-JITTER, JITTER + 1))
    if axis == "y" and rng.random() < 0.1:
        width = int(rng.integers(18, 36))
        lo = centre - width // 2
        return Street(lo, lo + width, int(rng.integers(4, 9)), True, vary(rng, (45, 82, 92), 10),
                       vary(rng, GRASS_C, 10), False, ())  # fmt: skip
    width = int(rng.choice([12, 14, 16, 18, 20, 22, 24, 26, 30], p=[.08, .14, .16, .16, .14, .12, .09, .06, .05]))
    lo = centre - width // 2
    paint = PAINT if rng.random() < 0.7 else (212, 180, 60)
    g = rng.uniform(-16, 16)
    return Street(lo, lo + width, int(rng.integers(3, 7)), False, vary(rng, (88 + g, 88 + g, 92 + g), 4),
                   vary(rng, CONCRETE, 8), width >= 18, paint)  # fmt: skip


@dataclass
class Layers:
    """Primitives in painting order: ground first, then shadows of every caster, then tall things."""

    ground: list
    tall: list


def overlaps(a, b, pad: float = 0) -> bool:
    return a[0] < b[2] + pad and b[0] < a[2] + pad and a[1] < b[3] + pad and b[1] < a[3] + pad


def make_tree(rng, cx, cy, r, colour=TREE_C) -> Tree:
    return Tree(float(cx), float(cy), float(r), float(rng.uniform(5, 14)), vary(rng, colour, 14), new_salt(rng))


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
            if not any(overlaps(disc, a, 1) for a in avoid):
                out.append(make_tree(rng, cx, cy, r))
                avoid.append(disc)
                break


def _rubble(rng, box) -> Blob:
    x0, y0, x1, y1 = box
    return Blob((x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2 + 2, (y1 - y0) / 2 + 2, RUBBLE,
                 vary(rng, RUBBLE_C, 12), 0.25, new_salt(rng))  # fmt: skip


def _residential(rng, box, L: Layers, trees: list) -> None:
    """Houses with pitched roofs in rows along the block edges, yards, driveways, pools, yard trees."""
    bx0, by0, bx1, by1 = box
    bw, bh = bx1 - bx0, by1 - by0
    L.ground.append(Rect(*box, GRASS, vary(rng, GRASS_C, 12)))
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
            roof = vary(rng, pick(rng, ROOFS_PITCHED), 10)
            L.tall.append(Building(hx0, hy0, hx1, hy1, float(rng.uniform(4, 9)), roof, rng.random() < 0.85))
        if rng.random() < 0.5:  # driveway to the street, sometimes with a car
            concrete = vary(rng, CONCRETE, 10)
            if side in ("top", "bottom"):
                off = int(rng.integers(1, max(2, hx1 - hx0 - 7)))
                a0, a1 = (by0, hy0) if side == "top" else (hy1, by1)
                L.ground.append(Rect(hx0 + off, a0, hx0 + off + 6, a1, SIDEWALK, concrete))
                if a1 - a0 >= 11 and rng.random() < 0.5:
                    L.ground.append(Car(hx0 + off + 1, a0 + 1, hx0 + off + 5, a0 + 10, pick(rng, CARS),
                                         "+y" if side == "bottom" else "-y"))  # fmt: skip
            else:
                off = int(rng.integers(1, max(2, hy1 - hy0 - 7)))
                a0, a1 = (bx0, hx0) if side == "left" else (hx1, bx1)
                L.ground.append(Rect(a0, hy0 + off, a1, hy0 + off + 6, SIDEWALK, concrete))
                if a1 - a0 >= 11 and rng.random() < 0.5:
                    L.ground.append(Car(a0 + 1, hy0 + off + 1, a0 + 10, hy0 + off + 5, pick(rng, CARS),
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
            if inside and not any(overlaps(rim, a, 1) for a in avoid):
                L.ground.append(Rect(*rim, SIDEWALK, vary(rng, (200, 196, 186), 6)))
                L.ground.append(Rect(px, py, px + pw, py + ph, WATER, vary(rng, POOL_C, 8)))
                avoid.append(rim)
    _scatter_trees(rng, box, int(rng.integers(3, 12)), avoid, trees)


def _downtown(rng, box, L: Layers, trees: list) -> None:
    """A paved block split into parcels, each with a tall flat-roofed building."""
    bx0, by0, bx1, by1 = box
    L.ground.append(Rect(*box, SIDEWALK, vary(rng, CONCRETE, 10)))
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
        roof = vary(rng, pick(rng, ROOFS_FLAT), 8)
        L.tall.append(Building(*b, float(rng.uniform(10, 30)), roof, False, tuple(units)))
    _scatter_trees(rng, box, int(rng.integers(0, 7)), avoid, trees, 3, 6)


def _fence(rng, box, gates, out) -> None:
    """A 2 px fence just inside box with gaps at the gates (positions along the perimeter sides)."""
    x0, y0, x1, y1 = box
    colour = vary(rng, (88, 82, 76) if rng.random() < 0.6 else (128, 98, 70), 10)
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
                out.append(Rect(p0, y0, p1, y0 + 2, FENCE, colour, 1.5))
            elif side == "bottom":
                out.append(Rect(p0, y1 - 2, p1, y1, FENCE, colour, 1.5))
            elif side == "left":
                out.append(Rect(x0, p0, x0 + 2, p1, FENCE, colour, 1.5))
            else:
                out.append(Rect(x1 - 2, p0, x1, p1, FENCE, colour, 1.5))


def _park(rng, box, L: Layers, trees: list) -> None:
    """Grass with a pond, footpaths, clusters of trees, sometimes a fence with gates, a few people."""
    bx0, by0, bx1, by1 = box
    bw, bh = bx1 - bx0, by1 - by0
    L.ground.append(Rect(*box, GRASS, vary(rng, GRASS_C, 14)))
    avoid: list = []
    pond = None
    if rng.random() < 0.75:
        rx, ry = bw * rng.uniform(0.14, 0.3), bh * rng.uniform(0.14, 0.3)
        cx, cy = bx0 + bw * rng.uniform(0.38, 0.62), by0 + bh * rng.uniform(0.38, 0.62)
        pond = (cx - 1.15 * rx, cy - 1.15 * ry, cx + 1.15 * rx, cy + 1.15 * ry)
        if rng.random() < 0.5:  # a sandy shore
            L.ground.append(Blob(cx, cy, rx + 4, ry + 4, BARE, vary(rng, (176, 158, 120), 8), 0.12, new_salt(rng)))
        L.ground.append(Blob(cx, cy, rx, ry, WATER, vary(rng, POND_C, 12), 0.12, new_salt(rng), 0.3))
        avoid.append(pond)
    gates = []
    path_colour = vary(rng, (188, 174, 148), 8)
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
            L.ground.append(Rect(*b, SIDEWALK, path_colour))
            for _ in range(int(rng.poisson(0.8))):
                if axis == "x":
                    L.ground.append(Person(rng.uniform(bx0 + 4, bx1 - 4), p + w / 2, pick(rng, CLOTHES)))
                else:
                    L.ground.append(Person(p + w / 2, rng.uniform(by0 + 4, by1 - 4), pick(rng, CLOTHES)))
    for _ in range(int(rng.integers(2, 6))):
        centre = (rng.uniform(bx0, bx1), rng.uniform(by0, by1))
        _scatter_trees(rng, box, int(rng.integers(3, 10)), avoid, trees, 4, 10, centre, 14)
    if rng.random() < 0.45:
        side = ("top", "bottom", "left", "right")[rng.integers(4)]
        lo, hi = (bx0, bx1) if side in ("top", "bottom") else (by0, by1)
        gates.append((side, int(rng.integers(lo + 10, hi - 10))))
        _fence(rng, (bx0 + 1, by0 + 1, bx1 - 1, by1 - 1), gates, L.ground)


def _parking(rng, box, L: Layers, trees: list) -> None:
    """An asphalt lot with painted stalls in back-to-back rows, mostly full of cars."""
    bx0, by0, bx1, by1 = box
    L.ground.append(Rect(*box, ROAD, vary(rng, ASPHALT, 10)))
    paint = vary(rng, PAINT, 5)
    fill = rng.uniform(0.4, 0.9)
    y = by0 + 6
    while y + 20 <= by1 - 6:
        for row, front in ((y, "-y"), (y + 10, "+y")):
            x = bx0 + 6
            while x + 6 <= bx1 - 6:
                L.ground.append(Rect(x, row, x + 1, row + 10, ROAD, paint))
                if rng.random() < fill:
                    L.ground.append(Car(x + 1, row + 1, x + 5, row + 10, pick(rng, CARS), front))
                x += 6
            L.ground.append(Rect(x, row, x + 1, row + 10, ROAD, paint))
        y += 32
    avoid = [(bx0 + 3, by0 + 3, bx1 - 3, by1 - 3)]
    _scatter_trees(rng, (bx0 - 2, by0 - 2, bx1 + 2, by1 + 2), int(rng.integers(0, 8)), avoid, trees, 3, 5)


def _open_ground(rng, box, L: Layers, trees: list) -> None:
    """Bare ground with rubble heaps, ruins, grass patches, a few trees and sometimes a fence."""
    bx0, by0, bx1, by1 = box
    bw, bh = bx1 - bx0, by1 - by0
    L.ground.append(Rect(*box, BARE, vary(rng, BARE_C, 14)))
    avoid = []
    for _ in range(int(rng.integers(0, 4))):
        cx, cy = rng.uniform(bx0, bx1), rng.uniform(by0, by1)
        rx, ry = rng.uniform(0.1, 0.3) * bw, rng.uniform(0.1, 0.3) * bh
        L.ground.append(Blob(cx, cy, rx, ry, GRASS, vary(rng, GRASS_C, 15), 0.3, new_salt(rng)))
    for _ in range(int(rng.integers(1, 5))):
        rx, ry = rng.uniform(0.06, 0.18) * bw, rng.uniform(0.06, 0.18) * bh
        cx, cy = rng.uniform(bx0 + rx, bx1 - rx), rng.uniform(by0 + ry, by1 - ry)
        L.ground.append(Blob(cx, cy, rx, ry, RUBBLE, vary(rng, RUBBLE_C, 14), 0.3, new_salt(rng)))
        avoid.append((cx - rx, cy - ry, cx + rx, cy + ry))
    if rng.random() < 0.5:  # a damaged low building
        w, d = int(rng.integers(16, 40)), int(rng.integers(14, 30))
        if bw > w + 16 and bh > d + 16:
            x, y = int(rng.integers(bx0 + 6, bx1 - w - 6)), int(rng.integers(by0 + 6, by1 - d - 6))
            L.ground.append(_rubble(rng, (x - 4, y - 4, x + w + 4, y + d + 4)))
            roof = vary(rng, (150, 146, 140), 10)
            L.tall.append(Building(x, y, x + w, y + d, float(rng.uniform(3, 6)), roof, False))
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
    district = float(value_noise(derive_seed(seed, "synth", "district"), 1600, np.array([cx]), np.array([cy]))[0, 0])
    p = np.array(_BLOCK_P) * np.clip(1 + np.array([-0.6, 1.5, -0.3, 0.5, -0.6]) * district, 0.1, None)
    return int(rng.choice(len(_BLOCK_KINDS), p=p / p.sum()))


def city_block(seed: int, i: int, j: int, box) -> tuple[Layers, list]:
    """The contents of city block (i, j) occupying box: (ground and buildings, trees)."""
    rng = numpy_rng(seed, "synth", "block", i, j)
    layers, trees = Layers([], []), []
    _BLOCK_KINDS[_block_kind(seed, rng, box)](rng, box, layers, trees)
    return layers, trees
