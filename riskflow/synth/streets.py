"""Street furniture (lane markings, cars, poles, people, street trees) and the layers of objects that reach a window."""

from __future__ import annotations

from riskflow.seeding import numpy_rng
from riskflow.synth.blocks import (
    Layers,
    Street,
    city_block,
    make_tree,
    overlaps,
    pick,
    street_line,
    vary,
)
from riskflow.synth.drawing import Car, Person, Rect
from riskflow.synth.style import (
    CARS,
    CLOTHES,
    GRASS,
    MARGIN,
    PAINT,
    POLE,
    ROAD,
    SIDEWALK,
    SPACING,
    WATER,
)


def _segment(seed: int, axis: str, k: int, m: int, st: Street, a0: int, a1: int) -> tuple[list, list]:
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
            ground.append(Rect(*box(p, p + 8, mid, mid + 1), ROAD, st.paint))
    inner_lo, inner_hi = st.lo, st.hi
    if width >= 20:  # parking along both kerbs
        inner_lo, inner_hi = st.lo + 5, st.hi - 5
        for q, front in ((st.lo + 1, "-"), (st.hi - 5, "+")):
            p = a0 + 2 + int(rng.integers(0, 6))
            while p + 10 < a1 - 2:
                if rng.random() < 0.35:
                    length = int(rng.integers(8, 11))
                    ground.append(Car(*box(p, p + length, q, q + 4), pick(rng, CARS), front + axis2))
                p += 12
    quarter = (inner_hi - inner_lo) / 4
    lanes = [(int(inner_lo + quarter) - 2, "+"), (int(inner_lo + 3 * quarter) - 2, "-")]
    for q, sign in lanes:
        p = a0 + 4 + int(rng.integers(0, 30))
        while p + 10 < a1 - 4:
            if rng.random() < 0.18:
                length = int(rng.integers(8, 11))
                ground.append(Car(*box(p, p + length, q, q + 4), pick(rng, CARS), sign + axis2))
            p += int(rng.integers(24, 48))
    side = int(rng.integers(2))
    q = st.lo - 2 if side == 0 else st.hi
    pole_colour = vary(rng, (70, 70, 74), 15)
    for p in range(a0 + int(rng.integers(6, 20)), a1 - 4, int(rng.integers(36, 53))):
        ground.append(Rect(*box(p, p + 2, q, q + 2), POLE, pole_colour, float(rng.uniform(7, 9))))
    for _ in range(int(rng.poisson(0.7))):
        s = rng.integers(2)
        qc = st.lo - st.walk / 2 if s == 0 else st.hi + st.walk / 2
        where = point(rng.uniform(a0 + 3, a1 - 3), qc + rng.uniform(-0.8, 0.8))
        ground.append(Person(*where, pick(rng, CLOTHES)))
    if rng.random() < 0.35:
        s = rng.integers(2)
        qc = st.outer_lo + 1 if s == 0 else st.outer_hi - 1
        p = a0 + rng.uniform(6, 14)
        step = rng.uniform(16, 24)
        while p < a1 - 6:
            trees.append(make_tree(rng, *point(p, qc), rng.uniform(4, 7)))
            p += step
    return ground, trees


def _crosswalks(seed: int, i: int, j: int, vx: Street, hy: Street) -> list:
    """Zebra stripes where the walks of crossing streets continue over the roads (sometimes)."""
    rng = numpy_rng(seed, "synth", "crossing", i, j)
    if hy.canal or rng.random() > 0.35:
        return []
    out, paint = [], vary(rng, PAINT, 4)
    for y0, y1 in ((hy.lo - max(hy.walk, 5), hy.lo), (hy.hi, hy.hi + max(hy.walk, 5))):
        out += [Rect(x, y0, x + 2, y1, ROAD, paint) for x in range(vx.lo + 1, vx.hi - 2, 4)]
    for x0, x1 in ((vx.lo - max(vx.walk, 5), vx.lo), (vx.hi, vx.hi + max(vx.walk, 5))):
        out += [Rect(x0, y, x1, y + 2, ROAD, paint) for y in range(hy.lo + 1, hy.hi - 2, 4)]
    return out


def scene_layers(seed: int, x0: int, y0: int, x1: int, y1: int) -> Layers:
    """Every primitive that can reach window [x0, x1) x [y0, y1), in painting order.

    The order is canonical (by kind, then grid index), so the overlap of any two primitives
    is painted the same way in every window that holds both.
    """
    reach = (x0 - MARGIN, y0 - MARGIN, x1 + MARGIN, y1 + MARGIN)
    ix = range((x0 - MARGIN) // SPACING - 2, (x1 + MARGIN) // SPACING + 3)
    iy = range((y0 - MARGIN) // SPACING - 2, (y1 + MARGIN) // SPACING + 3)
    xs = {i: street_line(seed, "x", i) for i in ix}
    ys = {j: street_line(seed, "y", j) for j in iy}
    ground, buildings, trees, furniture = [], [], [], []
    for i in ix[:-1]:
        for j in iy[:-1]:
            box = (xs[i].outer_hi, ys[j].outer_hi, xs[i + 1].outer_lo, ys[j + 1].outer_lo)
            if overlaps(box, reach):
                layers, t = city_block(seed, i, j, box)
                ground += layers.ground
                buildings += layers.tall
                trees += t
    span_x, span_y = (reach[0], reach[2]), (reach[1], reach[3])
    streets = [Rect(span_x[0], s.outer_lo, span_x[1], s.outer_hi, GRASS if s.canal else SIDEWALK, s.walk_colour)
               for s in ys.values()]  # fmt: skip
    streets += [Rect(s.outer_lo, span_y[0], s.outer_hi, span_y[1], SIDEWALK, s.walk_colour) for s in xs.values()]
    streets += [Rect(span_x[0], s.lo, span_x[1], s.hi, WATER if s.canal else ROAD, s.colour) for s in ys.values()]
    for s in ys.values():  # bridges: the vertical streets' walks continue over canals
        if s.canal:
            streets += [Rect(v.outer_lo, s.outer_lo, v.outer_hi, s.outer_hi, SIDEWALK, v.walk_colour)
                        for v in xs.values()]  # fmt: skip
    streets += [Rect(s.lo, span_y[0], s.hi, span_y[1], ROAD, s.colour) for s in xs.values()]
    for i in ix[:-1]:
        for j in iy[:-1]:
            v, h = xs[i], ys[j]
            seg_v = (v.outer_lo, h.outer_hi, v.outer_hi, ys[j + 1].outer_lo)
            if overlaps(seg_v, reach):
                g, t = _segment(seed, "x", i, j, v, h.outer_hi, ys[j + 1].outer_lo)
                furniture += g
                trees += t
            seg_h = (v.outer_hi, h.outer_lo, xs[i + 1].outer_lo, h.outer_hi)
            if not h.canal and overlaps(seg_h, reach):
                g, t = _segment(seed, "y", j, i, h, v.outer_hi, xs[i + 1].outer_lo)
                furniture += g
                trees += t
            if overlaps((v.outer_lo, h.outer_lo, v.outer_hi, h.outer_hi), reach):
                streets += _crosswalks(seed, i, j, v, h)
    window = (x0, y0, x1, y1)

    def keep(prims: list) -> list:
        return [p for p in prims if overlaps(p.bbox, window)]

    return Layers(keep(ground + streets + furniture), keep(buildings + trees))
