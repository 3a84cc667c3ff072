"""Perception side by side per shipped model: naive PyTorch loop, fp32, bf16 and the chosen (auto) path.

    python benchmarks/bench_perception.py [--tiles 2] [--repeats 2] [--threads 1] [--models dubai demo]

Each shipped model runs at its job's settings on real tiles cut from data/dubai/images/image_part_001.jpg:
  dubai: data/dubai/model.pt (EfficientNet-Lite0 U-Net), TTA T = 8, 512² core + 32 halo (configs/dubai.yaml);
  demo:  data/demo/model.pt (Bayesian SegNet), MC dropout T = 20, 256² core + 32 halo (configs/demo.yaml).
Paths, in one process, interleaved tile by tile, medians over tiles × repeats, CPU seconds (process_time)
beside wall, torch.set_num_threads(--threads):
  naive — plain PyTorch: the checkpoint's network unprepared (fp32, NCHW, batch norm not folded), batch 1,
          one full forward per pass (the 8 flip/rotation views undone on the output, or nn.Dropout in train
          mode), softmax, mean over the passes, cropped to the core;
  fp32, auto — riskflow.perception.mc_dropout on the prepared network (inference_model) in that precision;
  bf16 — the same forced to bf16; where the CPU has no native bf16 it is emulated (≈ 10× slower), so it is
          timed for one pass and scaled by T (marked "1 pass × T").
GFLOP/s = FlopCounter's FLOPs of the passes a tile needs (one full forward of the tile × T; the real paths do
less: encoder once under MC dropout) / CPU seconds. The CPU model and the probe's timings are printed.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from riskflow.perception import (
    inference_model,
    load_checkpoint,
    mc_dropout,
    native_bf16,
    probe_key,
    probe_timings,
    unview,
    view,
)

ROOT = Path(__file__).resolve().parents[1]
IMAGE = ROOT / "data/dubai/images/image_part_001.jpg"
MODELS = {  # name -> (checkpoint, method, T, tile core, halo): each job's own settings
    "dubai": ("data/dubai/model.pt", "tta", 8, 512, 32),
    "demo": ("data/demo/model.pt", "mc_dropout", 20, 256, 32),
}


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"


def tiles(tile: int, halo: int, count: int) -> list[np.ndarray]:
    """`count` (3, tile + 2·halo, …) windows of the image, reflect-padded where they pass its edge."""
    rgb = cv2.cvtColor(cv2.imread(str(IMAGE)), cv2.COLOR_BGR2RGB).transpose(2, 0, 1)
    size = tile + 2 * halo
    pad = np.pad(rgb, ((0, 0), (halo, size), (halo, size)), mode="reflect")
    h, w = rgb.shape[1:]
    starts = [(r, c) for r in range(0, h, tile) for c in range(0, w, tile)][:count]
    return [np.ascontiguousarray(pad[:, r : r + size, c : c + size]) for r, c in starts]


@torch.inference_mode()
def naive(model, image: np.ndarray, method: str, samples: int, core: tuple[slice, slice]) -> torch.Tensor:
    """Mean softmax over the core from T plain forward passes of batch 1 (see the module docstring)."""
    x = torch.from_numpy(image.astype(np.float32))[None]
    model.eval()
    if method == "mc_dropout":
        for mod in model.modules():
            if isinstance(mod, torch.nn.Dropout | torch.nn.Dropout2d):
                mod.train()
        passes = (model(x) for _ in range(samples))
    else:
        passes = (unview(model(view(x, d)), d) for d in range(samples))
    p = torch.stack([torch.softmax(logits, 1)[0][:, core[0], core[1]] for logits in passes])
    model.eval()
    return p.mean(0)


def pass_flops(model, image: np.ndarray) -> float:
    x = torch.from_numpy(image.astype(np.float32))[None]
    with torch.inference_mode(), FlopCounterMode(display=False) as fc:
        model.eval()(x)
    return float(fc.get_total_flops())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
    ap.add_argument("--tiles", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    runs, flops, info = {}, {}, {}
    for name in args.models:
        path, method, samples, tile, halo = MODELS[name]
        model, meta = load_checkpoint(ROOT / path)
        images = tiles(tile, halo, args.tiles)
        core = (slice(halo, halo + tile), slice(halo, halo + tile))
        flops[name] = pass_flops(model, images[0]) * samples
        auto = inference_model(model, "cpu", "auto")
        fp32 = inference_model(model, "cpu", "fp32")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the bf16 warning on CPUs without native bf16: said below
            bf16 = inference_model(model, "cpu", "bf16")
        info[name] = (f"{meta['arch'].get('name', 'bayesian_segnet')} ({path}), {method} T={samples}, "
                      f"{tile}² core + {halo} halo; auto → {auto.inference[1]}; probe {probe_timings()[probe_key(model, 'cpu')]}")  # fmt: skip
        scale = 1 if native_bf16() else samples
        bf16_t, bf16_method = (samples, method) if scale == 1 else (1, "none")
        paths = {
            "naive": lambda im, m=model, me=method, t=samples, c=core: naive(m, im, me, t, c),
            "fp32": lambda im, m=fp32, me=method, t=samples, c=core: mc_dropout(m, im, t, 1, method=me, window=c),
            "auto": lambda im, m=auto, me=method, t=samples, c=core: mc_dropout(m, im, t, 1, method=me, window=c),
            f"bf16{'' if scale == 1 else ' (1 pass × T)'}": (
                lambda im, m=bf16, me=bf16_method, t=bf16_t, c=core: mc_dropout(m, im, t, 1, method=me, window=c)
            ),
        }
        for label, fn in paths.items():
            runs[(name, label)] = (fn, images, scale if label.startswith("bf16") else 1)
    for fn, images, _ in runs.values():
        fn(images[0])  # warm-up
    wall = {k: [] for k in runs}
    cpu = {k: [] for k in runs}
    for _ in range(args.repeats):
        for i in range(args.tiles):
            for key, (fn, images, scale) in runs.items():
                t0, c0 = time.perf_counter(), time.process_time()
                fn(images[i])
                wall[key].append((time.perf_counter() - t0) * scale)
                cpu[key].append((time.process_time() - c0) * scale)
    print(f"CPU: {cpu_name()} (native bf16: {native_bf16()}); torch {torch.__version__}, {args.threads} thread(s); "
          f"{args.tiles} real tiles × {args.repeats} repeats, interleaved; medians")  # fmt: skip
    for name in args.models:
        print(f"{name}: {info[name]}")
        print(f"  {'path':22s} {'CPU s/tile':>10s} {'wall s/tile':>11s} {'GFLOP/s':>8s} {'vs naive (CPU)':>14s}")
        base = statistics.median(cpu[(name, "naive")])
        for (n, label), ts in cpu.items():
            if n != name:
                continue
            c = statistics.median(ts)
            w = statistics.median(wall[(n, label)])
            print(f"  {label:22s} {c:10.3f} {w:11.3f} {flops[name] / c / 1e9:8.1f} {base / c:13.2f}×")


if __name__ == "__main__":
    main()
