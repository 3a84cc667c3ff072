"""The responder's one-page summary of a run, as Markdown."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from riskflow.reporting.domain import domain_markdown, fallback_markdown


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
    fallback = {(p["vehicle"], p["demand"]) for p in summary.get("paths") or [] if p.get("fallback")}  # their own section
    causes = {(r["vehicle"], r["demand"]): r["cause"] for r in summary.get("no_route") or []}  # riskflow.reporting.caveats
    for u in summary.get("unreachable") or []:
        if (u["vehicle"], u["demand"]) in fallback:
            continue
        generic = "no path of finite cost: impassable cells (cost ∞ or no data) cut the demand off from the vehicle"
        rows.append((u["vehicle"], u["demand"], format_lambdas([u["lambda"]]), causes.get((u["vehicle"], u["demand"]), generic)))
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
        sampling: {blocking: str, samples: int, vehicle_radius_m: float, cost_mode: str, resampled_tiles: int, detour_m} (optional)
        no_route: [{vehicle, demand, lambdas, cause}] (optional)   pairs without a route at any λ, with the cause
        blocking_score: {auroc_p_blocked, truth_blocked, truth_passable, ...} | None   (evaluation)
        truth_share: {alpha: share of the best possible on ground truth} | None
        lambdas: list[float]
        stages: [{name: str, seconds: float}]       what ran and how long
        alphas: [{alpha: float, cvar: float, mean: float,
                  certificate: str (optional)       "optimal" / "within x% of optimal (bound b)"
                  warning: str | None (optional)    e.g. too few samples in the α tail
                  truth: float | None,              f(S) of this assignment on ground truth
                  tie_break: None | {tied, all_at_zero, by, solver_pick},
                  assignment: [{vehicle: str, demand: str, path: str, lambdas: list[float],
                                p_blocked: float}]}]  P(blocked) over the MC samples, 0–1
        demands: list[str] (optional)               to list demands no vehicle serves
        unreachable: [{vehicle, demand, lambda}] (optional)   pairs the planner found no path for
        paths: [{vehicle, demand, lambdas, p_blocked}] (optional)   a path with p_blocked 1 is listed as unusable
        truth: None | {miou: float, calibration_error: float,   (ECE, 0–1)
                       surprise: [{lam: float, median: float, paths: int, blocked: int}]}
        figures: [{file: str, caption: str}]        file relative to the run folder
        domain: {novel_share, threshold, method, warning_share, warning} | {novel_share: None, note} (optional)
                                                    riskflow.reporting.domain; a warning opens the page

    Efficiencies are per cost-weighted km; surprise in metres·cost.
    """
    grid = summary["grid"]
    domain = domain_markdown(summary.get("domain"))
    opening = domain if domain[:1] and domain[0].startswith(">") else []  # the warning opens the page
    out = [f"# riskflow run: {summary['name']}", "", *opening]
    if grid.get("nominal"):
        out += ["> **NOMINAL GRID — not a real location.** The mosaic has no trustworthy georeference: coordinates "
                "and distances are placeholders on a nominal pixel size. Routes are written in local metres "
                "(`paths_nominal_grid.json`, `routes.gpkg` in a local CRS, `map.html` without a basemap), never as "
                "longitude/latitude. Do not navigate by them.", ""]
    out.append(f"- Grid: {grid['width']} × {grid['height']} px, {_num(grid['pixel_size_m'])} m/px, "
               f"CRS {grid.get('crs') or 'none'}" + (" (nominal)" if grid.get("nominal") else ""))
    if summary.get("mosaic"):
        out.append(f"- Mosaic: `{summary['mosaic']}`")
    if not opening:
        out += domain
    out.append(f"- MC-dropout samples T = {summary['samples']}; λ = {format_lambdas(summary['lambdas'])}")
    sampling = summary.get("sampling")
    if sampling:
        rule = {"footprint": f"footprint (a sample blocks a route only where the vehicle of radius {_num(sampling['vehicle_radius_m'])} m "
                "cannot pass: impassable regions smaller than its footprint are dropped, the rest inflated by its radius)",
                "any_pixel": "any_pixel (a sample blocks a route at any impassable cell)",
                "probability": "probability (sample s blocks where the mean impassable probability exceeds its level u_s, by the footprint rule)",
                "detour": f"detour (where the vehicle of radius {_num(sampling['vehicle_radius_m'])} m cannot pass a sample's obstacles — "
                f"regions smaller than its footprint dropped, the rest inflated by its radius — it re-routes within "
                f"{_num(sampling.get('detour_m', 0))} m of the route at the detour's cost; blocked only if no such detour exists)",
                "probability_detour": f"probability_detour (sample s's obstacles by the probability rule — the mean impassable "
                f"probability above its level u_s — re-routed around within {_num(sampling.get('detour_m', 0))} m of the route "
                "at the detour's cost; blocked only if no such detour exists)",
                }.get(sampling["blocking"], sampling["blocking"])
        extra = f", {sampling['resampled_tiles']} tiles rerun for them" if sampling.get("resampled_tiles") else ""
        out.append(f"- Efficiency samples S = {sampling['samples']}{extra}; blocking rule {rule}; cost mode {sampling['cost_mode']}")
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
        tb = a.get("tie_break")
        if tb:
            why = ("every assignment has CVaR 0 here" if tb.get("all_at_zero") else f"{tb['tied']} assignments compared tie")
            by = {"mean": "the highest mean f", "p_blocked": "equal means, then the lowest P(blocked)",
                  "order": "equal means and P(blocked): the solver's pick", "cvar": "the highest mean f (the solver's own pick)"}
            out += ["", f"Tie: {why}; chosen by {by.get(tb['by'], tb['by'])} among the solver's answers for every α."]
        unserved = [d for d in demands if d not in {r["demand"] for r in a["assignment"]}]
        if unserved:
            out += ["", f"**Not served at this α:** {', '.join(unserved)}"]
        out.append("")
    out += fallback_markdown(summary.get("paths") or [])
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
        score = summary.get("blocking_score")
        if score:
            out.append("")
            out.append(f"- P(blocked) against the truth: AUROC {_num(score['auroc_p_blocked'], 3)} over "
                       f"{score['truth_blocked']} truth-blocked and {score['truth_passable']} truth-passable candidates "
                       "(0.5 = says nothing, 1 = separates them)"
                       + (f"; blocked in truth = no detour within the rule's bound on the truth labels (against 'crosses a "
                          f"truth-impassable cell': AUROC {_num(score['auroc_p_blocked_crosses_impassable'], 3)})"
                          if "detour" in str(score.get("rule")) and "auroc_p_blocked_crosses_impassable" in score else ""))
        with_truth = [a for a in summary["alphas"] if a.get("truth") is not None]
        if with_truth:
            share = summary.get("truth_share") or {}
            out += ["", "| α | f on ground truth | share of the best possible | predicted CVaR | predicted mean |", "|---|---|---|---|---|"]
            out += [f"| {_num(a['alpha'])} | {_num(a['truth'])} | {_pct(share.get(a['alpha']))} | {_num(a['cvar'])} | {_num(a['mean'])} |"
                    for a in with_truth]
        out.append("")
    figures = summary.get("figures") or []
    if figures:
        out += ["## Figures", ""] + [f"- [{_cell(f['caption'])}]({f['file']})" for f in figures] + [""]
    return "\n".join(out)
