"""Novel share per Dubai tile with the statistics shipped in data/dubai/model.pt (issue 27: tiles 1–5 ≤ 5 %).

    OMP_NUM_THREADS=1 python benchmarks/dubai_novel_share.py [--tiles 1 2 3 4 5 6]

Per image: the job's colour adaptation (as the pipeline adapts its mosaic, here to the image), then
riskflow.perception.novelty_map over the whole image with the checkpoint's statistics; the share of pixels above
report.novelty_threshold (1), as summary.json's domain.novel_share counts it (every pixel of these images is valid).
With --risk-cache (benchmarks/dubai_risk.py's --cache of the same tile), also the AUROC of this novelty for the
pixels the job's inference (the cached TTA label) misclassifies, and for truth-impassable pixels predicted passable
and the reverse, over pixels with a truth class.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from dubai_common import DATA, setup

from riskflow.classes import NODATA_LABEL
from riskflow.perception import apply_lut, grid_windows, novelty_map, stored_novelty
from riskflow.reporting import auroc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tiles", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--threshold", type=float, default=1.0, help="report.novelty_threshold")
    ap.add_argument("--risk-cache", type=Path, help="dubai_risk.py's --cache: AUROC against its cached TTA labels")
    args = ap.parse_args()
    print("| tile | images | pixels | novel share | worst image | CPU s |\n|---|---|---|---|---|---|")
    scored = []
    for t in args.tiles:
        s = setup(data=DATA, tile=t)
        stats = stored_novelty(s.meta, s.network)
        c0 = time.process_time()
        above, total, worst = 0, 0, 0.0
        for im in s.images:
            pixels, truth = im.read(0, 0, *im.shape)
            _, lut = s.adaptation(grid_windows(pixels), s.adapt, s.adapt_weight)
            if lut is not None:
                pixels = apply_lut(pixels, lut)
            nov = novelty_map(s.model, pixels, stats)
            cached = sorted(args.risk_cache.glob(f"tile{t}_{Path(im.name).stem}_{s.method}_*.npz")) if args.risk_cache else []
            if cached:
                keep = truth != NODATA_LABEL
                scored.append((nov[keep], truth[keep], np.load(cached[0])["label"][keep]))
            k = int((nov > args.threshold).sum())
            above, total, worst = above + k, total + nov.size, max(worst, k / nov.size)
        print(f"| {t} | {len(s.images)} | {total} | {above / total:.2%} | {worst:.2%} | {time.process_time() - c0:.0f} |",
              flush=True)
    if scored:
        nov, truth, label = (np.concatenate(x) for x in zip(*scored))
        bad = np.zeros(256, bool)
        bad[s.impassable] = True
        pp, ti = ~bad[label], bad[truth]
        print(f"AUROC of novelty over {len(scored)} images with cached labels: misclassified {auroc(nov, label != truth):.3f}, "
              f"truth-impassable predicted passable {auroc(nov[pp], ti[pp]):.3f}, the reverse {auroc(nov[~pp], ~ti[~pp]):.3f}")


if __name__ == "__main__":
    main()
