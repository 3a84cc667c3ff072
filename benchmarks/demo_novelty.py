"""Does novelty flag the demo's flood, the class its model never saw (issue 27)?

    riskflow run configs/demo.yaml && python benchmarks/demo_novelty.py outputs/demo

AUROC of the run's novelty.tif for the flood (data/demo/shift_mask.tif) over the pixels with ground truth,
against 1 − confidence beside it; the share above 1 inside and outside the flood. Another shifted scene
(`riskflow synth --size 1024 --seed 2 --shift --out DIR`, run with its own job) is judged with --scene DIR.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import rasterio

from riskflow.classes import NODATA_LABEL
from riskflow.reporting import auroc

DEMO = Path(__file__).parents[1] / "data/demo"


def band(path: Path) -> np.ndarray:
    with rasterio.open(path) as ds:
        return ds.read(1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="the run folder (novelty.tif, confidence.tif)")
    ap.add_argument("--scene", type=Path, default=DEMO, help="the scene's folder (shift_mask.tif, labels.tif)")
    args = ap.parse_args()
    flood = band(args.scene / "shift_mask.tif") > 0
    valid = band(args.scene / "labels.tif") != NODATA_LABEL
    novelty, confidence = band(args.run / "novelty.tif"), band(args.run / "confidence.tif")
    valid &= np.isfinite(novelty) & np.isfinite(confidence)
    domain = json.loads((args.run / "summary.json").read_text())["domain"]
    print(f"{args.run}: {domain['method']}; novel share {domain['novel_share']:.1%}")
    print(f"flood {flood[valid].mean():.1%} of {valid.sum()} valid pixels")
    print("| score | AUROC for the flood | share > 1: flood / elsewhere |\n|---|---|---|")
    print(f"| novelty | {auroc(novelty[valid], flood[valid]):.3f} | {np.mean(novelty[valid & flood] > 1):.1%} / "
          f"{np.mean(novelty[valid & ~flood] > 1):.1%} |")
    print(f"| 1 − confidence | {auroc(1 - confidence[valid], flood[valid]):.3f} | |")


if __name__ == "__main__":
    main()
