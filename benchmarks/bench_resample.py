"""What enough samples for the tail cost in a run: the sample stage at S = T against S ≫ T (extra passes only on the
tiles the candidate routes cross), beside the inference of the whole mosaic, on configs/dubai.yaml (859×838, 4 tiles).

    OMP_NUM_THREADS=1 python benchmarks/bench_resample.py [--passes 100 200] [--radius-m 1.0]

One inference, then the sample stage (and assign) rerun per S into the same run folder (`--from sample`), side by
side; prints stage seconds, tiles rerun and the α = 0.1 / 0.01 tail sizes α·S.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import yaml

from workflow.cli import main as cli

JOB = Path(__file__).resolve().parents[1] / "configs/dubai.yaml"


def job_file(folder: Path, passes: int | None, radius_m: float) -> Path:
    job = yaml.safe_load(JOB.read_text())
    for section, key in (("input", "mosaic"), ("input", "labels"), ("model", "checkpoint")):
        job[section][key] = str((JOB.parent / job[section][key]).resolve())
    job["planning"]["vehicle_radius_m"] = radius_m
    job["inference"]["uncertainty"] = "tta_mc_dropout"  # passes beyond the 8 views need dropout
    job["sampling"] = {"blocking": "footprint", "passes": passes}
    job["output"] = str(folder / "out")
    path = folder / f"job_{passes}.yaml"
    path.write_text(yaml.safe_dump(job, sort_keys=False))
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, nargs="+", default=[100, 200])
    ap.add_argument("--radius-m", type=float, default=1.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rows = []
        for i, s in enumerate([None, *args.passes]):
            path = job_file(folder, s, args.radius_m)
            assert cli(["run", str(path), "--quiet"] + ([] if i == 0 else ["--from", "sample"])) == 0
            m = json.loads((folder / "out/manifest.json").read_text())["stages"]
            rows.append((s, m["infer"]["seconds"], m["infer"]["tiles"], m["sample"]["seconds"],
                         m["sample"].get("resampled_tiles", 0), m["sample"]["samples"]))
    print("| S | infer (whole mosaic, T passes) s | inference tiles | sample stage s | tiles rerun | α·S at α = 0.1 / 0.01 |")
    print("|---|---|---|---|---|---|")
    for _, ti, nt, ts, rt, n in rows:
        print(f"| {n} | {ti:.1f} | {nt} | {ts:.1f} | {rt} | {0.1 * n:g} / {0.01 * n:g} |")


if __name__ == "__main__":
    main()
