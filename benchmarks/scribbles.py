"""Simulated annotators and what adapting to their labels buys on Dubai tiles 5 and 6 (issue 26).

    OMP_NUM_THREADS=2 python benchmarks/scribbles.py --tile 5 --shares 0.01 --seeds 0 1 2 --out /tmp/scribbles.jsonl
    python benchmarks/scribbles.py --summary /tmp/scribbles.jsonl          # → the table of data/dubai/README.md

An annotator draws disks (polygons, `--radius` px) on an image's ground truth as a person would: half of the
labelled share inside each class's regions (at random pixels at least a radius from another class), half on the
largest regions the first run (the model as shipped, the job's colour adaptation) got wrong, largest first, each
labelled with its true class: what a person looking at the first run's label map draws. Seeded by (seed, image,
share). The labels are written as a GeoPackage in the image's nominal grid (local metres, as routes.gpkg) and as a
raster on it, read back by riskflow.raster.read_sparse_labels, and the model is fine-tuned on them with the job's
adapt settings (riskflow.perception.fine_tune). Scores count only the pixels OUTSIDE the scribbles: mIoU and ECE of
the model before and after adapting (at the temperature refitted on the held-out features, as the adapt stage
ships it), pooled over the chosen images of the tile. Dropout off (`--method none`) by default: the job's TTA costs
8 passes an image. `--save FOLDER` keeps each adapted model (its refitted temperature in its meta) for
`dubai_risk.py --adapted FOLDER`.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pyogrio
import rasterio
import shapely
from dubai_common import DATA, adapted_path, setup
from scipy import ndimage

from riskflow.classes import NODATA_LABEL
from riskflow.perception import Scores, default_passes, fine_tune, grid_windows, inference_model, save_checkpoint
from riskflow.raster import read_grid, read_sparse_labels
from riskflow.seeding import derive_seed, numpy_rng
from workflow.job import Adapt, NominalGrid


def disks(mask: np.ndarray, budget: int, radius: int, rng: np.random.Generator) -> list[tuple[int, int, int]]:
    """(row, col, radius) of disks at random pixels of `mask` at least `radius` inside it, ≈ `budget` pixels."""
    inner = np.argwhere(ndimage.binary_erosion(mask, iterations=radius))
    out, used = [], 0
    while used < budget and len(inner):
        r, c = inner[rng.integers(len(inner))]
        out.append((int(r), int(c), radius))
        used += int(np.pi * radius * radius)
    return out


def scribbles(truth: np.ndarray, first: np.ndarray, share: float, radius: int, rng) -> list[tuple[int, int, int, int]]:
    """(row, col, radius, class) disks covering ≈ `share` of the labelled pixels: half inside each class, half on the
    largest regions `first` got wrong."""
    budget = share * np.count_nonzero(truth != NODATA_LABEL)
    classes = [c for c in np.unique(truth) if c != NODATA_LABEL]
    out = []
    for c in classes:
        out += [(*d, int(c)) for d in disks(truth == c, int(budget / 2 / len(classes)), radius, rng)]
    wrong = (first != truth) & (truth != NODATA_LABEL)
    regions, n = ndimage.label(wrong)
    sizes = np.bincount(regions.ravel(), minlength=n + 1)[1:]
    used = 0
    for k in np.argsort(-sizes, kind="stable"):
        if used >= budget / 2 or sizes[k] < 4 * radius:
            break
        region = regions == k + 1
        depth = ndimage.distance_transform_edt(region)
        r, c = np.unravel_index(np.argmax(depth), depth.shape)
        rad = int(min(radius, max(1, depth[r, c] - 1)))
        out.append((int(r), int(c), rad, int(truth[r, c])))
        used += int(np.pi * rad * rad)
    return out


def write_scribbles(folder: Path, name: str, grid, marks, names) -> tuple[Path, Path]:
    """The disks as a GeoPackage (grid coordinates) and as a label raster on the grid."""
    folder.mkdir(parents=True, exist_ok=True)
    t = grid.transform
    geoms = [shapely.Point(*(t * (c + 0.5, r + 0.5))).buffer(rad * abs(t.a), 8) for r, c, rad, _ in marks]
    gpkg = folder / f"{name}.gpkg"
    gpkg.unlink(missing_ok=True)
    pyogrio.raw.write(gpkg, shapely.to_wkb(np.asarray(geoms, object)), [np.asarray([names[k] for *_, k in marks], object)],
                      ["class"], geometry_type="Polygon", crs=None, driver="GPKG")  # fmt: skip
    burnt = read_sparse_labels(gpkg, grid, names)
    raster = folder / f"{name}.tif"
    labels = np.full(grid.shape, NODATA_LABEL, np.uint8)
    h, w = burnt.labels.shape
    labels[burnt.row : burnt.row + h, burnt.col : burnt.col + w] = burnt.labels
    with rasterio.open(raster, "w", driver="GTiff", width=grid.width, height=grid.height, count=1, dtype="uint8",
                       nodata=NODATA_LABEL) as ds:  # fmt: skip
        ds.write(labels[None])
    return gpkg, raster


def scores_of(stats, truth, outside, n) -> dict:
    sc = Scores(n)
    sc.add(np.where(outside, stats.label, NODATA_LABEL).astype(np.uint8), truth, stats.confidence)
    return {"confusion": sc.confusion.tolist(), "bin_count": sc.bin_count.tolist(), "bin_conf": sc.bin_conf.tolist(),
            "bin_correct": sc.bin_correct.tolist()}  # fmt: skip


def pooled(parts: list[dict], n: int) -> Scores:
    sc = Scores(n)
    for p in parts:
        sc.confusion += np.array(p["confusion"])
        sc.bin_count += np.array(p["bin_count"])
        sc.bin_conf += np.array(p["bin_conf"])
        sc.bin_correct += np.array(p["bin_correct"])
    return sc


def run(args) -> None:
    s = setup(args.data, checkpoint=args.checkpoint, tile=args.tile)
    a = Adapt(**json.loads(args.adapt or "{}"))
    images = [im for im in s.images if int(im.name.split("_")[-1].split(".")[0]) in args.images] if args.images else s.images
    nominal = NominalGrid(pixel_size=s.pixel_size)
    passes = default_passes(args.method, s.network, s.samples)
    for im in images:
        image, truth = im.read(0, 0, *im.shape)
        grid = read_grid(im.image_path, nominal_crs=nominal.crs, nominal_pixel=nominal.pixel_size)
        base, lut = s.adaptation(grid_windows(image), s.adapt, s.adapt_weight)  # the job's colour adaptation
        seen = image if lut is None else np.stack([lut[c][image[c]] for c in range(3)])
        seed = derive_seed(s.seed, "scribbles", im.name)
        before = s.stats(image, seed, passes, args.method, adapted=(base, lut))  # the model as shipped
        first = before if args.method == "none" else s.stats(image, seed, 1, "none", adapted=(base, lut))
        for share in args.shares:
            for k in args.seeds:
                marks = scribbles(truth, first.label, share, args.radius, numpy_rng(k, "scribbles", im.name, share))
                gpkg, _ = write_scribbles(args.folder, f"t{args.tile}_{im.image_path.stem}_{share:g}_{k}", grid, marks, s.names)
                sl = read_sparse_labels(gpkg, grid, s.names)
                lab = np.full(truth.shape, NODATA_LABEL, np.uint8)
                feat = np.full(truth.shape, -1, np.int32)
                h, w = sl.labels.shape
                lab[sl.row : sl.row + h, sl.col : sl.col + w] = sl.labels
                feat[sl.row : sl.row + h, sl.col : sl.col + w] = sl.features
                outside = lab == NODATA_LABEL
                t0, c0 = time.perf_counter(), time.process_time()
                model, record = fine_tune(
                    s.network, seen, lab, feat, sl.feature_class, steps=a.steps, batch_size=a.batch_size, window=a.window,
                    lr=a.lr, seed=k, freeze_blocks=a.freeze_blocks, distill=a.distill, l2=a.l2, holdout=a.holdout,
                    validate_every=a.validate_every, self_training=a.self_training, self_training_share=a.self_training_share,
                    self_training_weight=a.self_training_weight, method=args.method, samples=passes,
                    log=lambda e: print(f"  step {e['step']}: loss {e['loss']:.3f}, held-out mIoU "
                                        f"{e['val']['miou'] if e['val'] else float('nan'):.3f}, {time.perf_counter() - t0:.0f} s", flush=True),
                )  # fmt: skip
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                temperature = record["temperature"].get(args.method) or s.temperature  # the refit one, as infer runs
                if args.save:  # as the adapt stage writes RUN/model/adapted.pt
                    meta = {k: v for k, v in s.meta.items() if k != "arch"}
                    meta["temperature"] = {**(meta.get("temperature") or {}), **record["temperature"]}
                    args.save.mkdir(parents=True, exist_ok=True)
                    save_checkpoint(adapted_path(args.save, args.tile, im.name, share, k), model, meta)
                after = s.stats(image, seed, passes, args.method, temperature=temperature,
                                adapted=(inference_model(model, "cpu", s.precision), lut))  # fmt: skip
                row = {"tile": args.tile, "image": im.name, "share": share, "seed": k, "variant": args.variant,
                       "labelled": int((~outside).sum()), "pixels": int((truth != NODATA_LABEL).sum()), "marks": len(marks),
                       "adapt_wall_s": round(wall, 1), "adapt_cpu_s": round(cpu, 1), "kept_step": record["kept_step"],
                       "held_out_before": record["held_out_before"], "held_out_after": record["held_out_after"],
                       "temperature": temperature, "before": scores_of(before, truth, outside, len(s.names)),
                       "after": scores_of(after, truth, outside, len(s.names))}  # fmt: skip
                with open(args.out, "a") as f:
                    f.write(json.dumps(row) + "\n")
                b, c = pooled([row["before"]], len(s.names)), pooled([row["after"]], len(s.names))
                print(f"{im.name} {share:g} seed {k}: mIoU {np.nanmean(b.iou()):.3f} → {np.nanmean(c.iou()):.3f}, "
                      f"ECE {b.ece():.4f} → {c.ece():.4f}, {wall:.0f} s ({cpu:.0f} s CPU), kept step {record['kept_step']}",
                      flush=True)  # fmt: skip


def summary(path: Path) -> None:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    n = len(rows[0]["before"]["confusion"])
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((r["tile"], r["variant"], r["share"]), []).append(r)
    print("| tile | variant | labelled | seeds | images | mIoU before | mIoU after | ECE before | ECE after | adapt s (CPU s) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (tile, variant, share), rs in sorted(groups.items()):
        seeds = sorted({r["seed"] for r in rs})
        per = {k: [r for r in rs if r["seed"] == k] for k in seeds}
        mb = [np.nanmean(pooled([r["before"] for r in v], n).iou()) for v in per.values()]
        ma = [np.nanmean(pooled([r["after"] for r in v], n).iou()) for v in per.values()]
        eb = [pooled([r["before"] for r in v], n).ece() for v in per.values()]
        ea = [pooled([r["after"] for r in v], n).ece() for v in per.values()]
        lab = sum(r["labelled"] for r in rs) / sum(r["pixels"] for r in rs)
        wall = np.median([r["adapt_wall_s"] for r in rs])
        cpu = np.median([r["adapt_cpu_s"] for r in rs])
        fmt = lambda v: f"{np.mean(v):.3f}" + (f" ± {np.std(v):.3f}" if len(v) > 1 else "")  # noqa: E731
        print(f"| {tile} | {variant} | {100 * lab:.2f}% | {len(seeds)} | {len({r['image'] for r in rs})} | {fmt(mb)} | "
              f"{fmt(ma)} | {fmt(eb)} | {fmt(ea)} | {wall:.0f} ({cpu:.0f}) |")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--tile", type=int, default=5)
    ap.add_argument("--images", type=int, nargs="*", help="image numbers of the tile (default: all)")
    ap.add_argument("--shares", type=float, nargs="+", default=[0.01])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--radius", type=int, default=8, help="disk radius, pixels")
    ap.add_argument("--method", default="none", help="uncertainty method scored (none: dropout off, one pass)")
    ap.add_argument("--checkpoint", type=Path, help="another model than configs/dubai.yaml's (e.g. the Lite2 U-Net)")
    ap.add_argument("--adapt", help='JSON of adapt settings (job keys), e.g. \'{"steps": 100, "self_training": true}\'')
    ap.add_argument("--variant", default="adapt", help="the name of this configuration in the table")
    ap.add_argument("--folder", type=Path, default=Path("/tmp/scribbles"), help="where the scribble files go")
    ap.add_argument("--out", type=Path, default=Path("/tmp/scribbles.jsonl"), help="results, one JSON line per run (appended)")
    ap.add_argument("--summary", type=Path, help="print the table of a results file and stop")
    ap.add_argument("--save", type=Path, help="keep each adapted model here (for dubai_risk.py --adapted)")
    args = ap.parse_args()
    if args.summary:
        summary(args.summary)
    else:
        run(args)


if __name__ == "__main__":
    main()
