"""The plan stage's searches against map side: M·K exact searches reading tiled cost rasters.

For each side n: three cost rasters (λ ∈ {0, 10, 50}) written as tiled, deflate-compressed
float32 GeoTIFFs with 512² blocks (what the cost stage's COGs are, minus overviews), made
synthetically — label cost 1 + 2·(smooth field), blob obstacles (≈ 8 %), + λ·Var with Var a
smooth field in [0, 0.1] (bench_planning's field family; the smooth fields are drawn on a
coarse grid and interpolated, so a 16384² map is made in window strips, never whole) — then
N = 10 starts and M = 5 demands spread uniformly over the whole map (redrawn until passable),
and the M·K searches of least_cost.search_demand_cog run in a child process under
/usr/bin/time -v, on dask's threads scheduler (2 threads: the kernel releases the GIL) and
serially. Prints wall and CPU time, peak RSS, cells settled and tiles read.

Usage: python benchmarks/bench_plan_scale.py --sizes 2048 4096 8192 16384 [--dir /tmp/plan-scale]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import rasterio
from rasterio.transform import from_origin
from rasterio.windows import Window

LAMBDAS = (0.0, 10.0, 50.0)
STRIP = 512


def coarse_field(rng: np.random.Generator, cells: int) -> np.ndarray:
    f = rng.standard_normal((cells + 3, cells + 3))
    return (f - f.mean()) / f.std()


def sample(field: np.ndarray, n: int, r0: int, h: int) -> np.ndarray:
    """The coarse field cubic-interpolated (OpenCV remap) at rows r0..r0+h of an n × n map."""
    scale = (field.shape[0] - 3) / n
    ys = (1 + (np.arange(r0, r0 + h) + 0.5) * scale).astype(np.float32)
    xs = (1 + (np.arange(n) + 0.5) * scale).astype(np.float32)
    mx, my = np.broadcast_to(xs, (h, n)), np.broadcast_to(ys[:, None], (h, n))
    return cv2.remap(field.astype(np.float32), np.ascontiguousarray(mx), np.ascontiguousarray(my), cv2.INTER_CUBIC)


def make_rasters(n: int, out: Path, lambdas=LAMBDAS, seed: int = 0) -> list[Path]:
    rng = np.random.default_rng(seed)
    label_f, blob_f, var_f = coarse_field(rng, 100), coarse_field(rng, 50), coarse_field(rng, 50)
    paths = [out / f"cost_{n}_lam{lam:g}.tif" for lam in lambdas]
    if all(p.exists() for p in paths):
        return paths
    profile = dict(driver="GTiff", height=n, width=n, count=1, dtype="float32", tiled=True, blockxsize=512,
                   blockysize=512, compress="deflate", predictor=3, bigtiff="IF_SAFER",
                   transform=from_origin(0, n * 0.5, 0.5, 0.5), crs="EPSG:32640")
    dsts = [rasterio.open(p.with_suffix(".part"), "w", **profile) for p in paths]
    for r0 in range(0, n, STRIP):
        h = min(STRIP, n - r0)
        label = 1 + 2 / (1 + np.exp(-1.5 * sample(label_f, n, r0, h)))  # 1–3, smooth
        label[sample(blob_f, n, r0, h) > 1.4] = np.inf  # blob obstacles
        var = 0.1 / (1 + np.exp(-1.5 * sample(var_f, n, r0, h)))
        for lam, dst in zip(lambdas, dsts):
            dst.write((label + lam * var).astype(np.float32)[None], window=Window(0, r0, n, h))
    for p, dst in zip(paths, dsts):
        dst.close()
        p.with_suffix(".part").rename(p)
    return paths


def spread_points(path: Path, k: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    """k passable pixels uniformly over the raster (redrawn where the draw is impassable)."""
    pts = []
    with rasterio.open(path) as ds:
        while len(pts) < k:
            r, c = (int(v) for v in rng.integers(0, ds.height, 2))
            if np.isfinite(ds.read(1, window=Window(c, r, 1, 1))[0, 0]):
                pts.append((r, c))
    return pts


def run_searches(spec: str) -> None:
    """Child: the M·K searches of one size on one scheduler; prints one JSON line."""
    import dask

    from riskflow.planning import search_demand_cog

    a = json.loads(spec)
    os.environ.setdefault("GDAL_CACHEMAX", "128")  # what `riskflow` sets (workflow/cli.py)
    starts = {f"v{i}": tuple(p) for i, p in enumerate(a["starts"])}
    stats = []

    def one(path, d):
        st = {}
        res = search_demand_cog(path, (a["n"], a["n"]), tuple(d), starts, 1.0, a["memory_mb"], stats=st)
        stats.append(st)
        return {k: None if p is None else p.cost for k, p in res.items()}

    tasks = [dask.delayed(one)(p, d) for p in a["paths"] for d in a["demands"]]
    t0 = time.perf_counter()
    costs = dask.compute(*tasks, scheduler=a["scheduler"], num_workers=2)
    wall = time.perf_counter() - t0
    print(json.dumps({"wall_s": wall, "settled": sum(s["settled"] for s in stats),
                      "tiles_read": sum(s["tiles_read"] for s in stats),
                      "tiles_resident_max": max(s["tiles_resident_max"] for s in stats), "costs": costs}))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[2048, 4096])
    ap.add_argument("--dir", type=Path, default=Path("/tmp/plan-scale"))
    ap.add_argument("--schedulers", nargs="+", default=["threads", "synchronous"])
    ap.add_argument("--memory-mb", type=float, default=1024)
    ap.add_argument("--lambdas", type=float, nargs="+", default=list(LAMBDAS), help="a subset: fewer searches")
    ap.add_argument("--demands", type=int, default=5, help="search from the first this many of the 5 demands")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        return run_searches(a.child)
    a.dir.mkdir(parents=True, exist_ok=True)
    for n in a.sizes:
        t0 = time.perf_counter()
        paths = make_rasters(n, a.dir, a.lambdas)
        t_make = time.perf_counter() - t0
        rng = np.random.default_rng(1)
        starts, demands = spread_points(paths[0], 10, rng), spread_points(paths[0], 5, rng)[: a.demands]
        found = None
        for sched in a.schedulers:
            spec = json.dumps({"n": n, "paths": [str(p) for p in paths], "starts": starts, "demands": demands,
                               "scheduler": sched, "memory_mb": a.memory_mb})
            p = subprocess.run(["/usr/bin/time", "-v", sys.executable, __file__, "--child", spec],
                               capture_output=True, text=True, check=True)
            res = json.loads(p.stdout.strip().splitlines()[-1])
            rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr).group(1)) / 1024
            cpu = sum(float(re.search(rf"{k} time \(seconds\): ([\d.]+)", p.stderr).group(1)) for k in ("User", "System"))
            if found is not None:
                assert res["costs"] == found, "schedulers disagree"
            found = res["costs"]
            n_paths = sum(c is not None for r in res["costs"] for c in r.values())
            k = len(demands) * len(paths)
            print(f"{n}²: M·K={k} searches (λ {a.lambdas}), N=10 spread, {sched}: {res['wall_s']:.1f} s wall "
                  f"({cpu:.1f} CPU s for the whole child), "
                  f"peak RSS {rss:.0f} MB, settled {res['settled'] / k / n / n:.0%} of the map per search, tiles "
                  f"read {res['tiles_read']}, most resident {res['tiles_resident_max']}; {n_paths}/{10 * k} paths "
                  f"(rasters made in {t_make:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
