"""The routes' and points' attributes as flat, typed columns: what GeoJSON, the GeoPackage and map.html show.

GIS tools style and filter by plain columns, not by JSON objects inside a property: every value here is a
str, int, float, bool or None, one column per α for the α-dependent numbers (named with `alpha_key`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from riskflow.reporting.summary import format_lambdas


def alpha_key(alpha: float) -> str:
    """A column-name suffix for α: 0.01 → 'a0_01' (no dots, which GIS expressions would trip on)."""
    return "a" + f"{float(alpha):g}".replace(".", "_").replace("-", "m")


def _number(x: Any) -> float | None:
    """A finite float, or None (JSON and GeoPackage have no inf or NaN)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def route_row(stats: Mapping, alphas: Sequence[float], colour: str, truth: Mapping | None = None) -> dict[str, Any]:
    """One route's flat attributes from its report statistics (report.path_stats) and its evaluation row.

    `predicted_cost_m` is the planner's cost at the route's first λ; `colour` is its display colour
    (riskflow.reporting.colours: the assignment palette if assigned, else the λ ramp)."""
    lams = [float(v) for v in stats["lambdas"]]
    assigned = [float(a) for a in stats["assigned_alphas"]]
    row: dict[str, Any] = {
        "id": str(stats["id"]),
        "vehicle": str(stats["vehicle"]),
        "demand": str(stats["demand"]),
        "lambda": lams[0],
        "lambdas": format_lambdas(lams),
        "length_m": _number(stats["length_m"]),
        "predicted_cost_m": _number(stats["predicted_cost_m"][f"{lams[0]:g}"]),
        "p_blocked": float(stats["p_blocked"]),
        "cost_mean_unblocked_m": _number(stats["cost_mean_unblocked_m"]),
        "efficiency_mean": float(stats["efficiency_mean"]),
        "assigned": bool(assigned),
        "assigned_alphas": format_lambdas(assigned),
        "colour": colour,
    }
    for a in alphas:
        key = alpha_key(a)
        row[f"assigned_{key}"] = float(a) in assigned
        row[f"efficiency_cvar_{key}"] = _number(stats["efficiency_cvar"][f"{a:g}"])
        row[f"cost_cvar_upper_m_{key}"] = _number(stats["cost_cvar_upper_m"][f"{a:g}"])
    if truth is not None:
        row["truth_cost_m"] = _number(truth["truth_cost_m"])  # None: blocked on the ground truth
        row["surprise_m"] = _number(truth["surprise"])
        row["crosses_impassable"] = bool(truth["crosses_impassable"])
    return row


def point_row(name: str, kind: str, rc: Sequence[int], snapped: Mapping | None) -> dict[str, Any]:
    """A start's or demand's flat attributes: kind, pixel position and how far it was snapped (0 m if not)."""
    return {
        "name": str(name),
        "kind": kind,
        "pixel_row": int(rc[0]),
        "pixel_col": int(rc[1]),
        "snapped_m": float(snapped["moved_m"]) if snapped else 0.0,
    }
