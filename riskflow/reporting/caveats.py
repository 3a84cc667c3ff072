"""What a run's reader must be told about the pairs that got no route: why, as the prediction shows it.

A pure function over the plan's results, for the summary (summary.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence


def no_route_causes(
    unreachable: Sequence[Mapping], candidates: Sequence[Mapping], vehicles: Sequence[str], demands: Sequence[str],
    snapped: Mapping[str, Mapping] | None = None, snapped_class: Mapping[str, str] | None = None,
) -> list[dict]:
    """The (vehicle, demand) pairs with no route at any λ, each with the cause seen in the prediction.

    unreachable: the plan's {vehicle, demand, lambda} without a path; candidates: {vehicle, demand} of the
    paths found. A vehicle that reaches no demand, or a demand no vehicle reaches, is cut off by predicted
    impassable ground; otherwise the two lie in different passable regions. snapped / snapped_class name
    points moved off predicted-impassable ground and the class they stood on.
    """
    found = {(c["vehicle"], c["demand"]) for c in candidates}
    reached_v = {v for v, _ in found}
    reached_d = {d for _, d in found}
    out = []
    for v, d in dict.fromkeys((u["vehicle"], u["demand"]) for u in unreachable):
        if (v, d) in found:
            continue
        lams = sorted(u["lambda"] for u in unreachable if (u["vehicle"], u["demand"]) == (v, d))
        if v not in reached_v and d not in reached_d:
            cause = f"no passable connection in the prediction (neither {v} nor {d} connects to any other point)"
        elif v not in reached_v:
            cause = f"{v} is cut off by predicted-impassable ground (it reaches no demand)"
        elif d not in reached_d:
            cause = f"{d} is cut off by predicted-impassable ground (no vehicle reaches it)"
        else:
            cause = f"{v} and {d} lie in different passable regions of the prediction"
        for name in (v, d):
            if snapped and name in snapped:
                on = f" ({snapped_class[name]})" if snapped_class and name in snapped_class else ""
                cause += f"; {name} stood on predicted-impassable ground{on}, snapped {snapped[name]['moved_m']:.1f} m"
        out.append({"vehicle": v, "demand": d, "lambdas": lams, "cause": cause})
    return out
