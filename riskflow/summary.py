"""The responder's one-page summary of a run, as Markdown."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any


def format_lambdas(lams: Sequence[float]) -> str:
    """λ values as the page and the figures print them: "0, 100, 400"."""
    return ", ".join(f"{float(v):g}" for v in lams)


def _num(x: Any, digits: int = 4) -> str:
    """A number for the page: 4 significant digits, ∞ for inf, — for missing."""
    if x is None or math.isnan(x := float(x)):
        return "—"
    if math.isinf(x):
        return "∞" if x > 0 else "−∞"
    return f"{x:.{digits}g}"


def _pct(p: Any) -> str:
    return "—" if p is None else f"{100 * float(p):.1f}%"


def _duration(seconds: float) -> str:
    s = float(seconds)
    if s < 60:
        return f"{s:.1f} s"
    m, s = divmod(round(s), 60)
    return f"{m} min {s} s" if m < 60 else f"{m // 60} h {m % 60} min"


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _unrouted(summary: Mapping) -> list[str]:
    """The vehicle–demand pairs with no usable route at some λ, each with its cause (empty when there are none)."""
    rows = []
    for u in summary.get("unreachable") or []:
        rows.append((u["vehicle"], u["demand"], format_lambdas([u["lambda"]]),
                     "no path of finite cost: impassable cells (cost ∞ or no data) cut the demand off from the vehicle"))  # fmt: skip
    for p in summary.get("paths") or []:
        if float(p["p_blocked"]) >= 1.0:
            rows.append((p["vehicle"], p["demand"], format_lambdas(p["lambdas"]),
                         "the planned path is blocked in every MC sample (an impassable class along it in each pass)"))  # fmt: skip
    if not rows:
        return []
    out = ["## Vehicle–demand pairs without a usable route", "", "| vehicle | demand | λ | cause |", "|---|---|---|---|"]
    out += [f"| {_cell(v)} | {_cell(d)} | {lam} | {cause} |" for v, d, lam, cause in sorted(rows)]
    return out + [""]


def summary_markdown(summary: Mapping) -> str:
    """The responder's one-page summary of a run, as Markdown.

    Keys read (optional ones may be missing or None):

        name: str                                   job name
        mosaic: str (optional)                      input mosaic path
        grid: {nominal: bool, crs: str, width: int, height: int, pixel_size_m: float}
        samples: int                                MC passes T
        lambdas: list[float]
        stages: [{name: str, seconds: float}]       what ran and how long
        alphas: [{alpha: float, cvar: float, mean: float,
                  certificate: str (optional)       "optimal" / "within x% of optimal (bound b)"
                  warning: str | None (optional)    e.g. too few samples in the α tail
                  truth: float | None,              f(S) of this assignment on ground truth
                  assignment: [{vehicle: str, demand: str, path: str, lambdas: list[float],
                                p_blocked: float}]}]  P(blocked) over the MC samples, 0–1
        demands: list[str] (optional)               to list demands no vehicle serves
        unreachable: [{vehicle, demand, lambda}] (optional)   pairs the planner found no path for
        paths: [{vehicle, demand, lambdas, p_blocked}] (optional)   a path with p_blocked 1 is listed as unusable
        truth: None | {miou: float, calibration_error: float,   (ECE, 0–1)
                       surprise: [{lam: float, median: float, paths: int, blocked: int}]}
        figures: [{file: str, caption: str}]        file relative to the run folder

    Efficiencies are per cost-weighted km; surprise in metres·cost.
    """
    grid = summary["grid"]
    out = [f"# riskflow run: {summary['name']}", ""]
    if grid.get("nominal"):
        out += ["> **NOMINAL GRID — not a real location.** The mosaic has no trustworthy georeference: coordinates "
                "and distances are placeholders on a nominal pixel size. Routes are written in local metres "
                "(`paths_nominal_grid.json`, `routes.gpkg` in a local CRS, `map.html` without a basemap), never as "
                "longitude/latitude. Do not navigate by them.", ""]
    out.append(f"- Grid: {grid['width']} × {grid['height']} px, {_num(grid['pixel_size_m'])} m/px, "
               f"CRS {grid.get('crs') or 'none'}" + (" (nominal)" if grid.get("nominal") else ""))
    if summary.get("mosaic"):
        out.append(f"- Mosaic: `{summary['mosaic']}`")
    out.append(f"- MC-dropout samples T = {summary['samples']}; λ = {format_lambdas(summary['lambdas'])}")
    stages = summary.get("stages") or []
    if stages:
        total = sum(float(s["seconds"]) for s in stages)
        out.append("- Ran: " + ", ".join(f"{s['name']} {_duration(s['seconds'])}" for s in stages)
                   + f" — total {_duration(total)}")
    out += ["", "## Assignments", "",
            "Efficiency e = 1000 / cost (per cost-weighted km); f = Σ over demands of the best assigned path's e. "
            "CVaR_α is the mean of f over the worst α share of the MC samples: small α = plan for the bad case.", ""]
    demands = list(summary.get("demands") or [])
    for a in summary["alphas"]:
        line = f"### α = {_num(a['alpha'])}: CVaR {_num(a['cvar'])}, mean f {_num(a['mean'])}"
        if a.get("truth") is not None:
            line += f", on ground truth {_num(a['truth'])}"
        if a.get("certificate"):
            line += f" — {a['certificate']}"
        out += [line, ""]
        if a.get("warning"):
            out += [f"> {a['warning']}", ""]
        out += ["| vehicle | → demand | path | λ | P(blocked) |", "|---|---|---|---|---|"]
        for r in a["assignment"]:
            out.append(f"| {_cell(r['vehicle'])} | {_cell(r['demand'])} | {_cell(r['path'])} | "
                       f"{format_lambdas(r['lambdas'])} | {_pct(r.get('p_blocked'))} |")
        unserved = [d for d in demands if d not in {r["demand"] for r in a["assignment"]}]
        if unserved:
            out += ["", f"**Not served at this α:** {', '.join(unserved)}"]
        out.append("")
    out += _unrouted(summary)
    truth = summary.get("truth")
    if truth:
        out += ["## Against ground truth", "",
                f"- Segmentation mIoU {_num(truth['miou'], 3)}; calibration error (ECE) {_num(truth['calibration_error'], 3)}"]
        rows = truth.get("surprise") or []
        if rows:
            out += ["", "Surprise = ground-truth cost − predicted cost along a path (m·cost; lower is better).", "",
                    "| λ | median surprise | paths | blocked in truth |", "|---|---|---|---|"]
            out += [f"| {_num(r['lam'])} | {_num(r['median'])} | {int(r['paths'])} | {int(r['blocked'])} |" for r in rows]
        with_truth = [a for a in summary["alphas"] if a.get("truth") is not None]
        if with_truth:
            out += ["", "| α | f on ground truth | predicted CVaR | predicted mean |", "|---|---|---|---|"]
            out += [f"| {_num(a['alpha'])} | {_num(a['truth'])} | {_num(a['cvar'])} | {_num(a['mean'])} |" for a in with_truth]
        out.append("")
    figures = summary.get("figures") or []
    if figures:
        out += ["## Figures", ""] + [f"- [{_cell(f['caption'])}]({f['file']})" for f in figures] + [""]
    return "\n".join(out)
