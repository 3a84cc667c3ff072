"""Perception throughput side by side: checkpoints × uncertainty methods on the same real tiles, MP/s of mosaic.

    OMP_NUM_THREADS=1 python benchmarks/bench_perception.py --checkpoints OLD.pt data/dubai/model.pt \
        [--methods mc_dropout tta tta_mc_dropout] [--samples 20] [--tile 512 --halo 32]

Tiles of `--tile`² core + `--halo` a side (the Dubai job's 512 + 32 by default) are cut from a
real image (data/dubai/images/image_part_001.jpg); every (checkpoint, method) runs on every tile,
interleaved, in this process, one torch thread, the job's precision (auto: bf16 on AMX);
medians over the tiles and repeats. MP/s counts the core (mosaic area per second).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from riskflow.perception import inference_model, load_checkpoint, mc_dropout

IMAGE = Path(__file__).resolve().parents[1] / "data/dubai/images/image_part_001.jpg"


def tiles(tile: int, halo: int, count: int) -> list[np.ndarray]:
    """`count` (3, tile + 2·halo, …) windows of the image, reflect-padded where they pass its edge."""
    rgb = cv2.cvtColor(cv2.imread(str(IMAGE)), cv2.COLOR_BGR2RGB).transpose(2, 0, 1)
    size = tile + 2 * halo
    pad = np.pad(rgb, ((0, 0), (halo, size), (halo, size)), mode="reflect")
    h, w = rgb.shape[1:]
    starts = [(r, c) for r in range(0, h, tile) for c in range(0, w, tile)][:count]
    return [np.ascontiguousarray(pad[:, r : r + size, c : c + size]) for r, c in starts]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoints", nargs="+", type=Path, required=True)
    ap.add_argument("--methods", nargs="+", default=["mc_dropout"])
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--tile", type=int, default=512)
    ap.add_argument("--halo", type=int, default=32)
    ap.add_argument("--tiles", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(1)
    images = tiles(args.tile, args.halo, args.tiles)
    core = (slice(args.halo, args.halo + args.tile), slice(args.halo, args.halo + args.tile))
    runs = {}
    for path in args.checkpoints:
        model, meta = load_checkpoint(path)
        prepared = inference_model(model, "cpu", "auto")
        name = meta["arch"].get("name", "bayesian_segnet")
        params = sum(p.numel() for p in model.parameters()) / 1e6
        for method in args.methods:
            n = min(args.samples, 8) if method == "tta" else args.samples
            label = f"{name} ({params:.2f} M params, {path.name}), {method} T={n}"
            runs[label] = lambda im, m=prepared, k=n, me=method: mc_dropout(m, im, k, 1, method=me, window=core)
    for fn in runs.values():
        fn(images[0])  # warm-up
    times = {k: [] for k in runs}
    for _ in range(args.repeats):
        for im in images:
            for label, fn in runs.items():
                t0 = time.perf_counter()
                fn(im)
                times[label].append(time.perf_counter() - t0)
    print(f"torch {torch.__version__}, 1 thread, tile {args.tile}² core + {args.halo} halo, {args.tiles} real tiles "
          f"× {args.repeats} repeats, precision {prepared.inference[1]}")  # fmt: skip
    base = None
    for label, ts in times.items():
        t = statistics.median(ts)
        base = base or t
        print(f"  {label:80s} {t:7.2f} s/tile  {args.tile**2 / t / 1e6:6.3f} MP/s  ×{base / t:5.2f}")


if __name__ == "__main__":
    main()
