"""Perception on the held-out Dubai tile 6, per uncertainty method: accuracy, mIoU, calibration (ECE) and how
well each uncertainty measure flags (a) misclassified pixels and (b) truth-impassable pixels predicted passable.

    OMP_NUM_THREADS=1 python benchmarks/dubai_eval.py        # → table on stdout, data/dubai/figures/class_xent.png

Whole images, no tiling; model, classes, colours, seed and T from configs/dubai.yaml, each method's
temperature from the checkpoint (fitted on tile 5; `--raw` adds the uncalibrated T = 1 rows).
Each image is first adapted by the job's inference.adapt, or by each of `--adapt` (riskflow.perception.adaptation:
AdaBN variants and colour matching, from the image's own pixels or, `--scope tile`, the whole tile's).
Measures: variance (mean over classes of Var_t P_t), predictive entropy, mutual information,
1 − confidence and p_impassable (mean probability mass on impassable classes). AUROC (b) is taken
over the pixels predicted passable: positives are those whose truth is impassable.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from dubai_common import ADAPT, DATA, FIGURES, setup

from riskflow.classes import NODATA_LABEL
from riskflow.perception import Scores, default_passes, grid_windows, stored_temperature
from riskflow.reporting import auroc, fig_class_xent, save_figure
from riskflow.seeding import derive_seed

MEASURES = ("variance", "entropy", "mutual_info", "1-confidence", "p_impassable")


def evaluate(s, method: str, samples: int, temperature: float, adapt: str = "none", scope: str = "image",
             weight: float = 1.0) -> dict:
    """Scores and AUROCs of one method over every image of the tile, adapted by `adapt` to each image's
    grid windows (`scope` image) or once to all the tile's (`scope` tile)."""
    sc = Scores(len(s.names))
    measures = {m: [] for m in MEASURES}
    wrong, flagged, passable_pred = [], [], []
    impassable = np.zeros(256, bool)
    impassable[s.impassable] = True
    t0 = time.perf_counter()
    windows = lambda im: grid_windows(im.read(0, 0, *im.shape)[0])  # noqa: E731
    if scope == "tile":
        adapted = s.adaptation(np.concatenate([windows(im) for im in s.images]), adapt, weight)
    for im in s.images:
        image, truth = im.read(0, 0, *im.shape)
        if scope == "image":
            adapted = s.adaptation(windows(im), adapt, weight)
        st = s.stats(image, derive_seed(s.seed, "dubai_eval", im.name), samples, method, temperature, target=truth, adapted=adapted)
        sc.add(st.label, truth, st.confidence, st.nll)
        ok = truth != NODATA_LABEL
        for m in MEASURES:
            measures[m].append((1 - st.confidence if m == "1-confidence" else getattr(st, m))[ok])
        wrong.append((st.label != truth)[ok])
        passable_pred.append(~impassable[st.label][ok])
        flagged.append(impassable[truth][ok])
    seconds = time.perf_counter() - t0
    wrong, passable_pred, flagged = (np.concatenate(a) for a in (wrong, passable_pred, flagged))
    label = adapt if adapt == "none" else f"{adapt} ({scope}{'' if weight == 1 else f', w {weight:g}'})"
    out = {"method": method, "adapt": label, "samples": samples, "temperature": temperature, "seconds": seconds,
           **sc.summary(s.names), "auroc_error": {}, "auroc_impassable": {}}  # fmt: skip
    for m in MEASURES:
        v = np.concatenate(measures[m])
        out["auroc_error"][m] = auroc(v, wrong)
        out["auroc_impassable"][m] = auroc(v[passable_pred], flagged[passable_pred])
    out["truth_impassable_predicted_passable"] = int((flagged & passable_pred).sum())
    return out, sc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA, help="the dubai-aerial folder (tile6 is read)")
    ap.add_argument("--samples", type=int, help="passes T of mc_dropout and tta_mc_dropout (default: the job's)")
    ap.add_argument("--methods", nargs="+", default=["none", "mc_dropout", "tta", "tta_mc_dropout"])
    ap.add_argument("--raw", action="store_true", help="also each method at temperature 1")
    ap.add_argument("--json", type=Path, help="write every figure here")
    ap.add_argument("--checkpoint", type=Path, help="another model than the job's")
    ap.add_argument("--tile", type=int, default=6, help="5 scores the validation tile (to choose by)")
    ap.add_argument("--adapt", nargs="+", help="test-time adaptations compared, each a '+'-joined choice of "
                    f"{list(ADAPT)} (from the pixels only; 'none': as trained; default: the job's inference.adapt)")
    ap.add_argument("--scope", choices=("image", "tile"), default="image",
                    help="adapt to each image's own windows, or once to all the tile's images (one mosaic)")
    ap.add_argument("--weight", type=float, help="share of the adapted statistics / colour map (default: the job's "
                    "inference.adapt_weight)")
    ap.add_argument("--figures", type=Path, default=FIGURES)
    args = ap.parse_args()
    s = setup(args.data, checkpoint=args.checkpoint, tile=args.tile)
    T = args.samples or s.samples
    counts = {m: default_passes(m, s.model, T) for m in args.methods}
    mp = sum(np.prod(im.shape) for im in s.images) / 1e6
    unknown = sum(im.unknown_pixels for im in s.images)
    print(f"tile {args.tile}: {len(s.images)} images, {mp:.2f} MP, {unknown} ignored pixels (unlabeled/black); "
          f"model {s.meta['arch'].get('name', 'bayesian_segnet')}, precision {s.precision}; job's method {s.method}")
    rows = []
    xent_scores = None
    weight = s.adapt_weight if args.weight is None else args.weight
    for adapt in args.adapt or [s.adapt]:
        for method in args.methods:
            temps = [stored_temperature(s.meta, method)] + ([1.0] if args.raw else [])
            for temp in dict.fromkeys(temps):
                row, sc = evaluate(s, method, counts[method], temp, adapt, args.scope, weight)
                rows.append(row)
                if method == s.method and temp == temps[0] and adapt == s.adapt:
                    xent_scores = sc
                print(f"{method} adapt {adapt} T={counts[method]} temperature {temp:.3f}: mIoU {row['miou']:.3f}, "
                      f"ECE {row['ece']:.4f}, {row['seconds']:.0f} s", flush=True)
    print("\n| method | adapt | passes | temperature | pixel accuracy | mIoU | ECE | " + " | ".join(s.names) + " | s |")
    print("|---|---|---|---|---|---|---|" + "---|" * len(s.names) + "---|")
    for r in rows:
        iou = " | ".join(f"{r['iou'][n]:.3f}" for n in s.names)
        print(f"| {r['method']} | {r['adapt']} | {r['samples']} | {r['temperature']:.3f} | {r['pixel_accuracy']:.3f} | "
              f"{r['miou']:.3f} | {r['ece']:.4f} | {iou} | {r['seconds']:.0f} |")
    for key, title in (("auroc_error", "misclassified pixels"), ("auroc_impassable", "truth-impassable among predicted-passable pixels")):
        print(f"\nAUROC flagging {title}:\n\n| method | adapt | temperature | " + " | ".join(MEASURES) + " |")
        print("|---|---|---|" + "---|" * len(MEASURES))
        for r in rows:
            print(f"| {r['method']} | {r['adapt']} | {r['temperature']:.3f} | " + " | ".join(f"{r[key][m]:.3f}" for m in MEASURES) + " |")
    print("\ntruth-impassable pixels predicted passable: " + ", ".join(
        f"{r['method']}/{r['adapt']} {r['truth_impassable_predicted_passable']}" for r in rows))  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    if xent_scores is not None:
        train_px = s.meta["train_class_pixels"]
        path = save_figure(fig_class_xent(s.names, xent_scores.class_xent(), train_px), args.figures / "class_xent.png")
        print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
