"""`riskflow infer` with the Dubai settings against a naive PyTorch loop over the same tiles, side by side, CPU s.

    python benchmarks/bench_infer_stage.py [--size 1536] [--rounds 2] [--scheduler threads|synchronous]

The mosaic: data/dubai/images/image_part_001.jpg mirrored out to --size² (a plain TIFF on the job's nominal
grid), under outputs/bench/dubai_<size>/. riskflow: `python -m workflow.cli infer` of configs/dubai.yaml pointed
at it (labels and points dropped; U-Net, TTA T = 8, 512² tiles + 32 halo, colour adaptation), in a child
process, start-up, colour statistics and stitching included; its CPU s are the child's user + system time.
naive: in this process, one torch thread, the same tiles read the same way with the same colour table, the
checkpoint's network unprepared (fp32, NCHW, batch norm unfolded), batch 1, the 8 views one after another,
softmax of the logits / the stored temperature, mean, labels as the mode of the views. Rounds alternate naive / riskflow; medians. The first round
also compares the outputs: riskflow's confidence.tif against the naive mean probabilities' maximum, label.tif
against the naive labels.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import rasterio
import torch
import yaml

from riskflow.perception import apply_lut, load_checkpoint, stored_temperature, unview, view
from riskflow.raster import tile_grid
from workflow.infer import colour_table, read_window
from workflow.job import load_job

ROOT = Path(__file__).resolve().parents[1]
JOB = ROOT / "configs/dubai.yaml"


def mosaic(size: int, folder: Path) -> Path:
    path = folder / "mosaic.tif"
    if not path.exists():
        rgb = cv2.cvtColor(cv2.imread(str(ROOT / "data/dubai/images/image_part_001.jpg")), cv2.COLOR_BGR2RGB)
        reps = -(-size // min(rgb.shape[:2]))
        big = np.pad(rgb, ((0, reps * rgb.shape[0]), (0, reps * rgb.shape[1]), (0, 0)), mode="symmetric")[:size, :size]
        folder.mkdir(parents=True, exist_ok=True)
        with rasterio.open(path, "w", driver="GTiff", width=size, height=size, count=3, dtype="uint8", tiled=True) as ds:
            ds.write(big.transpose(2, 0, 1))
    return path


def job_file(image: Path, folder: Path, scheduler: str) -> Path:
    job = yaml.safe_load(JOB.read_text())
    job["scheduler"] = scheduler
    job["input"] = {"mosaic": str(image), "nominal_grid": job["input"]["nominal_grid"]}
    job["model"]["checkpoint"] = str((JOB.parent / job["model"]["checkpoint"]).resolve())
    job["output"] = str(folder / "run")
    path = folder / "job.yaml"
    path.write_text(yaml.safe_dump(job))
    return path


@torch.inference_mode()
def naive(job_path: Path, image: Path) -> tuple[int, np.ndarray, np.ndarray]:
    """(tiles, naive label, naive confidence) over the whole mosaic."""
    job = load_job(job_path)
    model, meta = load_checkpoint(job.model.checkpoint)
    model.eval()
    inf = job.inference
    temperature = stored_temperature(meta, inf.uncertainty)  # as riskflow divides the logits by it
    with rasterio.open(image) as ds:
        h, w = ds.height, ds.width
    lut = np.asarray(colour_table(str(image), None, h, w, job.inference.colour_reference(meta), inf.adapt_weight), np.uint8)
    label, conf = np.zeros((h, w), np.uint8), np.zeros((h, w), np.float32)
    tiles = tile_grid(h, w, inf.tile, inf.halo)
    for t in tiles:
        pixels, valid = read_window(str(image), t.read)
        seen = np.where(valid, apply_lut(pixels, lut), pixels)
        x = torch.from_numpy(seen.astype(np.float32))[None]
        p = torch.stack([torch.softmax(unview(model(view(x, d)), d) / temperature, 1)[0] for d in range(inf.samples)])
        rs, cs = t.crop
        p = p[:, :, rs, cs]
        votes = torch.stack([(p.argmax(1) == c).sum(0) for c in range(p.shape[1])])
        r0, c0 = int(t.core.row_off), int(t.core.col_off)
        r1, c1 = r0 + int(t.core.height), c0 + int(t.core.width)
        label[r0:r1, c0:c1] = votes.argmax(0).numpy()
        conf[r0:r1, c0:c1] = p.mean(0).amax(0).numpy()
    return len(tiles), label, conf


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1536)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--scheduler", default="threads", choices=["threads", "synchronous"],
                    help="riskflow's scheduler: threads (the job's, both cores) or synchronous (one thread, as the naive loop)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    folder = ROOT / "outputs/bench" / f"dubai_{args.size}"
    image = mosaic(args.size, folder)
    job_path = job_file(image, folder, args.scheduler)
    times = {"naive": [], "riskflow infer": []}
    walls = {"naive": [], "riskflow infer": []}
    for r in range(args.rounds):
        t0, c0 = time.perf_counter(), time.process_time()
        n_tiles, label, conf = naive(job_path, image)
        times["naive"].append(time.process_time() - c0)
        walls["naive"].append(time.perf_counter() - t0)
        shutil.rmtree(folder / "run", ignore_errors=True)
        t0, c0 = time.perf_counter(), children_cpu()
        subprocess.run([sys.executable, "-m", "workflow.cli", "infer", str(job_path)], check=True, env={**os.environ, "TQDM_DISABLE": "1"}, stdout=subprocess.DEVNULL)
        times["riskflow infer"].append(children_cpu() - c0)
        walls["riskflow infer"].append(time.perf_counter() - t0)
        if r == 0:
            with rasterio.open(folder / "run/label.tif") as a, rasterio.open(folder / "run/confidence.tif") as b:
                same = float((a.read(1) == label).mean())
                diff = float(np.abs(b.read(1) - conf).max())
    print(f"{args.size}² mosaic, {n_tiles} tiles of 512² + 32 halo, TTA T = 8; {args.rounds} rounds, medians; "
          f"riskflow infer: label identical on {same:.5%} of pixels, confidence within {diff:.2e} of the naive loop's")  # fmt: skip
    base = statistics.median(times["naive"])
    for k in times:
        c, w = statistics.median(times[k]), statistics.median(walls[k])
        print(f"  {k:15s} CPU {c:7.1f} s ({c / n_tiles:5.2f} s a tile)  wall {w:7.1f} s   ×{base / c:4.2f} vs naive (CPU)")


if __name__ == "__main__":
    main()
