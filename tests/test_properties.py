"""Properties for any input: the tile grid, path cost, and run-folder confinement.

CVaR's monotonicity in α and its bounds are tested in tests/test_risk.py and the
solvers' partition matroid in tests/test_assignment.py (docs/bad-inputs.md
lists where each property lives).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from riskflow.path_samples import path_weights
from riskflow.planning import search_demand
from riskflow.tiling import thumbnail_factor, thumbnail_slices, tile_grid
from workflow.rundir import RunDir

# --- the tile grid -----------------------------------------------------------------------------------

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
    """Reading each tile's window (boundless) and keeping its crop gives back exactly the raster."""
    raster = np.random.default_rng(seed).integers(0, 255, (height, width))
    padded = np.pad(raster, halo, constant_values=-1)  # a boundless read: the halo past the edges is fill
    out = np.full_like(raster, -2)
    for t in tile_grid(height, width, tile, halo):
        c, r = t.core, t.read
        assert (r.row_off, r.col_off) == (c.row_off - halo, c.col_off - halo)
        assert (r.height, r.width) == (c.height + 2 * halo, c.width + 2 * halo)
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


# --- path cost -----------------------------------------------------------------------------------------


@st.composite
def cost_fields(draw):
    """A small cost field with some impassable cells and two distinct passable points."""
    shape = (draw(st.integers(2, 12)), draw(st.integers(2, 12)))
    cost = draw(arrays(np.float64, shape, elements=st.floats(0.1, 10.0)))
    walls = draw(arrays(np.bool_, shape, elements=st.sampled_from([False, False, False, True])))
    cost[walls] = np.inf
    free = np.argwhere(np.isfinite(cost))
    assume(len(free) >= 2)
    i, j = draw(st.lists(st.integers(0, len(free) - 1), min_size=2, max_size=2, unique=True))
    return cost, tuple(int(v) for v in free[i]), tuple(int(v) for v in free[j])


def step_rule(rows, cols, cost) -> float:
    """A path's cost by the design's definition: Σ over steps |d|·(c_a + c_b)/2."""
    c = cost[rows, cols]
    return float((np.hypot(np.diff(rows), np.diff(cols)) * (c[:-1] + c[1:]) / 2).sum())


@settings(max_examples=80, deadline=None)
@given(cost_fields())
def test_path_cost_is_symmetric(field):
    cost, a, b = field
    ab = search_demand(cost, b, {"v": a})["v"]
    ba = search_demand(cost, a, {"v": b})["v"]
    assert (ab is None) == (ba is None)
    if ab is not None:
        assert ab.cost == pytest.approx(ba.cost, rel=1e-12)
        assert step_rule(ab.rows, ab.cols, cost) == pytest.approx(ab.cost, rel=1e-12)


@settings(max_examples=80, deadline=None)
@given(cost_fields(), st.floats(0.0, 5.0), st.floats(0.0, 5.0), st.integers(0, 2**32 - 1), st.floats(0.1, 10.0))
def test_path_cost_is_linear_in_cell_costs(field, alpha, beta, seed, k):
    """W prices a path as a linear function of its cells, the one MCP optimises; scaling costs scales optima."""
    cost, a, b = field
    found = search_demand(cost, b, {"v": a})["v"]
    assume(found is not None)
    W, pixels = path_weights([found], cost.shape)
    other = np.random.default_rng(seed).uniform(0.1, 10.0, cost.shape)
    mixed = np.where(np.isfinite(cost), alpha * np.where(np.isfinite(cost), cost, 0.0) + beta * other, np.inf)

    def price(c: np.ndarray) -> float:
        return float((W @ c.ravel()[pixels])[0])

    assert price(cost) == pytest.approx(found.cost, rel=1e-12)
    assert price(mixed) == pytest.approx(alpha * price(cost) + beta * price(other), rel=1e-12, abs=1e-12)
    assert price(other) == pytest.approx(step_rule(found.rows, found.cols, other), rel=1e-12)
    scaled = search_demand(k * cost, b, {"v": a})["v"]
    assert scaled.cost == pytest.approx(k * found.cost, rel=1e-9)


# --- the run folder --------------------------------------------------------------------------------------

parts = st.sampled_from(["..", ".", "a", "b", "c.tif", "", "/tmp", "/"])


@settings(max_examples=150, deadline=None)
@given(st.lists(parts, min_size=1, max_size=6))
def test_run_folder_confines_names(tmp_path_factory, segments):
    """RunDir.file returns a path inside the run folder, or refuses a name that would leave it."""
    root = (tmp_path_factory.getbasetemp() / "confine" / "run").resolve()
    rd = RunDir(root)
    name = "/".join(segments)
    target = Path(os.path.normpath(os.path.join(root, name)))
    if target.is_relative_to(root):
        assert rd.file(name) == target
    else:
        with pytest.raises(ValueError, match="outside the run folder"):
            rd.file(name)


def test_run_folder_refuses_a_symlink_out(tmp_path):
    (tmp_path / "elsewhere").mkdir()
    rd = RunDir(tmp_path / "run")
    (tmp_path / "run/figures").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(ValueError, match="outside the run folder"):
        rd.file("figures/paths.png")
    for name in ("../x", "/etc/passwd", "a/../../x"):
        with pytest.raises(ValueError, match="outside the run folder"):
            rd.file(name)
