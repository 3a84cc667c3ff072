"""Peak memory and throughput of `riskflow run` against mosaic size; 1 worker vs 2; resume vs full run.

Each measurement runs the real command in a child process on a synthetic scene
(made once and cached under outputs/bench/) with one fixed planning scenario
(three vehicles, two demands in the top-left 1.5 km², so only the mosaic
grows), and reads the child's peak RSS from the kernel (getrusage of the
waited-for child, the same number /usr/bin/time -v prints).

    python benchmarks/bench_scale.py sizes 2048 8192 16384   # peak RSS and MP/s per size
    python benchmarks/bench_scale.py workers 2048            # LocalCluster of 1 vs 2 workers
    python benchmarks/bench_scale.py resume 2048             # killed at 50% of inference, resumed, vs full
    python benchmarks/bench_scale.py spread 16384            # 10 vehicles, 5 demands over the whole mosaic
    python benchmarks/bench_scale.py dubai 8192              # the Dubai model and settings on a mirrored Dubai image

`dubai` runs configs/dubai.yaml's model, inference, classes, points, planning and assignment on
data/dubai/images/image_part_001.jpg mirrored out to N² (bench_infer_stage.mosaic; no ground truth), and
prints CPU s (the child's user + system) beside wall and each stage's seconds from the manifest.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "outputs" / "bench"
DEMO = yaml.safe_load((ROOT / "configs" / "demo.yaml").read_text())
SAMPLES = int(os.environ.get("BENCH_SAMPLES", "8"))


def scene(size: int) -> Path:
    folder = BENCH / f"scene_{size}"
    if not (folder / "labels.tif").exists():
        subprocess.run([sys.executable, "-m", "workflow.cli", "synth", "--size", str(size), "--seed", "7", "--shift", "--out", str(folder)], check=True)
    return folder


def job(size: int, name: str, **override) -> Path:
    folder = scene(size)
    j = {
        **{k: DEMO[k] for k in ("classes", "planning", "assignment", "record")},
        "name": name,
        "seed": 0,
        "input": {"mosaic": str(folder / "image.tif"), "labels": str(folder / "labels.tif")},
        "model": {"checkpoint": str(ROOT / "data/demo/model.pt")},
        "inference": {"tile": 256, "halo": 32, "samples": SAMPLES},
        "points": {"frame": "pixel", "snap_radius_m": 10,
                   "vehicles": {"v1": [40, 40], "v2": [1400, 60], "v3": [60, 1400]},
                   "demands": {"d1": [1450, 1450], "d2": [700, 1200]}},
        "output": str(BENCH / name),
        **override,
    }
    path = BENCH / f"{name}.yaml"
    path.write_text(yaml.safe_dump(j, sort_keys=False))
    return path


def measure(args: list[str], *, kill_at: float | None = None, tiles: Path | None = None, total: int = 0) -> dict:
    """Run the CLI in a child; return wall time and its peak RSS (optionally SIGKILL it at a fraction of tiles)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "workflow.cli", *args], stdout=subprocess.DEVNULL)
    if kill_at is not None:
        while proc.poll() is None and len(list(tiles.glob("*.npz"))) < kill_at * total:
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    _, status, usage = os.wait4(proc.pid, 0)
    return {"seconds": time.perf_counter() - t0, "cpu_s": usage.ru_utime + usage.ru_stime, "peak_rss_mb": usage.ru_maxrss / 1024, "status": status}


def sizes(values: list[int]) -> None:
    print(f"T = {SAMPLES}, tile 256 + halo 32, threads scheduler, fixed scenario of 3 vehicles and 2 demands")
    print(f"{'size':>7} {'MP':>7} {'wall s':>8} {'infer s':>8} {'MP/s':>7} {'cost s':>7} {'plan s':>7} {'report s':>8} {'peak RSS MB':>12}"
          "  driver peak so far at the end of each stage (manifest peak_rss_mb)")
    for n in values:
        path = job(n, f"scale_{n}")
        r = measure(["run", str(path), "--quiet", "--force"])
        stages = json.loads((BENCH / f"scale_{n}" / "manifest.json").read_text())["stages"]
        mp = n * n / 1e6
        peaks = " ".join(f"{k} {v['peak_rss_mb']:.0f}" for k, v in stages.items() if "peak_rss_mb" in v)
        print(f"{n:>7} {mp:>7.1f} {r['seconds']:>8.1f} {stages['infer']['seconds']:>8.1f} "
              f"{mp / stages['infer']['seconds']:>7.3f} {stages['cost']['seconds']:>7.1f} {stages['plan']['seconds']:>7.1f} "
              f"{stages['report']['seconds']:>8.1f} {r['peak_rss_mb']:>12.0f}  {peaks}", flush=True)


def spread_points(n: int, k: int, rng) -> list[list[int]]:
    """k pixels uniformly over the scene's labels, redrawn where the class is impassable (cost inf)."""
    import rasterio
    from rasterio.windows import Window

    bad = {i for i, c in enumerate(DEMO["classes"]) if float(c["cost"]) == float("inf")}
    pts = []
    with rasterio.open(scene(n) / "labels.tif") as ds:
        while len(pts) < k:
            r, c = (int(v) for v in rng.integers(0, n, 2))
            if int(ds.read(1, window=Window(c, r, 1, 1))[0, 0]) not in bad:
                pts.append([r, c])
    return pts


