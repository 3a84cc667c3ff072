"""The paper's figures: candidate paths over the mosaic, uncertainty, efficiency distributions, CVaR, surprise.

Figure functions return matplotlib Figure objects (Agg, no pyplot global state);
save_figure writes one as PNG atomically. Efficiencies are e = 1000/cost, i.e. per
cost-weighted km (cost = metres × cell cost); 0 marks a path blocked in that MC sample.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib import patheffects as pe
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from riskflow.raster import atomic_path, block_mean
from riskflow.reporting.colours import POINT_COLOURS, lambda_colours
from riskflow.reporting.summary import format_lambdas

DPI = 120
MAX_DISPLAY_PX = 1600  # longest side of a raster as drawn
EFFICIENCY_LABEL = "path efficiency e = 1000 / cost  (per cost-weighted km)"
_CASING = "white"  # path outline: visible on dark variance maps and on imagery
_OUTLINE = [pe.Stroke(linewidth=3.2, foreground=_CASING), pe.Normal()]
_TEXT_HALO = [pe.withStroke(linewidth=3, foreground="white")]

# ---------------------------------------------------------------- helpers


def save_figure(fig: Figure, path: str | os.PathLike) -> Path:
    """Write fig as a PNG at DPI dpi atomically (temp name in the same folder, then rename); clears fig."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=DPI)
    finally:
        fig.clear()
    return path


def _draw_paths(ax: Axes, paths: Sequence[Mapping], lambdas: Sequence[float]) -> list[Line2D]:
    """Draw candidate paths thin in their first λ's colour, assigned ones thick in their own `rgba` (the
    assignment palette of riskflow.reporting.colours, so two assigned routes never look alike); returns legend handles."""
    colors = lambda_colours(list(lambdas) + [lam for p in paths for lam in p["lambdas"]])
    handles: dict[str, Line2D] = {}
    for p in sorted(paths, key=lambda p: bool(p.get("assigned_alphas"))):  # assigned on top
        xy = np.asarray(p["xy"], dtype=float)
        lams = list(p["lambdas"])
        alphas = list(p.get("assigned_alphas") or [])
        color = p["rgba"] if alphas and p.get("rgba") is not None else colors[float(lams[0])]
        width = 4.5 if alphas else 1.8
        ax.plot(xy[:, 0], xy[:, 1], color=color, lw=width, solid_capstyle="round", zorder=3 if alphas else 2,
                path_effects=[pe.Stroke(linewidth=width + 2, foreground=_CASING), pe.Normal()])
        if alphas:
            label = f"{p['vehicle']}→{p['demand']}, λ = {format_lambdas(lams)} — assigned at α = {format_lambdas(alphas)}"
        else:
            label = f"candidate, λ = {format_lambdas(lams)}"
        if label not in handles:
            handles[label] = Line2D([], [], color=color, lw=width, path_effects=_OUTLINE, label=label)
    cand = sorted((h for h in handles.values() if h.get_label().startswith("candidate")), key=lambda h: h.get_label())
    return [h for h in handles.values() if not h.get_label().startswith("candidate")] + cand


def _draw_points(ax: Axes, points: Mapping[str, Mapping]) -> list[Line2D]:
    """Vehicle starts as triangles, demands as stars, each labelled; returns legend handles."""
    style = {"vehicle": dict(marker="^", color=POINT_COLOURS["vehicle"], ms=13, label="vehicle start"),
             "demand": dict(marker="*", color=POINT_COLOURS["demand"], ms=19, label="demand")}
    seen: set[str] = set()
    for name, pt in points.items():
        kind = pt["kind"]
        if kind not in style:
            raise ValueError(f"point {name!r}: kind must be 'vehicle' or 'demand', got {kind!r}")
        x, y = (float(v) for v in np.asarray(pt["xy"], dtype=float)[:2])
        s = style[kind]
        ax.plot([x], [y], ls="none", marker=s["marker"], ms=s["ms"], mfc=s["color"], mec="black", mew=1.2, zorder=5)
        ax.annotate(name, (x, y), xytext=(7, 7), textcoords="offset points", fontsize=10, fontweight="bold",
                    zorder=6, path_effects=_TEXT_HALO)
        seen.add(kind)
    return [Line2D([], [], ls="none", marker=style[k]["marker"], ms=style[k]["ms"] * 0.7, mfc=style[k]["color"],
                   mec="black", label=style[k]["label"]) for k in ("vehicle", "demand") if k in seen]


