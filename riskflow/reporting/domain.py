"""What the summary tells a reader about the imagery and about fallback routes: how much of the mosaic is unlike
the training data (riskflow.perception.novelty), and which routes cross ground the prediction calls impassable.

Pure functions over the summary's dicts, for summary.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence


def domain_summary(novel: int, valid: int, threshold: float, method: str | None, warning_share: float) -> dict:
    """summary.json's "domain": the share of valid pixels whose novelty exceeds `threshold`, and whether to warn."""
    share = novel / valid if valid else 0.0
    return {"novel_share": round(share, 4), "threshold": threshold, "method": method, "warning_share": warning_share,
            "warning": share > warning_share}  # fmt: skip


def domain_markdown(domain: Mapping | None) -> list[str]:
    """summary.md's lines on the domain: the opening warning when the novel share exceeds report.novelty_warning_share,
    a one-line note when the checkpoint has no novelty statistics, else one line with the share."""
    if domain is None:
        return []
    if domain.get("novel_share") is None:
        return [f"- Novelty: {domain.get('note', 'not measured')}"]
    pct = f"{100 * domain['novel_share']:.1f}%"
    if domain.get("warning"):
        return [f"> **WARNING: this imagery is unlike the model's training data.** {pct} of the mosaic's pixels are novel "
                f"(novelty > {domain['threshold']:g}; more than the {100 * domain['warning_share']:.0f}% that warrants this "
                "warning). There the network's labels and probabilities are guesses however confident they look, and so are "
                "the routes and their P(blocked): see where in `figures/novelty.png` (and `novelty.tif`, the `novelty` layer "
                "of map.html and the MCAP record). What to do: verify routes through novel ground on the spot; label a few "
                "strokes of it and adapt the model (sparse labels and the adapt stage, where this riskflow has them); or run "
                "a model trained for this kind of imagery.", ""]  # fmt: skip
    return [f"- Novelty: {pct} of the mosaic is unlike the training data (novelty > {domain['threshold']:g}; "
            f"`figures/novelty.png`)"]  # fmt: skip


def fallback_markdown(paths: Sequence[Mapping]) -> list[str]:
    """summary.md's section on fallback routes: per route where and how much predicted-impassable ground it crosses."""
    lines = []
    for p in paths:
        f = p.get("fallback")
        if not f:
            continue
        where = f" near (x {f['at_xy'][0]:g}, y {f['at_xy'][1]:g})" if f.get("at_xy") else ""
        p_txt = f" (mean p_impassable {f['mean_p_impassable']:.2f})" if f.get("mean_p_impassable") is not None else ""
        ground = f"probable {f['crossed_class']}" if f.get("crossed_class") else "predicted-impassable ground"
        lines.append(f"- {p['demand']} from {p['vehicle']} ({p['id']}): no route on the predicted map; the best possible one "
                     f"crosses {f['impassable_m']:.1f} m of {ground}{p_txt}{where}, "
                     f"P(blocked) {100 * p['p_blocked']:.0f}%: verify before sending anyone")  # fmt: skip
    if not lines:
        return []
    return ["## Fallback routes", "", "Pairs the predicted map walls off get the cheapest route that may cross predicted-"
            "impassable ground at a price growing with its probability (planning.fallback: probable_crossing; ground the "
            "model is sure of, p ≥ planning.fallback_sure, stays a wall).", "", *lines, ""]  # fmt: skip