def spread(values: list[int]) -> None:
    """The whole `riskflow run` with N = 10 vehicles and M = 5 demands spread over the whole mosaic (issue 18b)."""
    import numpy as np

    for n in values:
        rng = np.random.default_rng(1)
        pts = {"frame": "pixel", "snap_radius_m": 10,
               "vehicles": {f"v{i}": p for i, p in enumerate(spread_points(n, 10, rng))},
               "demands": {f"d{j}": p for j, p in enumerate(spread_points(n, 5, rng))}}
        r = measure(["run", str(job(n, f"spread_{n}", points=pts)), "--quiet", "--force"])
        stages = json.loads((BENCH / f"spread_{n}" / "manifest.json").read_text())["stages"]
        print(f"{n}², N=10 M=5 spread, K={len(DEMO['planning']['lambdas'])}: wall {r['seconds']:.1f} s, peak RSS "
              f"{r['peak_rss_mb']:.0f} MB; " + ", ".join(f"{k} {v['seconds']:.1f} s" for k, v in stages.items()), flush=True)


def workers(values: list[int]) -> None:
    n = values[0]
    print(f"{n}², T = {SAMPLES}: LocalCluster workers (1 thread each), inference stage only")
    for w in (1, 2):
        path = job(n, f"workers_{w}", scheduler={"local_cluster": {"workers": w, "threads_per_worker": 1}})
        r = measure(["infer", str(path), "--quiet", "--force"])
        s = json.loads((BENCH / f"workers_{w}" / "manifest.json").read_text())["stages"]["infer"]
        print(f"workers {w}: infer {s['seconds']:.1f} s, {n * n / 1e6 / s['seconds']:.3f} MP/s, peak RSS (driver) {r['peak_rss_mb']:.0f} MB")


def resume(values: list[int]) -> None:
    n = values[0]
    total = (-(-n // 256)) ** 2
    full = measure(["run", str(job(n, "resume_full")), "--quiet", "--force"])
    path = job(n, "resume_killed")
    shutil.rmtree(BENCH / "resume_killed", ignore_errors=True)
    killed = measure(["run", str(path), "--quiet"], kill_at=0.5, tiles=BENCH / "resume_killed" / "tiles", total=total)
    resumed = measure(["run", str(path), "--quiet"])
    full_infer = json.loads((BENCH / "resume_full" / "manifest.json").read_text())["stages"]["infer"]
    info = json.loads((BENCH / "resume_killed" / "manifest.json").read_text())["stages"]["infer"]
    print(f"{n}², T = {SAMPLES}, {total} tiles: full run {full['seconds']:.1f} s (infer stage {full_infer['seconds']:.1f} s); "
          f"killed at 50% after {killed['seconds']:.1f} s; resume {resumed['seconds']:.1f} s (infer stage {info['seconds']:.1f} s, "
          f"{info['tiles_resumed']} tiles reused, {info['tiles_computed']} computed); "
          f"resume / full = {resumed['seconds'] / full['seconds']:.2f} (infer stage {info['seconds'] / full_infer['seconds']:.2f})")


def dubai(values: list[int]) -> None:
    from bench_infer_stage import mosaic  # the same mirrored Dubai mosaic

    base = yaml.safe_load((ROOT / "configs/dubai.yaml").read_text())
    inf = base["inference"]
    print(f"Dubai model and settings ({inf}), threads scheduler; wall, CPU s (user + system of the child), per stage s, peak RSS")
    for n in values:
        name = f"dubai_scale_{n}"
        j = {**{k: base[k] for k in ("seed", "inference", "classes", "points", "planning", "assignment", "scheduler")},
             "name": name, "input": {"mosaic": str(mosaic(n, BENCH / f"dubai_{n}")), "nominal_grid": base["input"]["nominal_grid"]},
             "model": {**base["model"], "checkpoint": str(ROOT / "data/dubai/model.pt")}, "output": str(BENCH / name)}  # fmt: skip
        path = BENCH / f"{name}.yaml"
        path.write_text(yaml.safe_dump(j, sort_keys=False))
        r = measure(["run", str(path), "--quiet", "--force"])
        stages = json.loads((BENCH / name / "manifest.json").read_text())["stages"]
        per = " ".join(f"{k} {v['seconds']:.1f}" for k, v in stages.items() if "seconds" in v)
        print(f"{n}²: {n * n / 1e6:.1f} MP, {stages['infer'].get('tiles')} tiles; wall {r['seconds']:.1f} s, CPU {r['cpu_s']:.1f} s, "
              f"peak RSS {r['peak_rss_mb']:.0f} MB, exit {r['status']}; stages (s): {per}", flush=True)  # fmt: skip


if __name__ == "__main__":
    mode, *rest = sys.argv[1:]
    {"sizes": sizes, "workers": workers, "resume": resume, "spread": spread, "dubai": dubai}[mode]([int(v) for v in rest])
