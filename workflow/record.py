"""What each stage publishes to run.mcap, read back from its outputs in the run folder.

Publishing from the outputs (not from in-memory results) means a resumed or
fully skipped run records the same things as a fresh one.
"""

from __future__ import annotations

import json

import numpy as np
import rasterio
from affine import Affine
from matplotlib import colormaps

from riskflow.classes import palette

from .pipeline import Run, load_candidates, load_samples


def lambda_rgba(lambdas: list[float]) -> dict[float, tuple[float, float, float, float]]:
    """One colour per λ (low λ yellow → high λ purple), shared by MCAP and figures."""
    cmap = colormaps["plasma_r"]
    n = max(len(lambdas) - 1, 1)
    return {lam: tuple(float(x) for x in cmap(0.1 + 0.8 * i / n)) for i, lam in enumerate(sorted(lambdas))}


def decimated(path, max_px: int, band: int | None = 1):
    """A band read through the COG overviews at most max_px a side, and the transform of that grid."""
    with rasterio.open(path) as ds:
        f = max(1, -(-max(ds.width, ds.height) // max_px))
        h, w = max(1, ds.height // f), max(1, ds.width // f)
        a = ds.read(band, out_shape=(h, w))
        return a, ds.transform @ Affine.scale(ds.width / w, ds.height / h)


def record_stage_outputs(run: Run, stage: str) -> None:
    rec, job, max_px = run.rec, run.job, run.job.record.preview_max_px
    if not job.record.mcap:
        return
    if stage == "infer":
        rgb = decimated(run.dir.file("mosaic_preview.tif"), max_px, band=None)[0]
        rec.image("/input/mosaic", np.moveaxis(rgb, 0, -1), max_px=max_px)
        labels, t = decimated(run.dir.file("label.tif"), max_px)
        rec.label_grid("/maps/label", labels, palette(job.class_specs), t, max_px=max_px)
        for name in ("variance", "entropy", "mutual_info"):
            a, t = decimated(run.dir.file(f"{name}.tif"), max_px)
            rec.float_grid(f"/maps/{name}", a, t, max_px=max_px, field=name)
    elif stage == "cost":
        for lam in job.planning.lambdas:
            a, t = decimated(run.dir.file(run.lam_name(lam)), max_px)
            a[~np.isfinite(a)] = np.nan
            rec.float_grid(f"/maps/cost_lambda_{lam:g}".replace(".", "_"), a, t, max_px=max_px, field="cost")
    elif stage == "plan":
        plan = load_candidates(run)
        colours = lambda_rgba(job.planning.lambdas)
        lines = []
        for c in plan["candidates"]:
            x, y = run.grid.xy(c["rows"], c["cols"])
            lines.append({"id": c["id"], "xy": np.column_stack([x, y]), "rgba": colours[c["lambdas"][0]], "width": 3})
        points = []
        for kind, pts in plan["points"].items():
            for name, (r, c) in pts.items():
                x, y = run.grid.xy([r], [c])
                rgba = (0.1, 0.6, 1.0, 1.0) if kind == "vehicles" else (1.0, 0.2, 0.2, 1.0)
                points.append({"id": name, "xy": (float(x[0]), float(y[0])), "rgba": rgba, "label": name, "size": 3 * run.grid.pixel_size * 4})
        rec.scene("/plan/scene", lines, points)
        from .report import paths_feature_collection

        if run.grid.crs is not None and not run.grid.nominal:  # a nominal grid has no WGS84 position
            rec.geojson("/plan/geojson", paths_feature_collection(run, with_stats=False))
            for p in points:
                lon, lat = run.grid.lonlat([p["xy"][0]], [p["xy"][1]])
                rec.location_fix(f"/plan/fix/{p['id']}", float(lat[0]), float(lon[0]))
    elif stage == "sample":
        from riskflow.risk import cvar

        plan = load_candidates(run)
        s = load_samples(run)
        for i, c in enumerate(plan["candidates"]):
            e = s["efficiency"][i]
            rec.json(
                "/sample/path_efficiency",
                {
                    "path": c["id"], "vehicle": c["vehicle"], "demand": c["demand"], "lambdas": c["lambdas"],
                    "p_blocked": float(s["p_blocked"][i]), "mean": float(np.mean(e)),
                    "cvar": {f"{a:g}": float(cvar(e, a)) for a in job.assignment.alphas},
                    "efficiency": e.tolist(),
                },
                "riskflow.PathEfficiency",
            )
    elif stage == "assign":
        data = json.loads(run.dir.file("assignment.json").read_text())
        for r in data["alphas"]:
            rec.json("/assign/assignment", r, "riskflow.Assignment")
    elif stage == "evaluate":
        rec.json("/evaluate/report", json.loads(run.dir.file("evaluation.json").read_text()), "riskflow.Evaluation")