def _map_figure(extent: Sequence[float]) -> Figure:
    """A figure sized to the map's aspect, with room for the title and the legend below."""
    left, right, bottom, top = (float(v) for v in extent)
    aspect = abs(top - bottom) / abs(right - left) if right != left else 1.0
    return Figure(figsize=(10, min(14.0, max(5.0, 8.0 * aspect + 2.5))), layout="constrained")


def _scale_length(width: float) -> float:
    """A round length (1, 2 or 5 × 10^k) near a fifth of the map's width."""
    target = width / 5
    k = 10 ** np.floor(np.log10(target))
    return float(max(m * k for m in (1, 2, 5) if m * k <= target))


def _map_axes(ax: Axes, extent: Sequence[float]) -> None:
    """Limits, equal aspect, metre labels and a scale bar in the lower right corner."""
    left, right, bottom, top = (float(v) for v in extent)
    ax.set_xlim(left, right)
    ax.set_ylim(bottom, top)
    ax.set_aspect("equal")
    ax.set_xlabel("easting x (m)")
    ax.set_ylabel("northing y (m)")
    ax.ticklabel_format(useOffset=False, style="plain")
    length = _scale_length(right - left)
    bar = AnchoredSizeBar(ax.transData, length, f"{length:g} m", "lower right", pad=0.5, sep=4, color="black",
                          frameon=True, size_vertical=(top - bottom) / 150)  # fmt: skip
    bar.patch.set(alpha=0.8, facecolor="white")
    ax.add_artist(bar)


# ---------------------------------------------------------------- figures


def fig_paths(mosaic_rgb: np.ndarray, extent: Sequence[float], paths: Sequence[Mapping], points: Mapping[str, Mapping],
              lambdas: Sequence[float], title: str) -> Figure:
    """Candidate paths over the mosaic, coloured by λ; assigned paths thick; starts ▲, demands ★.

    mosaic_rgb (h, w, 3) uint8 north-up; extent (left, right, bottom, top) in world metres.
    paths: dicts with xy (n, 2) world, lambdas (a path found under several λ is drawn in the
    first λ's colour and labelled with all), vehicle, demand, assigned_alphas (may be empty).
    points: name -> {xy: (x, y), kind: "vehicle" | "demand"}.
    """
    mosaic_rgb = np.asarray(mosaic_rgb)
    if mosaic_rgb.ndim != 3 or mosaic_rgb.shape[2] != 3:
        raise ValueError(f"mosaic_rgb must be (h, w, 3), got {mosaic_rgb.shape}")
    img, ext = block_mean(mosaic_rgb, extent, MAX_DISPLAY_PX)
    fig = _map_figure(extent)
    ax = fig.add_subplot()
    ax.imshow(img, extent=ext, origin="upper", interpolation="antialiased", zorder=0)
    handles = _draw_paths(ax, paths, lambdas) + _draw_points(ax, points)
    _map_axes(ax, extent)
    fig.suptitle(title)  # the figure's own title: constrained layout keeps it inside the canvas
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize=9, frameon=False)
    return fig


def fig_variance(variance: np.ndarray, extent: Sequence[float], paths: Sequence[Mapping] | None = None,
                 points: Mapping[str, Mapping] | None = None, title: str = "Perception uncertainty") -> Figure:
    """Paper Fig. 3: the variance map Var(x) (mean over classes of Var_t[softmax]) with paths overlaid.

    NaN (nodata) is drawn grey; paths and points as in fig_paths.
    """
    variance = np.asarray(variance, dtype=np.float32)
    if variance.ndim != 2:
        raise ValueError(f"variance must be (h, w), got {variance.shape}")
    img, ext = block_mean(variance, extent, MAX_DISPLAY_PX)
    finite = img[np.isfinite(img)]
    vmax = float(np.percentile(finite, 99.5)) if finite.size else 1.0
    cmap = colormaps["gray"].with_extremes(bad="#8fbc8f")
    fig = _map_figure(extent)
    ax = fig.add_subplot()
    im = ax.imshow(img, extent=ext, origin="upper", cmap=cmap, vmin=0.0, vmax=vmax if vmax > 0 else 1.0,
                   interpolation="antialiased", zorder=0)
    cb = fig.colorbar(im, ax=ax, shrink=0.8, extend="max")
    cb.set_label("variance of softmax, mean over classes (bright = uncertain; green = no data)")
    paths = list(paths or [])
    handles = _draw_paths(ax, paths, []) + _draw_points(ax, points or {})
    _map_axes(ax, extent)
    fig.suptitle(title)  # the figure's own title: constrained layout keeps it inside the canvas
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize=9, frameon=False)
    return fig


