"""MC-dropout throughput: naive T full passes of batch 1 (fp32, nn.Dropout) vs riskflow.perception.mc_dropout.

Tiles are 256² (core 192² + halo 32 a side); MP/s counts the core, i.e. mosaic
area per second; per-tile-pixel numbers count all 256² pixels. Both methods
run on the same tiles, interleaved, in the same process; medians over repeats.

    python benchmarks/bench_mc_dropout.py [--widths 32 64] [--samples 20] [--both-malloc]
                                          [--checkpoint model.pt --image image.tif]

--both-malloc reruns the script without and with
MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=100000000000 (glibc keeps freed
large blocks instead of returning them to the OS; page faults are costly here).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import rasterio
import torch
from rasterio.windows import Window

from riskflow.perception import (
    BayesianSegNet,
    inference_model,
    load_checkpoint,
    mc_dropout,
    resolve_precision,
)
from riskflow.seeding import derive_seed

TILE, HALO = 256, 32
CORE = TILE - 2 * HALO
MALLOC = {"MALLOC_MMAP_MAX_": "0", "MALLOC_TRIM_THRESHOLD_": "100000000000"}


@torch.inference_mode()
def naive(model: BayesianSegNet, image: np.ndarray, samples: int) -> dict:
    """T full forward passes of batch 1 with nn.Dropout in train mode, all probabilities kept."""
    x = torch.from_numpy(image.astype(np.float32))[None]
    p = torch.cat([torch.softmax(model(x), 1) for _ in range(samples)])[:, :, HALO:-HALO, HALO:-HALO]
    mean = p.mean(0)
    entropy = -torch.special.xlogy(mean, mean).sum(0)
    votes = torch.nn.functional.one_hot(p.argmax(1), p.shape[1]).sum(0)
    return {
        "label": votes.argmax(-1).to(torch.uint8).numpy(),
        "variance": p.var(0, unbiased=False).mean(0).numpy(),
        "entropy": entropy.numpy(),
        "mutual_info": (entropy + torch.special.xlogy(p, p).sum(1).mean(0)).numpy(),
        "confidence": mean.amax(0).numpy(),
    }


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def load_tiles(image: str | None, n: int) -> list[np.ndarray]:
    """n tiles from the top-left of a GeoTIFF (row-major), or random pixels."""
    if image is None:
        rng = np.random.default_rng(0)
        return [rng.integers(0, 256, (3, TILE, TILE), dtype=np.uint8) for _ in range(n)]
    with rasterio.open(image) as ds:
        per_row = ds.width // TILE
        return [ds.read((1, 2, 3), window=Window(i % per_row * TILE, i // per_row * TILE, TILE, TILE)) for i in range(n)]


def models(widths: list[int], classes: int, checkpoint: str | None) -> Iterator[tuple[str, BayesianSegNet]]:
    """(label, model) pairs: the checkpoint's, or untrained ones of each width with confident, disagreeing samples."""
    if checkpoint is not None:
        model, _ = load_checkpoint(checkpoint)
        yield f"checkpoint {Path(checkpoint).name} (width {model.arch['width']})", model
        return
    for width in widths:
        torch.manual_seed(0)
        model = BayesianSegNet(classes, width=width).eval()
        with torch.no_grad():
            model.classifier.weight.mul_(200)
        yield f"width {width} (untrained)", model


def run(args: argparse.Namespace) -> None:
    torch.set_num_threads(1)
    samples, chunk = args.samples, args.chunk
    images = load_tiles(args.image, args.tiles)
    core = (slice(HALO, TILE - HALO), slice(HALO, TILE - HALO))
    precision = resolve_precision("auto", "cpu")
    malloc = "on" if all(os.environ.get(k) == v for k, v in MALLOC.items()) else "off"
    print(f"torch {torch.__version__}, 1 thread, T={samples}, tile {TILE}² (core {CORE}²), chunk {chunk}, "
          f"auto precision = {precision}, malloc setting {malloc}, tiles from {args.image or 'random pixels'}")  # fmt: skip
    for label, model in models(args.widths, args.classes, args.checkpoint):
        for d in model.dropouts.values():
            d.train()  # the naive baseline: standard nn.Dropout at test time, batch norm in eval mode

        def ours(prec: str):
            prepared = inference_model(model, precision=prec)
            return lambda im: mc_dropout(prepared, im, samples, 1, chunk=chunk, precision=prec, window=core)

        methods = {"naive fp32, T passes of batch 1": lambda im: naive(model, im, samples)}
        methods |= {f"mc_dropout {prec}": ours(prec) for prec in dict.fromkeys(["fp32", precision])}
        for fn in methods.values():
            fn(images[0])  # warm-up
        times: dict[str, list[float]] = {k: [] for k in methods}
        for _ in range(args.repeats):
            for im in images:
                for name, fn in methods.items():
                    times[name].append(timed(lambda: fn(im)))
        base = statistics.median(times["naive fp32, T passes of batch 1"])
        print(f"{label}, {model.arch['num_classes']} classes:")
        for name, ts in times.items():
            t = statistics.median(ts)
            print(f"  {name:34s} {t * 1e3:8.1f} ms/tile  {CORE**2 / t / 1e6:6.3f} MP/s mosaic  "
                  f"{TILE**2 / t / 1e6:6.3f} MP/s tile pixels  ×{base / t:5.2f}")  # fmt: skip
        ref = naive(model, images[0], samples)
        seed = derive_seed(0, "infer", 0, 0)
        fp32, fast = (mc_dropout(model, images[0], samples, seed, precision=p, window=core) for p in ("fp32", precision))
        rms = float(np.sqrt(np.mean((fp32.variance - fast.variance) ** 2)))
        print(f"  check: mean variance naive {ref['variance'].mean():.2e} (other masks), mc_dropout fp32 "
              f"{fp32.variance.mean():.2e}; {precision} vs fp32, same masks: labels agree {(fp32.label == fast.label).mean():.1%}, "
              f"variance RMS difference {rms:.1e}")  # fmt: skip
        if args.reference:
            ref = mc_dropout(model, images[0], args.reference, seed + 1, precision="fp32", window=core)
            err = {p: float(np.sqrt(np.mean((s.variance - ref.variance) ** 2))) for p, s in (("fp32", fp32), (precision, fast))}
            print(f"  variance RMSE vs a T={args.reference} fp32 reference (other masks): "
                  + ", ".join(f"T={samples} {p} {e:.4f}" for p, e in err.items())
                  + f"; labels agree with it: {(fast.label == ref.label).mean():.1%} ({precision})")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--widths", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--tiles", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--classes", type=int, default=12)
    ap.add_argument("--chunk", type=int, default=4)
    ap.add_argument("--checkpoint", help="a trained model instead of untrained ones of each width")
    ap.add_argument("--image", help="an RGB GeoTIFF to cut the tiles from (default: random pixels)")
    ap.add_argument("--reference", type=int, default=0, help="also compare with a T=N fp32 estimate (0: skip)")
    ap.add_argument("--both-malloc", action="store_true", help="run without and with the malloc setting")
    args = ap.parse_args()
    if args.both_malloc:
        rest = [a for a in sys.argv[1:] if a != "--both-malloc"]
        for extra in ({}, MALLOC):
            env = {k: v for k, v in os.environ.items() if k not in MALLOC} | extra
            subprocess.run([sys.executable, __file__, *rest], env=env, check=True)
        return
    run(args)


if __name__ == "__main__":
    main()
