"""Synthetic scenes: determinism, window/block independence, georeferencing, ground truth, domain shift."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import rasterio
from hypothesis import given, settings
from hypothesis import strategies as st
from rasterio.enums import ColorInterp, Compression
from rasterio.transform import Affine
from rasterio.windows import Window

from riskflow.classes import NODATA_LABEL, colormap
from riskflow.synth import SYNTH_CLASSES, render_window, write_scene

W, H, SEED = 384, 320, 7  # not square, not a multiple of either block size below
NAMES = [c.name for c in SYNTH_CLASSES]
WATER = NAMES.index("water")


def _read(path, band: int | None = None) -> np.ndarray:
    with rasterio.open(path) as ds:
        return ds.read() if band is None else ds.read(band)


@pytest.fixture(scope="module")
def shifted(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("shifted"), W, H, SEED, shift=True, block=256)


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("plain"), W, H, SEED, block=256)


def test_class_table():
    assert NAMES == ["road", "sidewalk", "building", "tree", "grass", "car", "person", "fence", "pole",
                     "water", "rubble", "bare_ground"]  # fmt: skip
    assert [c.cost for c in SYNTH_CLASSES] == [1, 1, 3, 2, 1.5] + [math.inf] * 5 + [2.5, 1.5]
    assert len({c.color for c in SYNTH_CLASSES}) == 12
    assert SYNTH_CLASSES[0].color == (0x80, 0x40, 0x80)


def test_georeferencing_and_format(shifted):
    want = Affine(0.5, 0.0, 500000.0, 0.0, -0.5, 4_650_000.0)
    grids = []
    for path in (shifted.image, shifted.labels, shifted.shift_mask):
        with rasterio.open(path) as ds:
            assert ds.crs.is_projected and ds.crs.to_epsg() == 32633
            assert ds.transform.almost_equals(want)
            assert ds.compression == Compression.deflate
            assert set(ds.block_shapes) == {(256, 256)}
            assert ds.dtypes[0] == "uint8"
            grids.append((ds.height, ds.width, ds.transform, ds.crs))
    assert grids[0] == grids[1] == grids[2] and grids[0][:2] == (H, W)
    with rasterio.open(shifted.image) as ds:
        assert ds.count == 3 and ds.colorinterp == (ColorInterp.red, ColorInterp.green, ColorInterp.blue)
    with rasterio.open(shifted.labels) as ds:
        assert ds.count == 1 and ds.nodata == NODATA_LABEL


def test_colormap_and_tags_embedded(shifted):
    with rasterio.open(shifted.labels) as ds:
        cmap, tags = ds.colormap(1), ds.tags()
    want = colormap(SYNTH_CLASSES)
    assert all(cmap[i] == want[i] for i in range(12))
    assert tags["seed"] == str(SEED) and tags["shift"] == "true"
    table = json.loads(tags["classes"])
    assert [t["name"] for t in table] == NAMES and table[5]["cost"] == "inf" and table[2]["cost"] == 3
    assert tags["class_names"].split(",") == NAMES


def test_labels_valid_and_files_atomic(shifted):
    labels = _read(shifted.labels, 1)
    assert labels.max() < len(SYNTH_CLASSES)
    assert sorted(p.name for p in shifted.image.parent.iterdir()) == ["image.tif", "labels.tif", "shift_mask.tif"]


def test_same_seed_same_pixels_and_block_independent(shifted, tmp_path):
    again = write_scene(tmp_path / "again", W, H, SEED, shift=True, block=384)
    for a, b in ((shifted.image, again.image), (shifted.labels, again.labels), (shifted.shift_mask, again.shift_mask)):
        assert np.array_equal(_read(a), _read(b))


def test_different_seed_differs():
    win = Window(0, 0, 256, 256)
    a, b = render_window(0, win, (256, 256)), render_window(1, win, (256, 256))
    assert (a.labels != b.labels).mean() > 0.2
    assert np.abs(a.image.astype(int) - b.image).mean() > 10


@settings(max_examples=12, deadline=None)
@given(col=st.integers(0, 250), row=st.integers(0, 200), w=st.integers(1, 120), h=st.integers(1, 120))
def test_any_window_is_a_crop_of_the_scene(full_scene, col, row, w, h):
    w, h = min(w, 300 - col), min(h, 260 - row)
    part = render_window(3, Window(col, row, w, h), (260, 300), shift=True)
    assert np.array_equal(part.image, full_scene.image[:, row : row + h, col : col + w])
    assert np.array_equal(part.labels, full_scene.labels[row : row + h, col : col + w])
    assert np.array_equal(part.shift_mask, full_scene.shift_mask[row : row + h, col : col + w])


@pytest.fixture(scope="module")
def full_scene():
    return render_window(3, Window(0, 0, 300, 260), (260, 300), shift=True)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_major_classes_present_and_textured(seed):
    r = render_window(seed, Window(0, 0, 512, 512), (512, 512))
    present = set(np.unique(r.labels).tolist())
    assert {NAMES.index(n) for n in ("road", "building", "tree", "grass", "water")} <= present
    # appearance is textured, not a flat colour per class
    for name in ("road", "grass", "tree"):
        pixels = r.image[:, r.labels == NAMES.index(name)]
        assert pixels.std(axis=1).min() > 4, name
        assert len(np.unique(pixels, axis=1)[0]) > 50, name


def test_shift_floods_only_inside_the_mask(shifted, plain):
    assert plain.shift_mask is None
    mask = _read(shifted.shift_mask, 1).astype(bool)
    assert 0.06 < mask.mean() < 0.2
    lab_s, lab_p = _read(shifted.labels, 1), _read(plain.labels, 1)
    img_s, img_p = _read(shifted.image), _read(plain.image)
    assert np.array_equal(lab_s[~mask], lab_p[~mask]) and np.array_equal(img_s[:, ~mask], img_p[:, ~mask])
    assert (lab_s[mask] == WATER).all() and (lab_p[mask] != WATER).all()
    assert np.abs(img_s[:, mask].astype(int) - img_p[:, mask]).mean() > 15


@pytest.mark.parametrize("size", [512, 1024])
def test_shift_region_visible_near_centre(size):
    m = render_window(5, Window(0, 0, size, size), (size, size), shift=True).shift_mask
    assert 0.08 < m.mean() < 0.16
    rows, cols = np.nonzero(m)
    assert abs(rows.mean() / size - 0.5) < 0.15 and abs(cols.mean() / size - 0.5) < 0.15


def test_unshifted_write_removes_stale_mask(tmp_path):
    write_scene(tmp_path, 64, 48, 1, shift=True)
    files = write_scene(tmp_path, 64, 48, 1)
    assert files.shift_mask is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["image.tif", "labels.tif"]


def test_failed_write_leaves_nothing_behind(tmp_path, monkeypatch):
    import riskflow.synth.scene as synth

    def fail(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(synth, "render", fail)
    with pytest.raises(RuntimeError, match="boom"):
        write_scene(tmp_path, 64, 48, 0, shift=True)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "kwargs, match",
    [(dict(width=0, height=10), "positive"), (dict(width=10, height=10, crs="EPSG:4326"), "projected"),
     (dict(width=10, height=10, pixel_size=0), "pixel_size")],
)  # fmt: skip
def test_bad_input_is_rejected_before_writing(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        write_scene(tmp_path / "out", seed=0, **kwargs)
    assert not (tmp_path / "out").exists()
