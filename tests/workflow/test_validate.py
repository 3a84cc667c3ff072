"""`riskflow validate` on the bundled demo job and on broken copies of it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from helpers import REPO

DEMO = REPO / "configs" / "demo.yaml"


def validate(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "workflow.cli", "validate", str(path)], capture_output=True, text=True)


def test_demo_job_validates():
    r = validate(DEMO)
    assert r.returncode == 0, r.stderr
    assert "ok" in r.stdout and "1024×1024 px" in r.stdout and "3 vehicles, 2 demands" in r.stdout


@pytest.mark.parametrize(
    "old,new,words",
    [
        ("alphas: [0.01, 0.1, 1.0]", "alhpas: [0.01, 0.1, 1.0]", "assignment.alhpas: unknown key"),
        ("alphas: [0.01, 0.1, 1.0]", "alphas: [0, 0.1, 1.0]", "assignment.alphas.0: input should be greater than 0"),
        ("d1: [626, 1000]", "d1: [626, 1100]", "demand 'd1' at [626.0, 1100.0] (pixel) lies outside the raster"),
        ("checkpoint: ../data/demo/model.pt", "checkpoint: ../data/demo/nope.pt", "nope.pt"),
    ],
)
def test_broken_copies_name_the_fault(tmp_path, old, new, words):
    text = DEMO.read_text()
    assert old in text
    bad = tmp_path / "configs" / "demo.yaml"  # same depth, so ../data resolves like the original
    bad.parent.mkdir()
    (tmp_path / "data").symlink_to(REPO / "data")
    bad.write_text(text.replace(old, new))
    r = validate(bad)
    assert r.returncode == 2
    assert words in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def tiled_demo_mosaic(tmp_path: Path, compress: str):
    """The demo image as a 256²-tiled GeoTIFF; its pixels, bytes, and block (1, 2)'s byte offset and size in them."""
    import rasterio

    with rasterio.open(REPO / "data/demo/image.tif") as src:
        rgb, profile = src.read(), src.profile
    mosaic = tmp_path / "mosaic.tif"
    profile.update(driver="GTiff", tiled=True, blockxsize=256, blockysize=256, compress=compress, interleave="pixel")
    with rasterio.open(mosaic, "w", **profile) as dst:
        dst.write(rgb)
    with rasterio.open(mosaic) as ds:
        offset, size = (int(ds.get_tag_item(f"BLOCK_{k}_2_1", "TIFF", bidx=1)) for k in ("OFFSET", "SIZE"))
    return mosaic, rgb, bytearray(mosaic.read_bytes()), offset, size


def demo_job_on(mosaic: Path, tmp_path: Path) -> tuple[str, Path]:
    """configs/demo.yaml on another mosaic, written to tmp_path/job.yaml: its text and its path."""
    text = DEMO.read_text().replace("../data/demo/image.tif", str(mosaic)).replace("../data/demo/", str(REPO / "data/demo") + "/")
    job = tmp_path / "job.yaml"
    job.write_text(text)
    return text, job


def test_deep_validation_finds_a_damaged_deflate_block_that_gdal_reads_as_garbage(tmp_path, capfd):
    """A few bytes flipped inside one DEFLATE block: GDAL decodes it without an error, --deep names the block."""
    import numpy as np
    import rasterio

    from workflow.cli import main

    mosaic, rgb, data, offset, size = tiled_demo_mosaic(tmp_path, "deflate")
    for i in range(offset + size // 2, offset + size // 2 + 64):
        data[i] ^= 0x5A
    mosaic.write_bytes(bytes(data))
    with rasterio.open(mosaic) as ds:
        assert not np.array_equal(ds.read(), rgb), "the damage changes pixels without any GDAL error"
    text, job = demo_job_on(mosaic, tmp_path)
    assert main(["validate", str(job)]) == 0
    capfd.readouterr()
    assert main(["validate", "--deep", str(job)]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"riskflow validate: error: {mosaic}: damaged data: block (row 1, col 2) of band 1 (bytes "), err
    assert "fails its DEFLATE check" in err[0]
    job.write_text(text.replace(str(mosaic), str(REPO / "data/demo/image.tif")))
    assert main(["validate", "--deep", str(job)]) == 0
    assert "every block decodes (16 in image.tif, " in capfd.readouterr().out


def test_deep_validation_counts_gdal_warnings_as_failures(tmp_path, capfd):
    """A JPEG block whose data ends in noise: GDAL decodes it with a `Corrupt JPEG data` warning only; --deep names it."""
    import numpy as np
    import rasterio

    from workflow.cli import main

    mosaic, rgb, data, offset, size = tiled_demo_mosaic(tmp_path, "jpeg")
    data[offset + size // 3 : offset + size] = np.random.default_rng(0).integers(0, 256, size - size // 3, dtype=np.uint8).tobytes()
    mosaic.write_bytes(bytes(data))
    with rasterio.open(mosaic) as ds:
        ds.read()  # no exception: only a warning
    text, job = demo_job_on(mosaic, tmp_path)
    capfd.readouterr()
    assert main(["validate", "--deep", str(job)]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    want = f"riskflow validate: error: {mosaic}: damaged data: block (row 1, col 2) of band 1 does not decode cleanly (GDAL: JPEGLib:Corrupt JPEG data"
    assert len(err) == 1 and err[0].startswith(want) and err[0].endswith("; copy or download it again"), err
