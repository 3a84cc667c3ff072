"""Rasters and their geometry: what every stage that reads or writes a raster shares.

geo: a mosaic's grid (CRS, transform, ground pixel size) and points in its CRS, lon/lat or pixels;
gdal_paths: GDAL virtual paths kept as written, and what is no file to read (a FIFO, a symlink loop); tiling: the core + halo tile grid; downsampling:
NaN-aware block means for previews; geotiff: the GeoTIFF/COG creation options; block_check: every
data block decodes, GDAL's complaints and DEFLATE checksums included (`validate --deep`, and each read of
a run); atomic: outputs written under a temporary name, then renamed; sparse_labels: labels a person drew
(a vector layer or a raster) burnt onto the mosaic's grid.
"""

import lazy_loader

__getattr__, __dir__, __all__ = lazy_loader.attach(
    __name__,
    submod_attrs={
        'atomic': ['WRITING', 'atomic_path', 'writing'],
        'block_check': ['check_blocks', 'gdal_complaints', 'read_checked'],
        'downsampling': ['block_mean', 'block_nanmean'],
        'gdal_paths': ['file_problem', 'is_virtual', 'local_file', 'resolve'],
        'geo': ['GeoError', 'Grid', 'points_to_pixels', 'read_grid'],
        'geotiff': ['cog_options', 'gtiff_options'],
        'sparse_labels': ['SparseLabels', 'SparseLabelsError', 'read_sparse_labels'],
        'tiling': ['Tile', 'thumbnail_factor', 'thumbnail_slices', 'tile_grid'],
    },
)
