"""When one MC sample blocks a route: the sample's impassable cells seen through the vehicle's footprint.

A route is blocked in MC sample s when the vehicle cannot drive it on pass s's labels.
The rules (job key ``sampling.blocking``):

- ``any_pixel``: any cell of the route is impassable in pass s. One flickering pixel of
  water under a 2 m-wide vehicle then blocks a 300 m route, and on real imagery nearly
  every route is blocked in some pass, whatever the ground (P(blocked) says little).
- ``footprint``: in pass s, 8-connected impassable regions smaller than the vehicle's
  footprint (area < π·r² cells, r = ``planning.vehicle_radius_m`` in cells) are dropped —
  the vehicle drives over a speck — and what remains is inflated by r exactly as the
  cost stage inflates the predicted map (riskflow.cost.inflate_mask: centre distance
  ≤ r + 0.5). So a wall across the road still blocks (it is long, whatever its width),
  and so does a gap narrower than the vehicle. With r = 0 it is ``any_pixel``.

Both see a window of the raster; :func:`window_margin` is the halo around a route's
cells that makes the answer there the same as on the whole raster.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from scipy import ndimage as ndi

from riskflow.cost import inflate_mask

Blocking = Literal["any_pixel", "footprint"]
RULES: tuple[str, ...] = ("any_pixel", "footprint")
_CHUNK = 1 << 24  # cells labelled per ndi.label call (int32 labels: 64 MB)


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
    return ~np.isfinite(np.asarray(class_cost_lut, dtype=np.float64)[labels])


def footprint_obstacles(labels: np.ndarray, class_cost_lut: np.ndarray, radius_px: float) -> np.ndarray:
    """(S, H, W) bool: what blocks a vehicle of radius_px in each sample's labels (S, H, W) uint8.

    Per sample: impassable cells, minus 8-connected regions of fewer than π·r² cells,
    inflated by r (riskflow.cost.inflate_mask).
    """
    labels = np.asarray(labels)
    if labels.ndim != 3:
        raise ValueError(f"labels must be (S, H, W), got shape {labels.shape}")
    if radius_px < 0:
        raise ValueError(f"radius_px must be >= 0, got {radius_px}")
    out = impassable(labels, class_cost_lut)
    area = footprint_area(radius_px)
    structure = np.zeros((3, 3, 3), bool)
    structure[1] = True  # 8-connected within a sample, never across samples
    step = max(1, _CHUNK // max(1, labels.shape[1] * labels.shape[2]))
    for s0 in range(0, labels.shape[0], step):
        part = out[s0 : s0 + step]
        if area > 1:
            regions, _ = ndi.label(part, structure=structure)
            small = np.bincount(regions.ravel()) < area
            small[0] = False
            part &= ~small[regions]
        for k in range(part.shape[0]):
            part[k] = inflate_mask(part[k], radius_px)
    return out


def obstacles(labels: np.ndarray, class_cost_lut: np.ndarray, radius_px: float, rule: Blocking) -> np.ndarray:
    """(S, H, W) bool: the cells that block a route in each sample under `rule` (see the module notes)."""
    if rule == "any_pixel":
        return impassable(labels, class_cost_lut)
    if rule == "footprint":
        return footprint_obstacles(labels, class_cost_lut, radius_px)
    raise ValueError(f"blocking rule must be one of {', '.join(RULES)}, got {rule!r}")
