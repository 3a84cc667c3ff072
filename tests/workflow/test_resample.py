"""Extra MC passes only where the routes go: the tiles crossed, seeded as the inference, independent of the scheduler."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rasterio
from helpers import make_model, make_scene, write_job

from riskflow.raster import tile_grid
from workflow.cli import main
from workflow.resample import crossed_tiles

T, S = 4, 12


def test_crossed_tiles_are_those_within_the_margin():
    tiles = tile_grid(100, 100, 32, 8)  # 4 × 4 tiles
    px = np.array([5 * 100 + 5, 40 * 100 + 40])  # (5, 5) in tile (0, 0); (40, 40) in tile (1, 1)
    assert [(t.row, t.col) for t in crossed_tiles(tiles, px, (100, 100), 32, 0)] == [(0, 0), (1, 1)]
    # 8 cells of margin reach from (40, 40) back into rows/cols 32–39 only: still tile (1, 1); from (5, 5) nothing new
    assert [(t.row, t.col) for t in crossed_tiles(tiles, px, (100, 100), 32, 8)] == [(0, 0), (1, 1)]
    near = np.array([30 * 100 + 62])  # (30, 62): 2 cells from tile row 1, 2 from tile col 2
    got = {(t.row, t.col) for t in crossed_tiles(tiles, near, (100, 100), 32, 3)}
    assert got == {(0, 1), (0, 2), (1, 1), (1, 2)}
    assert len(crossed_tiles(tiles, near, (100, 100), 32, 40)) == 3 * 4  # wider than a tile: rows −10…70, cols 22…102


@pytest.fixture(scope="module")
def runs(inputs):
    root = inputs(name="resample")
    out = {}
    for scheduler in ("threads", "processes"):
        job = write_job(
            root, f"job_{scheduler}.yaml", scheduler=scheduler, output=f"out_{scheduler}",
            inference={"tile": 32, "halo": 8, "samples": T, "chunk": 3},
            planning={"lambdas": [0], "vehicle_radius_m": 1.0},
            sampling={"blocking": "footprint", "passes": S},
        )
        assert main(["run", str(job), "--quiet"]) == 0
        out[scheduler] = root / f"out_{scheduler}"
    return out


def test_same_seed_same_samples_whatever_the_scheduler(runs):
    a, b = (np.load(p / "plan/samples.npz") for p in runs.values())
    assert a["cost_m"].shape[1] == S
    np.testing.assert_array_equal(a["cost_m"], b["cost_m"])
    for p in sorted((runs["threads"] / "plan/passes").glob("*.npz")):
        with np.load(p) as x, np.load(runs["processes"] / "plan/passes" / p.name) as y:
            np.testing.assert_array_equal(x["samples"], y["samples"])


def test_first_T_passes_are_the_inference_and_only_crossed_tiles_are_rerun(runs):
    out = runs["threads"]
    tiles = tile_grid(256, 256, 32, 8)
    files = sorted((out / "plan/passes").glob("*.npz"))
    assert 0 < len(files) < len(tiles)
    cands = json.loads((out / "plan/candidates.json").read_text())["candidates"]
    pixels = np.unique(np.concatenate([np.asarray(c["rows"]) * 256 + np.asarray(c["cols"]) for c in cands]))
    crossed = crossed_tiles(tiles, pixels, (256, 256), 32, 1 + 2 + 13)  # window_margin(2 px): 2 + 1 + ⌈4π⌉
    assert sorted(p.stem for p in files) == sorted(t.key for t in crossed)
    with rasterio.open(out / "samples.tif") as ds:
        for t in crossed:
            with np.load(out / "plan/passes" / f"{t.key}.npz") as z:
                passes = z["samples"]
            assert passes.shape[0] == S
            np.testing.assert_array_equal(passes[:T], ds.read(window=t.core))
            assert (passes[T:] != passes[:T].repeat(2, axis=0)).any()  # the extra passes are new draws


def test_more_passes_than_a_deterministic_method_has_are_refused_before_work(tmp_path, capsys):
    make_scene(tmp_path / "scene")
    make_model(tmp_path / "model.pt")
    job = write_job(tmp_path, inference={"tile": 32, "halo": 8, "samples": 4, "uncertainty": "tta"}, sampling={"passes": 12})
    assert main(["run", str(job), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "sampling.passes: 12 passes need a stochastic method" in err and "tta has at most 4" in err
    assert not (tmp_path / "out").exists()
