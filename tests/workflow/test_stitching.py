"""Tiles stitched from core + halo equal whole-image inference when the halo covers the receptive field."""

from __future__ import annotations

import numpy as np
import rasterio
from helpers import make_model, make_scene, read_all, write_job

from riskflow.perception import load_checkpoint, mc_dropout
from workflow.cli import main


def test_stitched_equals_whole_image(tmp_path):
    make_scene(tmp_path / "scene", size=256)
    make_model(tmp_path / "model.pt", depth=2, width=8, dropout=0.0)  # deterministic; receptive field < 32 px
    job = write_job(tmp_path, inference={"tile": 64, "halo": 32, "samples": 2, "chunk": 2})
    assert main(["infer", str(job), "--quiet"]) == 0

    model, _ = load_checkpoint(tmp_path / "model.pt")
    with rasterio.open(tmp_path / "scene/image.tif") as ds:
        whole = mc_dropout(model, ds.read(), 2, seed=0, precision="fp32")
    inner = (slice(32, -32), slice(32, -32))  # at the mosaic's border the halo is nodata fill, not image
    stitched_conf = read_all(tmp_path / "out/confidence.tif")[0]
    stitched_label = read_all(tmp_path / "out/label.tif")[0]
    assert np.array_equal(stitched_label[inner], whole.label[inner])
    np.testing.assert_allclose(stitched_conf[inner], whole.confidence[inner], atol=1e-5)
    # and the seams are real: 16 tiles were run, not one
    assert (tmp_path / "out/manifest.json").read_text().count('"tiles": 16') == 1


def test_p_impassable_raster_from_tiles_under_tta(tmp_path):
    """The tile task with the job's impassable classes and a TTA method writes p_impassable.tif, stitched
    from tiles, equal to the whole image's mean probability mass on those classes away from the seams."""
    from riskflow.classes import ClassSpec
    from riskflow.raster import tile_grid
    from workflow.infer import InferSpec, assemble, infer_tile

    make_scene(tmp_path / "scene", size=128)
    make_model(tmp_path / "model.pt", depth=2, width=8, dropout=0.0)
    model, meta = load_checkpoint(tmp_path / "model.pt")
    names = tuple(c["name"] for c in meta["classes"])
    mosaic = str(tmp_path / "scene/image.tif")
    (tmp_path / "tiles").mkdir()
    spec = InferSpec(
        mosaic=mosaic, labels=None, checkpoint=str(tmp_path / "model.pt"), class_names=names, samples=8, chunk=2,
        seed=0, device="cpu", precision="fp32", tile_dir=str(tmp_path / "tiles"), height=128, width=128,
        preview_px=16, thumb_factor=4, uncertainty="tta", impassable=(1, 3),
    )  # fmt: skip
    tiles = tile_grid(128, 128, 64, 32)
    for t in tiles:
        infer_tile(spec, t)
    with rasterio.open(mosaic) as ds:
        grid_crs, grid_transform, image = ds.crs, ds.transform, ds.read()
    classes = [ClassSpec(n, (0, 0, 0), 1.0) for n in names]
    written = assemble(tiles, tmp_path / "tiles", tmp_path / "out", mosaic=mosaic, grid_crs=grid_crs,
                       grid_transform=grid_transform, samples=8, classes=classes, with_nll=False, thumb_factor=4)  # fmt: skip
    assert "p_impassable.tif" in written
    whole = mc_dropout(model, image, 8, seed=0, precision="fp32", method="tta", impassable=[1, 3])
    got = read_all(tmp_path / "out/p_impassable.tif")[0]
    inner = (slice(32, -32), slice(32, -32))
    np.testing.assert_allclose(got[inner], whole.p_impassable[inner], atol=1e-5)
    assert 0 < got.mean() < 1


def test_the_stages_gdal_environment_keeps_a_block_cache():
    """rasterio.Env gives GDAL_CACHEMAX to GDALSetCacheMax64 in bytes: a 128-byte cache re-decoded every block per
    output row (a 3072² raster's decimated preview took 12 s, 0.05 s with the cache)."""
    from rasterio.env import get_gdal_config

    from workflow.artefacts import GDAL_ENV

    with rasterio.Env(**GDAL_ENV):
        assert get_gdal_config("GDAL_CACHEMAX") >= 64 << 20
