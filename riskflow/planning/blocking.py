"""When one MC sample blocks a route: the sample's impassable cells seen through the vehicle's footprint.

A route is blocked in MC sample s when the vehicle cannot drive it on pass s's labels.
The rules (job key ``sampling.blocking``):

- ``any_pixel``: any cell of the route is impassable in pass s. One flickering pixel of
  water under a 2 m-wide vehicle then blocks a 300 m route, and on real imagery nearly
  every route is blocked in some pass, whatever the ground (P(blocked) says little).
- ``footprint``: in pass s, 8-connected impassable regions smaller than the vehicle's
  footprint (area < π·r² cells, r = ``planning.vehicle_radius_m`` in cells) are dropped —
  the vehicle drives over a speck — and what remains is inflated by r exactly as the
  cost stage inflates the predicted map (riskflow.planning.cost.inflate_mask: centre distance
  ≤ r + 0.5). So a wall across the road still blocks (it is long, whatever its width),
  and so does a gap narrower than the vehicle. With r = 0 it is ``any_pixel``.
- ``probability``: sample s blocks where the mean impassable probability p_imp exceeds the
  sample's level u_s (stratified, one per sample, shared by every cell), by the footprint rule:
  a region the network gives probability p of water blocks the share p of the samples, where
  an MC pass's argmax almost never flips on the confident errors that block routes.
- ``detour`` / ``probability_detour`` (riskflow.planning.detour): the footprint / probability rule's
  obstacles, but where they cut the route the vehicle re-routes by exact least-cost search within
  ``sampling.detour_m`` of it and pays the detour; blocked only where no such detour exists. The
  ground truth must then be priced by the same rule (no detour on the truth labels = blocked),
  or P(blocked) is scored against a different event than the one it estimates.

How each rule fares on real imagery, and why the default is ``footprint``: data/dubai/README.md.

`BlockingRule` is the job's rule with the vehicle's size in cells: the one object the cost map, the
samples and the evaluation ask what the rule does. The rules see a window of the raster;
:func:`window_margin` is the halo around a route's cells that makes the answer there the same as on
the whole raster.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from rasterio.windows import Window

from riskflow.planning.cost import inflate_mask, inflate_obstacles

Blocking = Literal["any_pixel", "footprint", "probability"]
RULES: tuple[str, ...] = ("any_pixel", "footprint", "probability")
DETOURS = {"detour": "footprint", "probability_detour": "probability"}  # rule → the rule whose obstacles it detours


def footprint_area(radius_px: float) -> float:
    """π·r²: impassable regions of fewer cells are dropped by the footprint rule."""
    return math.pi * radius_px * radius_px


def window_margin(radius_px: float) -> int:
    """Cells of context around a route's cells so that a window decides like the whole raster.

    A region that reaches within r + 0.5 of a route cell and leaves the window crosses
    at least ⌈π·r²⌉ cells inside it, so it is not dropped as a speck by mistake.
    """
    return int(math.ceil(radius_px)) + 1 + int(math.ceil(footprint_area(radius_px)))


def impassable(labels: np.ndarray, class_cost_lut: np.ndarray) -> np.ndarray:
    """Cells whose label is an impassable class (cost +inf, nodata included)."""
    return (~np.isfinite(np.asarray(class_cost_lut, dtype=np.float64)))[labels]  # a bool table: 8× less memory traffic


def footprint_obstacles(labels: np.ndarray, class_cost_lut: np.ndarray, radius_px: float) -> np.ndarray:
    """(S, H, W) bool: what blocks a vehicle of radius_px in each sample's labels (S, H, W) uint8.

    Per sample: impassable cells, minus 8-connected regions of fewer than π·r² cells,
    inflated by r (riskflow.planning.cost.inflate_mask).
    """
    labels = np.asarray(labels)
    if labels.ndim != 3:
        raise ValueError(f"labels must be (S, H, W), got shape {labels.shape}")
    return footprint_mask(impassable(labels, class_cost_lut), radius_px)


def footprint_mask(blocked: np.ndarray, radius_px: float) -> np.ndarray:
    """The footprint rule on per-sample masks (S, H, W) bool, in place: specks dropped, the rest inflated by r."""
    if radius_px < 0:
        raise ValueError(f"radius_px must be >= 0, got {radius_px}")
    for k in range(blocked.shape[0]):
        blocked[k] &= ~specks(blocked[k], radius_px)
        blocked[k] = inflate_mask(blocked[k], radius_px)
    return blocked


def sample_levels(samples: int, rng: np.random.Generator) -> np.ndarray:
    """(S,) levels u_s: the stratified quantiles (k + ½)/S in an order drawn from rng (one per sample)."""
    return (rng.permutation(samples) + 0.5) / samples


def probability_obstacles(p_impassable: np.ndarray, levels: np.ndarray, radius_px: float) -> np.ndarray:
    """(S, H, W) bool: sample s blocks where the mean impassable probability exceeds its level u_s, by the footprint rule.

    One level per sample, shared by every cell: a region whose impassable probability is p blocks
    the share p of the samples, as one region (a channel the network gives 30% water cuts the road
    in 30% of the samples), where one MC pass's argmax almost never flips on a confident error.
    """
    p = np.nan_to_num(np.asarray(p_impassable, dtype=np.float32), nan=1.0)  # nodata is impassable
    return footprint_mask(p[None] > np.asarray(levels, np.float32)[:, None, None], radius_px)


def specks(blocked: np.ndarray, radius_px: float) -> np.ndarray:
    """(H, W) bool: the cells of 8-connected blocked regions smaller than the footprint (area < π·r²)."""
    blocked = np.ascontiguousarray(blocked, dtype=bool)
    area = footprint_area(radius_px)
    if area <= 1 or not blocked.any():
        return np.zeros_like(blocked)
    # OpenCV's labelling reports region areas directly (scipy's label + bincount is ≈ 3× slower here)
    _, regions, stats, _ = cv2.connectedComponentsWithStats(blocked.view(np.uint8), connectivity=8)
    small = stats[:, cv2.CC_STAT_AREA] < area
    small[0] = False  # the background
    return small[regions]


def footprint_cost(cost: np.ndarray, radius_px: float) -> np.ndarray:
    """The footprint rule on a planning cost map: specks priced as the dearest finite cell, then inflated by r.

    So the planner, like the per-sample rule, drives over an impassable region smaller than
    the vehicle (at the price of the slowest ground) and keeps r + 0.5 from the rest.
    """
    out = np.array(cost, copy=True)
    drop = specks(~np.isfinite(out), radius_px)
    finite = out[np.isfinite(out)]
    out[drop] = finite.max() if finite.size else 1.0
    out[inflate_mask(~np.isfinite(out), radius_px)] = np.inf
    return out


def obstacles(labels: np.ndarray, class_cost_lut: np.ndarray, radius_px: float, rule: Blocking) -> np.ndarray:
    """(S, H, W) bool: the cells that block a route in each sample under `rule` (see the module notes)."""
    if rule == "any_pixel":
        return impassable(labels, class_cost_lut)
    if rule == "footprint":
        return footprint_obstacles(labels, class_cost_lut, radius_px)
    raise ValueError(f"blocking rule must be any_pixel or footprint (probability needs p_impassable), got {rule!r}")


def blocked_at(
    read: Callable[[Window], np.ndarray],
    pixels: np.ndarray,
    shape: tuple[int, int],
    class_cost_lut: np.ndarray,
    radius_px: float,
    rule: Blocking,
    block: int = 512,
    read_p_impassable: Callable[[Window], np.ndarray] | None = None,
    levels: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(labels (S, N) uint8, blocked (S, N) bool) of every MC sample at flat pixel indices into `shape`.

    read(window) → (S, h, w) labels, boundless, outside the raster (or where no sample was drawn,
    farther than window_margin from every pixel) a passable label: the raster's border is no
    obstacle. Rule ``probability`` blocks by read_p_impassable(window) → (h, w) (0 outside) and
    the samples' `levels` instead of the labels. Pixels are taken block by block, each block
    read with the rule's margin, so memory is ∝ S·block², not the raster.
    """
    if rule not in RULES:
        raise ValueError(f"blocking rule must be one of {', '.join(RULES)}, got {rule!r}")
    pixels = np.asarray(pixels, dtype=np.int64)
    rows, cols = pixels // shape[1], pixels % shape[1]
    m = window_margin(radius_px) if rule != "any_pixel" else 0
    keys = (rows // block) * (shape[1] // block + 1) + cols // block
    order = np.argsort(keys, kind="stable")
    labels = blocked = None
    for group in np.split(order, np.flatnonzero(np.diff(keys[order])) + 1):
        if group.size == 0:
            continue
        r0, c0 = (rows[group[0]] // block) * block - m, (cols[group[0]] // block) * block - m
        win = Window(c0, r0, block + 2 * m, block + 2 * m)
        a = read(win)
        if labels is None:
            labels = np.empty((a.shape[0], pixels.size), np.uint8)
            blocked = np.empty((a.shape[0], pixels.size), bool)
        at = (slice(None), rows[group] - r0, cols[group] - c0)
        labels[:, group] = a[at]
        if rule == "probability":
            blocked[:, group] = probability_obstacles(read_p_impassable(win), levels, radius_px)[at]
        else:
            blocked[:, group] = obstacles(a, class_cost_lut, radius_px, rule)[at]
    if labels is None:
        raise ValueError("blocked_at needs at least one pixel")
    return labels, blocked


@dataclass(frozen=True)
class BlockingRule:
    """The job's `sampling.blocking` rule for a vehicle of `radius_px` cells (detour rules re-route within `detour_px`)."""

    name: str
    radius_px: float
    detour_px: float = 0.0

    def __post_init__(self):
        if self.name not in (*RULES, *DETOURS):
            raise ValueError(f"blocking rule must be one of {', '.join((*RULES, *DETOURS))}, got {self.name!r}")

    @property
    def obstacles(self) -> Blocking:
        """The per-sample obstacle rule (a detour rule's obstacles are its base rule's)."""
        return DETOURS.get(self.name, self.name)

    @property
    def detours(self) -> bool:
        return self.name in DETOURS

    @property
    def uses_probability(self) -> bool:
        """Obstacles from p_impassable and each sample's level, not from the sample's labels."""
        return self.obstacles == "probability"

    @property
    def footprint(self) -> bool:
        """Specks smaller than the vehicle are dropped (every rule but any_pixel), on the map as in the samples."""
        return self.name != "any_pixel"

    def margin(self) -> int:
        """Cells around a route that the rule looks at: its footprint's halo, plus the detours' corridor."""
        m = window_margin(self.radius_px) if self.footprint else 0
        return m + (int(math.ceil(self.detour_px)) + 2 if self.detours else 0)

    def map_finish(self) -> tuple[Callable[[np.ndarray], np.ndarray], int]:
        """(finish, halo) for a cost map: obstacles inflated by the radius, after dropping specks where the rule does."""
        if self.footprint:
            return functools.partial(footprint_cost, radius_px=self.radius_px), window_margin(self.radius_px)
        return functools.partial(inflate_obstacles, radius_px=self.radius_px), int(math.ceil(self.radius_px)) + 1
