"""The tile grid: core tiles that partition the mosaic, each read with a halo of context.

The network runs on core + halo and keeps the core, so tile seams vanish when
the halo covers the receptive field that matters. A read that would stick out of
the mosaic is moved inside it where the mosaic is large enough: an edge tile then
sees real imagery (a wider halo on its inner side) instead of the boundless fill,
and every read of a mosaic without nodata is all valid pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

from rasterio.windows import Window


@dataclass(frozen=True)
class Tile:
    """One core tile at grid position (row, col) and the window read around it."""

    row: int
    col: int
    core: Window  # in mosaic pixels
    read: Window  # core grown by the halo, moved inside the mosaic where it fits; else past it (boundless read)

    @property
    def crop(self) -> tuple[slice, slice]:
        """Where the core lies inside the read window."""
        r0 = int(self.core.row_off - self.read.row_off)
        c0 = int(self.core.col_off - self.read.col_off)
        return slice(r0, r0 + int(self.core.height)), slice(c0, c0 + int(self.core.width))

    @property
    def key(self) -> str:
        return f"{self.row:05d}_{self.col:05d}"


def tile_grid(height: int, width: int, tile: int, halo: int) -> list[Tile]:
    """Core tiles of size `tile` (the last row/column may be smaller) covering every pixel exactly once.

    Each read is the core grown by `halo` on every side, shifted along an axis to lie inside the mosaic where the
    mosaic is at least as long as the read on it; where it is shorter the read is centred on the core (boundless).
    """
    if tile < 1 or halo < 0:
        raise ValueError(f"tile must be ≥ 1 and halo ≥ 0 (got tile={tile}, halo={halo})")
    tiles = []
    for i, r0 in enumerate(range(0, height, tile)):
        for j, c0 in enumerate(range(0, width, tile)):
            h, w = min(tile, height - r0), min(tile, width - c0)
            core = Window(c0, r0, w, h)
            read = Window(_inside(c0 - halo, w + 2 * halo, width), _inside(r0 - halo, h + 2 * halo, height), w + 2 * halo, h + 2 * halo)
            tiles.append(Tile(i, j, core, read))
    return tiles


def _inside(start: int, size: int, length: int) -> int:
    """`start` moved so that [start, start + size) lies in [0, length), where size ≤ length."""
    return min(max(start, 0), length - size) if size <= length else start


def thumbnail_factor(height: int, width: int, max_px: int) -> int:
    """The decimation f that brings the longer side to at most max_px (f ≥ 1)."""
    if max_px < 1:
        raise ValueError(f"max_px must be ≥ 1, not {max_px}")
    return max(1, -(-max(height, width) // max_px))


def thumbnail_slices(core: Window, height: int, width: int, f: int) -> tuple[tuple[slice, slice], tuple[slice, slice]]:
    """Where a core tile's pixels land in the mosaic decimated by f (nearest, sampled at the cell centres).

    Thumbnail cell k of an axis of n pixels samples pixel k·f + f//2, for k < n // f. Returns the
    slices of the core (relative to it) to take, and the thumbnail slices they fill; every
    thumbnail cell is filled by exactly one tile.
    """

    def axis(off: int, size: int, n: int) -> tuple[slice, slice]:
        k0 = max(0, -(-(off - f // 2) // f))  # first cell whose sample lies at or after off
        k1 = max(k0, min(n // f, -(-(off + size - f // 2) // f)))
        start = k0 * f + f // 2 - off
        return slice(start, start + (k1 - k0 - 1) * f + 1 if k1 > k0 else start, f), slice(k0, k1)

    src_r, dst_r = axis(int(core.row_off), int(core.height), height)
    src_c, dst_c = axis(int(core.col_off), int(core.width), width)
    return (src_r, src_c), (dst_r, dst_c)