def _blocked_pct(path: Mapping) -> str:
    e = np.asarray(path["efficiency"], dtype=float)
    return f"{100 * np.mean(e <= 0):.0f}%" if e.size else "—"


def fig_demand_efficiency(demand: str, paths: Sequence[Mapping], assigned: Mapping[float, Sequence[str]]) -> Figure:
    """Paper Figs. 6–7: for one demand, each candidate path's efficiency distribution over the MC samples.

    paths: dicts with id, vehicle, lambdas, efficiency (S,) (0 = blocked in that sample).
    A violin shows the unblocked samples, a white dot the mean over all samples, and the
    share of blocked samples is written under each path's tick. assigned maps α -> path ids chosen
    at that α (ids of other demands are ignored); chosen paths are filled orange and tagged.
    """
    fig = Figure(figsize=(max(6.0, 1.3 * len(paths) + 2.5), 5.5), layout="constrained")
    ax = fig.add_subplot()
    by_path: dict[str, list[float]] = {}
    for alpha in sorted(assigned):
        for pid in assigned[alpha]:
            by_path.setdefault(str(pid), []).append(float(alpha))
    n_samples = 0
    top = 0.0
    for i, p in enumerate(paths):
        e = np.asarray(p["efficiency"], dtype=float).ravel()
        n_samples = max(n_samples, e.size)
        ok = e[e > 0]
        chosen = by_path.get(str(p["id"]))
        color = "#f28e2b" if chosen else "#7aa6c2"
        if ok.size >= 2 and np.ptp(ok) > 0:
            parts = ax.violinplot(ok, positions=[i], widths=0.8, showextrema=True, showmedians=True)
            for body in parts["bodies"]:
                body.set(facecolor=color, edgecolor="black", alpha=0.85)
            for key in ("cbars", "cmins", "cmaxes", "cmedians"):
                parts[key].set_color("black")
        elif ok.size:
            ax.plot([i], [ok[0]], marker="_", ms=40, mew=3, color=color)
        if e.size:
            ax.plot([i], [e.mean()], "o", mfc="white", mec="black", ms=7, zorder=4)
            top = max(top, float(e.max()))
        if chosen:
            ax.annotate(f"assigned\nα = {format_lambdas(chosen)}", (i, float(ok.max()) if ok.size else 0.0), xytext=(0, 6),
                        textcoords="offset points", ha="center", va="bottom", fontsize=8, fontweight="bold")
    ax.set_xticks(range(len(paths)), [f"{p['vehicle']}\nλ = {format_lambdas(p['lambdas'])}\nblocked {_blocked_pct(p)}"
                                      for p in paths])
    ax.set_xlim(-0.7, max(len(paths), 1) - 0.3)
    ax.set_ylim(-0.05 * (top or 1.0), 1.25 * (top or 1.0))
    ax.set_xlabel("candidate path (vehicle, λ, share of MC samples where it is blocked)")
    ax.set_ylabel(EFFICIENCY_LABEL)
    ax.set_title(f"Demand {demand}: efficiency of candidate paths over {n_samples} MC samples")
    if not paths:
        ax.text(0.5, 0.5, "no candidate paths", transform=ax.transAxes, ha="center")
    # below the axes: inside them it covered the "assigned α = …" tags
    fig.legend(handles=[Line2D([], [], ls="none", marker="o", mfc="white", mec="black", label="mean (blocked = 0)"),
                        Line2D([], [], color="black", label="unblocked samples: median, range"),
                        Line2D([], [], lw=8, color="#f28e2b", label="assigned path"),
                        Line2D([], [], lw=8, color="#7aa6c2", label="not assigned")], loc="outside lower center", ncols=4,
               fontsize=8, frameon=False)  # fmt: skip
    ax.grid(axis="y", alpha=0.3)
    return fig


