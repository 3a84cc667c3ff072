"""The colours every output shares, defined once: one ramp for λ and one palette for assigned routes.

Figures, the MCAP record, the GeoJSON/GeoPackage `colour` attribute and map.html all take their colours
from here, so a route has the same colour wherever it is looked at.

- λ ramp: matplotlib's `plasma` from 0 to 0.8, small λ dark blue-purple → large λ orange (its yellow end is
  left out: it vanishes on bright imagery).
- assigned routes: matplotlib's qualitative `tab10`, one colour per assigned route in the order given, so two
  assigned routes never look alike (the λ ramp would give two λ = 0 routes the same colour).
- points: vehicle starts cyan, demands red (POINT_COLOURS), bright on imagery and unlike either of the above.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from matplotlib import colormaps
from matplotlib.colors import to_hex

RGBA = tuple[float, float, float, float]
POINT_COLOURS = {"vehicle": "#00e5ff", "demand": "#ff2d2d"}  # vehicle starts and demands, on every map


def lambda_colours(lambdas: Iterable[float]) -> dict[float, RGBA]:
    """One RGBA (0–1) per distinct λ on the plasma ramp, dark for the smallest λ, orange for the largest."""
    lams = sorted({float(v) for v in lambdas})
    cmap = colormaps["plasma"]
    n = max(len(lams) - 1, 1)
    return {lam: tuple(float(x) for x in cmap(0.8 * i / n if len(lams) > 1 else 0.5)) for i, lam in enumerate(lams)}


def route_colours(route_ids: Sequence[str]) -> dict[str, RGBA]:
    """One RGBA (0–1) per assigned route id, from tab10 in the order given (cycling after ten)."""
    cmap = colormaps["tab10"]
    return {rid: tuple(float(x) for x in cmap(i % 10)) for i, rid in enumerate(route_ids)}


def hex_colour(rgba: Sequence[float]) -> str:
    """'#rrggbb' of an RGBA (0–1) colour, as GIS attributes and HTML take it."""
    return to_hex(rgba[:3])
