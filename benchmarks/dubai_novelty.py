"""Novelty on the Dubai tiles (issue 27): does the feature-density score flag what the network gets wrong?

Fits the class-conditional Gaussians of riskflow.perception.novelty on the shipped model's classifier-input
features of tiles 1–4 (its training images), then, per variant (shrinkage towards the diagonal, relative
Mahalanobis, spatial smoothing), on a test tile's images as the job infers them (colour adaptation, the job's
uncertainty method for the labels and the confidence):

- AUROC of novelty for the misclassified pixels, against 1 − confidence;
- among pixels predicted passable, AUROC for the truth-impassable ones ("false passable"); among pixels
  predicted impassable, for the truth-passable ones ("false impassable"); 1 − confidence beside each;
- the share of valid pixels above the threshold (the training pixels' `--quantile`).

Choose on tile 5, test once on tile 6:
    OMP_NUM_THREADS=1 python benchmarks/dubai_novelty.py --tile 5
    OMP_NUM_THREADS=1 python benchmarks/dubai_novelty.py --tile 6 --variants 'CHOSEN'
Features of tiles 1–4, and of the test tile with its prediction, are cached under --cache (delete it for another model).
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

from dubai_common import DATA, setup

from riskflow.perception import MaskFolder, NoveltyStatistics, classifier_features, grid_windows, smoothed, whitening
from riskflow.reporting import auroc


def features_of(s, image, adapt: bool) -> np.ndarray:
    """Classifier features (D, h, w) of one image (C, H, W), colour-adapted as the job infers when `adapt`."""
    from riskflow.perception import apply_lut

    if adapt:
        _, lut = s.adaptation(grid_windows(image), s.adapt, s.adapt_weight)
        if lut is not None:
            image = apply_lut(image, lut)
    return classifier_features(s.model, image)


def training_features(s, cache: Path, table) -> list[tuple[np.ndarray, np.ndarray]]:
    """(features fp16 (D, h, w), labels at the feature stride) of every image of tiles 1–4."""
    out = []
    stride = s.model.feature_stride
    for t in (1, 2, 3, 4):
        for im in MaskFolder(DATA / f"tile{t}/images", DATA / f"tile{t}/masks", table).images:
            f = cache / f"tile{t}_{im.name}.npz"
            if not f.exists():
                pixels, labels = im.read(0, 0, *im.shape)
                z = features_of(s, pixels, adapt=False)
                np.savez(f, z=z.astype(np.float16), y=labels[::stride, ::stride][: z.shape[1], : z.shape[2]])
            d = np.load(f)
            out.append((d["z"], d["y"]))
    return out


def fit(train, shrinkage: float, relative: bool, smoothing: float, quantile: float, step: int = 2) -> NoveltyStatistics:
    c_n = 5
    d = train[0][0].shape[0]
    n, total, scatter = np.zeros(c_n, np.int64), np.zeros((c_n, d)), np.zeros((c_n, d, d))
    for z, y in train:
        zz, yy = z[:, ::step, ::step].reshape(d, -1).astype(np.float64), y[::step, ::step].reshape(-1)
        for c in range(c_n):
            zc = zz[:, yy == c]
            n[c] += zc.shape[1]
            total[c] += zc.sum(1)
            scatter[c] += zc @ zc.T
    means = total / n[:, None]
    whiten = np.stack([whitening(scatter[c] / n[c] - np.outer(means[c], means[c]), shrinkage) for c in range(c_n)])
    mu = total.sum(0) / n.sum()
    bg = whitening(scatter.sum(0) / n.sum() - np.outer(mu, mu), shrinkage)
    stats = NoveltyStatistics(means, whiten, mu, bg, n, relative, shrinkage, smoothing, quantile)
    scores = np.concatenate([smoothed(stats, z.astype(np.float32))[::step, ::step][y[::step, ::step] != 255] for z, y in train])
    return NoveltyStatistics(**{**stats.__dict__, "threshold": float(np.quantile(scores, quantile))})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tile", type=int, default=5)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/riskflow_novelty_features"))
    ap.add_argument("--quantile", type=float, default=0.99)
    ap.add_argument("--variants", nargs="*", default=None, help="'shrinkage,relative,smoothing' triples, e.g. 1,0,0")
    ap.add_argument("--checkpoint", type=Path, default=None)
    args = ap.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    s = setup(tile=args.tile, checkpoint=args.checkpoint)
    from riskflow.classes import parse_color
    from workflow.job import load_job
    from dubai_common import JOB

    job = load_job(JOB)
    table = {parse_color(c): s.names.index(n) for c, n in job.input.label_colors.items()}
    t0 = time.perf_counter()
    train = training_features(s, args.cache, table)
    print(f"training features: {len(train)} images, {time.perf_counter() - t0:.0f} s", flush=True)
    stride = s.model.feature_stride
    test = []
    for k, im in enumerate(s.images):
        f = args.cache / f"test_tile{args.tile}_{im.name}.npz"  # features, labels, prediction, confidence at the stride
        if not f.exists():
            pixels, labels = im.read(0, 0, *im.shape)
            stats = s.stats(pixels, s.seed + k)
            z = features_of(s, pixels, adapt=True)
            sub = (slice(None, None, stride), slice(None, None, stride))
            np.savez(f, z=z, y=labels[sub], label=stats.label[sub], confidence=stats.confidence[sub])
        d = np.load(f)
        test.append((d["z"], d["y"], d["label"], d["confidence"]))
    print(f"tile {args.tile}: {len(test)} images, {time.perf_counter() - t0:.0f} s", flush=True)
    impassable = np.zeros(256, bool)
    impassable[s.impassable] = True
    y = np.concatenate([t[1].ravel() for t in test])
    pred = np.concatenate([t[2].ravel() for t in test])
    conf = np.concatenate([t[3].ravel() for t in test])
    valid = y != 255
    wrong = (pred != y)[valid]
    pp = ~impassable[pred][valid]
    ti = impassable[y][valid]
    base = 1 - conf[valid]
    print(f"valid pixels {valid.sum()}, misclassified {wrong.mean():.3f}, false passable {(ti & pp).sum()}, "
          f"false impassable {(~ti & ~pp).sum()}")  # fmt: skip
    print(f"| variant | AUROC misclassified | false passable | false impassable | novel share tile {args.tile} | tiles 1–4 |")
    print(f"| 1 − confidence | {auroc(base, wrong):.3f} | {auroc(base[pp], ti[pp]):.3f} | {auroc(base[~pp], ~ti[~pp]):.3f} | | |")
    variants = [tuple(float(v) for v in x.split(",")) for x in args.variants] if args.variants else list(
        itertools.product((1.0, 0.1, 0.0), (0.0, 1.0), (0.0, 2.0, 4.0, 8.0))
    )
    for shrinkage, relative, smoothing in variants:
        st = fit(train, shrinkage, bool(relative), smoothing, args.quantile)
        nov = np.concatenate([(smoothed(st, t[0]) / st.threshold)[: t[1].shape[0], : t[1].shape[1]].ravel() for t in test])[valid]
        own = np.concatenate([(smoothed(st, z.astype(np.float32)) / st.threshold)[y0 != 255] for z, y0 in train])
        name = f"shrink {shrinkage:g}, {'relative' if relative else 'plain'}, σ {smoothing:g}"
        print(f"| {name} | {auroc(nov, wrong):.3f} | {auroc(nov[pp], ti[pp]):.3f} | {auroc(nov[~pp], ~ti[~pp]):.3f} | "
              f"{(nov > 1).mean():.3f} | {(own > 1).mean():.3f} |", flush=True)  # fmt: skip
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
