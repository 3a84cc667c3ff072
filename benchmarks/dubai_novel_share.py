"""Novel share per Dubai tile with the statistics shipped in data/dubai/model.pt (issue 27: tiles 1–5 ≤ 5 %).

    OMP_NUM_THREADS=1 python benchmarks/dubai_novel_share.py [--tiles 1 2 3 4 5 6]

Per image: the job's colour adaptation (as the pipeline adapts its mosaic, here to the image), then
riskflow.perception.novelty_map over the whole image with the checkpoint's statistics; the share of pixels above
report.novelty_threshold (1), as summary.json's domain.novel_share counts it (every pixel of these images is valid).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from dubai_common import DATA, setup

from riskflow.perception import apply_lut, grid_windows, novelty_map, stored_novelty


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tiles", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--threshold", type=float, default=1.0, help="report.novelty_threshold")
    args = ap.parse_args()
    print("| tile | images | pixels | novel share | worst image | CPU s |\n|---|---|---|---|---|---|")
    for t in args.tiles:
        s = setup(data=DATA, tile=t)
        stats = stored_novelty(s.meta, s.network)
        c0 = time.process_time()
        above, total, worst = 0, 0, 0.0
        for im in s.images:
            pixels, _ = im.read(0, 0, *im.shape)
            _, lut = s.adaptation(grid_windows(pixels), s.adapt, s.adapt_weight)
            if lut is not None:
                pixels = apply_lut(pixels, lut)
            nov = novelty_map(s.model, pixels, stats)
            k = int((nov > args.threshold).sum())
            above, total, worst = above + k, total + nov.size, max(worst, k / nov.size)
        print(f"| {t} | {len(s.images)} | {total} | {above / total:.2%} | {worst:.2%} | {time.process_time() - c0:.0f} |",
              flush=True)


if __name__ == "__main__":
    main()