def fig_total_efficiency(f_by_alpha: Mapping[float, np.ndarray], cvar_by_alpha: Mapping[float, float],
                         truth_by_alpha: Mapping[float, float] | None = None) -> Figure:
    """Paper Fig. 10: distribution of the total efficiency f(S, y) of each α's assignment, CVaR_α marked.

    Every MC sample is a dot (jittered sideways) over the box of quartiles, so a cluster of bad samples (a demand
    cut off in some passes) is visible as what it is; CVaR_α, the mean of the worst α share of those samples, is
    a labelled bar right of the box. truth_by_alpha, when given, is f of the same assignment on ground truth.
    """
    alphas = sorted(float(a) for a in f_by_alpha)
    data = [np.asarray(f_by_alpha[a], dtype=float).ravel() for a in alphas]
    fig = Figure(figsize=(max(6.0, 1.6 * len(alphas) + 3), 5.8), layout="constrained")
    ax = fig.add_subplot()
    pos = np.arange(len(alphas))
    rng = np.random.default_rng(0)  # jitter only
    if alphas:
        ax.boxplot(data, positions=pos, widths=0.45, showmeans=True, showfliers=False, patch_artist=True,
                   boxprops=dict(facecolor="#c6dbef"), medianprops=dict(color="black"),
                   meanprops=dict(marker="o", mfc="white", mec="black", zorder=5))  # fmt: skip
    for i, f in enumerate(data):
        ax.scatter(i + rng.uniform(-0.16, 0.16, f.size), f, s=12, color="#555555", alpha=0.55, lw=0, zorder=4)
        c = float(cvar_by_alpha[alphas[i]])
        ax.plot([i + 0.25, i + 0.45], [c, c], color="#d62728", lw=3, zorder=5)
        ax.annotate(f"{c:.3g}", (i + 0.45, c), xytext=(3, 0), textcoords="offset points", va="center", fontsize=8, color="#d62728")
    n = max((f.size for f in data), default=0)
    handles = [Line2D([], [], ls="none", marker="o", ms=4, color="#555555", label=f"one MC sample (n = {n})"),
               Line2D([], [], color="black", label="median, box = quartiles, whiskers 1.5 IQR"),
               Line2D([], [], ls="none", marker="o", mfc="white", mec="black", label="mean"),
               Line2D([], [], color="#d62728", lw=3, label="CVaR_α (mean of the worst α share of samples)")]  # fmt: skip
    if truth_by_alpha:
        tpos = [i for i, a in enumerate(alphas) if a in truth_by_alpha]
        ax.plot([i - 0.35 for i in tpos], [truth_by_alpha[alphas[i]] for i in tpos], ls="none", marker="X", ms=11,
                color="#2ca02c", mec="black", zorder=5)  # fmt: skip
        handles.append(Line2D([], [], ls="none", marker="X", color="#2ca02c", mec="black", label="measured on ground truth"))
    ax.set_xticks(pos, [f"α = {a:g}" for a in alphas])
    ax.set_xlim(-0.7, max(len(alphas), 1) - 0.2)
    ax.set_xlabel("risk level α (small = risk-averse, 1 = risk-neutral mean)")
    ax.set_ylabel("total efficiency f(S, y) = Σ_demands max e  (per cost-weighted km)")
    ax.set_title("Total efficiency of the assignment chosen at each α")
    fig.legend(handles=handles, fontsize=8, loc="outside lower center", ncols=3, frameon=False)
    ax.grid(axis="y", alpha=0.3)
    return fig


