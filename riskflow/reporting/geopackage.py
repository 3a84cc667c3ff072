"""Routes and points as two layers of one GeoPackage (pyogrio, which ships its own GDAL), written atomically.

A GIS opens routes.gpkg without asking which sublayer to load (the reason paths.geojson, which mixes lines and
points, is not enough), and every column is typed: text, integer, real or boolean, from the Python values.
"""

from __future__ import annotations

import errno
import os
import resource
import shutil
import warnings
from collections.abc import Mapping, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pyogrio.errors
import pyogrio.raw
import shapely

from riskflow.raster import atomic_path


def _column(values: list[Any]) -> np.ndarray:
    """A typed column: bool, int64, float64 (None → NaN → null), datetime (UTC, naive) or str."""
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, datetime) for v in present) and len(present) == len(values):
        return np.array(values, dtype="datetime64[ms]")
    if present and all(isinstance(v, bool) for v in present) and len(present) == len(values):
        return np.array(values, dtype=bool)
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present) and len(present) == len(values):
        return np.array(values, dtype=np.int64)
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64)
    return np.array(["" if v is None else str(v) for v in values], dtype=object)


def write_layers(path: str | os.PathLike, layers: Mapping[str, tuple[str, Sequence, Sequence[Mapping]]], crs_wkt: str | None,
                 metadata: Mapping[str, str], styles: Sequence[Mapping[str, Any]] = ()) -> Path:  # fmt: skip
    """Write layers {name: (geometry type, shapely geometries, rows of flat attributes)} to a GeoPackage.

    crs_wkt None writes no CRS (a nominal grid's local metres); metadata goes on every layer; `styles`
    (riskflow.reporting.layer_styles.style_rows) become the `layer_styles` table that QGIS reads."""
    path = Path(path)
    with atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.filterwarnings("ignore", ".*(extension should be|non conformant file extension)")  # the temporary name's
        tmp.unlink()  # GDAL creates the GeoPackage itself
        try:
            for i, (name, (geom_type, geoms, rows)) in enumerate(layers.items()):
                keys = list(rows[0]) if rows else []
                pyogrio.raw.write(
                    tmp, np.asarray(shapely.to_wkb(list(geoms)), dtype=object), [_column([r[k] for r in rows]) for k in keys], keys,
                    layer=name, driver="GPKG", geometry_type=geom_type, crs=crs_wkt, append=i > 0, layer_metadata=dict(metadata),
                )  # fmt: skip
            if styles:  # an attribute table, its key named "id" as QGIS names it
                keys = list(styles[0])
                pyogrio.raw.write(tmp, None, [_column([r[k] for r in styles]) for k in keys], keys, layer="layer_styles",
                                  driver="GPKG", geometry_type=None, append=True, layer_options={"FID": "id"})  # fmt: skip
        except (pyogrio.errors.DataSourceError, pyogrio.errors.DataLayerError) as e:
            cause = _out_of_room(tmp)
            if cause is None:
                raise
            raise OSError(cause, os.strerror(cause), str(path)) from e
        finally:
            for side in ("-journal", "-wal", "-shm"):  # SQLite's own files beside a GeoPackage it failed to finish
                tmp.with_name(tmp.name + side).unlink(missing_ok=True)
    return path


def _out_of_room(tmp: Path) -> int | None:
    """EFBIG or ENOSPC when a failed GDAL write ran into the process's file-size limit or a full disk (GDAL's own
    message only says that an SQLite statement failed), else None."""
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    size = tmp.stat().st_size if tmp.exists() else 0
    if soft != resource.RLIM_INFINITY and size + 65536 >= soft:
        return errno.EFBIG
    if shutil.disk_usage(tmp.parent).free < 1 << 20:
        return errno.ENOSPC
    return None
