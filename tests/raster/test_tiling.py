"""Properties of the tile grid for any raster size, tile and halo: cores partition the raster, reads are the core
grown by the halo and moved inside the raster where they fit, thumbnails assemble into the decimated raster."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from riskflow.raster import thumbnail_factor, thumbnail_slices, tile_grid

sizes = st.integers(1, 150)


@settings(max_examples=80, deadline=None)
@given(sizes, sizes, st.integers(1, 64), st.integers(0, 40))
def test_tile_cores_cover_the_raster_exactly_once(height, width, tile, halo):
    tiles = tile_grid(height, width, tile, halo)
    count = np.zeros((height, width), np.int64)
    for t in tiles:
        c = t.core
        assert 1 <= c.height <= tile and 1 <= c.width <= tile
        assert c.row_off >= 0 and c.col_off >= 0 and c.row_off + c.height <= height and c.col_off + c.width <= width
        count[c.row_off : c.row_off + c.height, c.col_off : c.col_off + c.width] += 1
    assert (count == 1).all()
    assert len({t.key for t in tiles}) == len(tiles) == -(-height // tile) * -(-width // tile)


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 60), st.integers(1, 60), st.integers(1, 24), st.integers(0, 12), st.integers(0, 2**32 - 1))
def test_read_window_is_the_core_grown_by_the_halo(height, width, tile, halo, seed):
    """Reading each tile's window (boundless) and keeping its crop gives back exactly the raster; a read lies inside
    the raster along every axis the raster is long enough for, else it is centred on the core."""
    raster = np.random.default_rng(seed).integers(0, 255, (height, width))
    padded = np.pad(raster, halo, constant_values=-1)  # a boundless read: the halo past the edges is fill
    out = np.full_like(raster, -2)
    for t in tile_grid(height, width, tile, halo):
        c, r = t.core, t.read
        assert (r.height, r.width) == (c.height + 2 * halo, c.width + 2 * halo)
        for start, size, core, length in ((r.row_off, r.height, c.row_off, height), (r.col_off, r.width, c.col_off, width)):
            if size <= length:
                assert 0 <= start <= core and core + size - 2 * halo <= start + size <= length
            else:
                assert start == core - halo
        window = padded[r.row_off + halo : r.row_off + halo + r.height, r.col_off + halo : r.col_off + halo + r.width]
        out[c.row_off : c.row_off + c.height, c.col_off : c.col_off + c.width] = window[t.crop]
    np.testing.assert_array_equal(out, raster)


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 300), st.integers(1, 300), st.integers(1, 64), st.integers(1, 400), st.integers(0, 2**32 - 1))
def test_tile_thumbnails_assemble_into_the_decimated_raster(height, width, tile, max_px, seed):
    """Each tile's share of the thumbnail, placed where thumbnail_slices says, rebuilds raster[f//2::f, f//2::f]."""
    raster = np.random.default_rng(seed).integers(0, 255, (height, width))
    f = thumbnail_factor(height, width, max_px)
    assert max(height // f, width // f) <= max_px
    thumb = np.full((height // f, width // f), -1)
    hits = np.zeros(thumb.shape, np.int64)
    for t in tile_grid(height, width, tile, 0):
        (sr, sc), (dr, dc) = thumbnail_slices(t.core, height, width, f)
        c = t.core
        thumb[dr, dc] = raster[c.row_off : c.row_off + c.height, c.col_off : c.col_off + c.width][sr, sc]
        hits[dr, dc] += 1
    assert (hits == 1).all()
    np.testing.assert_array_equal(thumb, raster[f // 2 :: f, f // 2 :: f][: height // f, : width // f])
