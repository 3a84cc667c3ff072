"""Perception on the held-out Dubai tile 6: pixel accuracy, mIoU, per-class IoU, per-class cross-entropy
against training pixel count (paper Fig. 4), and the calibration (ECE) of MC dropout at T samples
against the same network with dropout off.

    OMP_NUM_THREADS=1 python benchmarks/dubai_eval.py        # → data/dubai/figures/class_xent.png

Whole images, no tiling; model, classes, colours, seed and T from configs/dubai.yaml.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from dubai_common import DATA, FIGURES, setup

from riskflow.classes import NODATA_LABEL
from riskflow.evaluation import Scores
from riskflow.mc_dropout import deterministic_predict, mc_dropout
from riskflow.figures import fig_class_xent, save_figure
from riskflow.seeding import derive_seed


def true_class_nll(probs: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """−log P(true class) per pixel from (C, H, W) probabilities; NaN where the truth is ignored."""
    valid = truth != NODATA_LABEL
    p = np.take_along_axis(probs, np.where(valid, truth, 0)[None].astype(np.int64), 0)[0]
    with np.errstate(divide="ignore"):
        return np.where(valid, -np.log(p), np.nan).astype(np.float32)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA, help="the dubai-aerial folder (tile6 is read)")
    ap.add_argument("--samples", type=int, help="MC-dropout passes T (default: the job's)")
    ap.add_argument("--figures", type=Path, default=FIGURES)
    args = ap.parse_args()
    s = setup(args.data)
    T = args.samples or s.samples
    C = len(s.names)
    mc, det = Scores(C), Scores(C)
    t_mc = t_det = 0.0
    unknown = 0
    for im in s.images:
        image, truth = im.read(0, 0, *im.shape)
        unknown += im.unknown_pixels
        t0 = time.perf_counter()
        st = mc_dropout(s.model, image, T, derive_seed(s.seed, "dubai_eval", im.name), precision=s.precision, target=truth)
        t1 = time.perf_counter()
        probs, label = deterministic_predict(s.model, image, precision=s.precision)
        t2 = time.perf_counter()
        t_mc, t_det = t_mc + t1 - t0, t_det + t2 - t1
        mc.add(st.label, truth, st.confidence, st.nll)
        det.add(label, truth, probs.max(0), true_class_nll(probs, truth))
    train_px = s.meta["train_class_pixels"]
    mp = sum(np.prod(im.shape) for im in s.images) / 1e6
    print(f"tile 6: {len(s.images)} images, {mp:.2f} MP, {unknown} ignored pixels (unlabeled/black); "
          f"precision {s.precision}; MC T={T} {t_mc:.1f} s, dropout off {t_det:.1f} s")
    for title, sc in ((f"MC dropout, T = {T}", mc), ("dropout off", det)):
        m = sc.summary(s.names)
        print(f"\n{title}: pixel accuracy {m['pixel_accuracy']:.3f}, mIoU {m['miou']:.3f}, ECE {m['ece']:.4f}")
        print("| class | IoU | mean cross-entropy (nats) | test pixels | training pixels |\n|---|---|---|---|---|")
        for n, px in zip(s.names, train_px):
            print(f"| {n} | {m['iou'][n]:.3f} | {m['class_xent'][n]:.3f} | {m['truth_pixels'][n]} | {px} |")
    path = save_figure(fig_class_xent(s.names, mc.class_xent(), train_px), args.figures / "class_xent.png")
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