def fig_surprise(rows: Sequence[Mapping]) -> Figure:
    """Paper Fig. 9: surprise (truth cost − predicted cost, m·cost) per path against λ.

    rows: dicts with lam, surprise, vehicle, demand. Surprise +inf (path blocked in the
    ground truth) is drawn as a red ▲ above the plot with a count; NaN or −inf raise.
    """
    lams = sorted({float(r["lam"]) for r in rows})
    fig = Figure(figsize=(max(6.0, 1.2 * len(lams) + 3), 5.5), layout="constrained")
    ax = fig.add_subplot()
    rng = np.random.default_rng(0)  # jitter only
    finite_all = [float(r["surprise"]) for r in rows if np.isfinite(float(r["surprise"]))]
    hi = max(finite_all, default=1.0)
    lo = min(finite_all + [0.0])
    span = (hi - lo) or 1.0
    top_y = hi + 0.12 * span
    for i, lam in enumerate(lams):
        vals = np.array([float(r["surprise"]) for r in rows if float(r["lam"]) == lam])
        if np.isnan(vals).any() or np.isneginf(vals).any():
            raise ValueError(f"surprise at λ = {lam:g} must be finite or +inf (blocked in ground truth)")
        fin = vals[np.isfinite(vals)]
        ax.scatter(i + rng.uniform(-0.12, 0.12, fin.size), fin, s=30, color="#1f77b4", alpha=0.75, edgecolor="black",
                   lw=0.5, zorder=3)
        if fin.size:
            ax.plot([i - 0.3, i + 0.3], [np.median(fin)] * 2, color="black", lw=3, zorder=4)
        blocked = int(np.isposinf(vals).sum())
        if blocked:
            ax.plot([i], [top_y], marker="^", ms=12, color="#d62728", mec="black", zorder=4)
            ax.annotate(f"{blocked} of {vals.size}", (i, top_y), xytext=(10, 0), textcoords="offset points", va="center",
                        fontsize=8, color="#d62728")  # fmt: skip
    ax.axhline(0, color="grey", lw=1, ls="--")
    # +inf has no height: blocked paths sit in their own labelled band above a separator, not at a made-up value
    ax.axhline(hi + 0.06 * span, color="#d62728", lw=0.8, ls=":")
    ax.set_ylim(lo - 0.08 * span, top_y + 0.06 * span)
    ticks = [t for t in ax.get_yticks() if lo - 0.08 * span <= t <= hi + 0.03 * span]
    ax.set_yticks([*ticks, top_y], [f"{t:g}" for t in ticks] + ["blocked\n(∞)"])
    ax.set_xticks(range(len(lams)), [f"{v:g}" for v in lams])
    ax.set_xlim(-0.6, max(len(lams), 1) - 0.4)
    ax.set_xlabel("λ (weight of perception variance in the cost)")
    ax.set_ylabel("surprise = truth cost − predicted cost  (m · cost)")
    ax.set_title("Surprise of candidate paths against λ (lower is better)")
    fig.legend(handles=[Line2D([], [], ls="none", marker="o", color="#1f77b4", mec="black", label="one path"),
                       Line2D([], [], color="black", lw=3, label="median per λ"),
                       Line2D([], [], ls="none", marker="^", color="#d62728", mec="black",
                              label="blocked in ground truth (count of paths)")], fontsize=8, loc="outside lower center",
               ncols=3, frameon=False)
    ax.grid(axis="y", alpha=0.3)
    return fig


def fig_class_xent(names: Sequence[str], xent: Sequence[float], train_pixels: Sequence[int]) -> Figure:
    """Paper Fig. 4: per-class mean cross-entropy (nats, over the T samples) against training pixel count.

    Classes with NaN xent (no test pixels) are listed in a note; a class with 0 training
    pixels is drawn at 1 on the log axis and labelled "(0 px)".
    """
    if not (len(names) == len(xent) == len(train_pixels)):
        raise ValueError(f"names, xent and train_pixels differ in length: {len(names)}, {len(xent)}, {len(train_pixels)}")
    fig = Figure(figsize=(7.5, 5.5), layout="constrained")
    ax = fig.add_subplot()
    missing = []
    for name, x, n in zip(names, xent, train_pixels):
        x, n = float(x), int(n)
        if not np.isfinite(x):
            missing.append(name)
            continue
        ax.scatter([max(n, 1)], [x], s=45, color="#1f77b4", edgecolor="black", zorder=3)
        ax.annotate(name if n > 0 else f"{name} (0 px)", (max(n, 1), x), xytext=(6, 4), textcoords="offset points",
                    fontsize=9)
    ax.set_xscale("log")
    ax.margins(x=0.15, y=0.12)
    ax.set_xlabel("training pixels of the class (log scale)")
    ax.set_ylabel("mean cross-entropy on test pixels (nats)")
    ax.set_title("Per-class cross-entropy against training data")
    if missing:
        ax.text(0.01, 0.01, "no test pixels: " + ", ".join(missing), transform=ax.transAxes, fontsize=8, va="bottom")
    ax.grid(alpha=0.3, which="both")
    return fig
