"""The routes as GeoJSON (RFC 7946, WGS84): a LineString per candidate path, a Point per start and demand, and a checker."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from riskflow.jsonable import jsonable


def _positions(lonlat: Any, what: str) -> list[list[float]]:
    arr = np.asarray(lonlat, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{what}: lonlat must be (n, 2), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what}: lonlat has non-finite coordinates")
    return np.round(arr, 7).tolist()


def paths_geojson(paths: Sequence[Mapping], points: Sequence[Mapping], properties: Mapping) -> dict:
    """RFC 7946 FeatureCollection: a LineString per path, a Point per start/demand, with a bbox.

    paths: dicts with id, lonlat (n, 2), properties; points: dicts with name, kind, lonlat (2,),
    properties. Coordinates are [lon, lat] rounded to 1e-7°. The run's properties go into a
    top-level "riskflow" foreign member. Raises ValueError on invalid input.
    """
    features = []
    for p in paths:
        coords = _positions(p["lonlat"], f"path {p['id']!r}")
        props = {"feature": "path", "id": p["id"], **dict(p.get("properties") or {})}
        features.append({"type": "Feature", "id": jsonable(p["id"]),
                         "geometry": {"type": "LineString", "coordinates": coords}, "properties": jsonable(props)})
    for pt in points:
        (coord,) = _positions(np.reshape(np.asarray(pt["lonlat"], dtype=float), (1, -1)), f"point {pt['name']!r}")
        props = {"feature": pt["kind"], "name": pt["name"], **dict(pt.get("properties") or {})}
        features.append({"type": "Feature", "id": jsonable(pt["name"]),
                         "geometry": {"type": "Point", "coordinates": coord}, "properties": jsonable(props)})
    all_xy = [c for f in features for c in (f["geometry"]["coordinates"] if f["geometry"]["type"] == "LineString"
                                            else [f["geometry"]["coordinates"]])]
    obj: dict[str, Any] = {"type": "FeatureCollection", "features": features, "riskflow": jsonable(properties)}
    if all_xy:
        a = np.asarray(all_xy)
        obj["bbox"] = [float(v) for v in (*a.min(axis=0), *a.max(axis=0))]
    check_geojson(obj)
    return obj


def _check_position(pos: Any, where: str) -> None:
    if not isinstance(pos, (list, tuple)) or len(pos) not in (2, 3):
        raise ValueError(f"{where}: a position is 2 or 3 numbers, got {pos!r}")
    for v in pos:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{where}: position has a non-finite or non-numeric value {v!r}")
    lon, lat = pos[0], pos[1]
    if not -180 <= lon <= 180:
        raise ValueError(f"{where}: longitude {lon} outside [-180, 180]")
    if not -90 <= lat <= 90:
        raise ValueError(f"{where}: latitude {lat} outside [-90, 90]")


def _check_geometry(geom: Any, where: str) -> list:
    """Validate one geometry; returns its positions."""
    if not isinstance(geom, Mapping):
        raise ValueError(f"{where}: geometry must be an object or null")
    if "crs" in geom:
        raise ValueError(f"{where}: RFC 7946 forbids a 'crs' member")
    kind = geom.get("type")
    if kind == "GeometryCollection":
        if not isinstance(geom.get("geometries"), list):
            raise ValueError(f"{where}: GeometryCollection needs a 'geometries' array")
        return [p for i, g in enumerate(geom["geometries"]) for p in _check_geometry(g, f"{where}.geometries[{i}]")]
    coords = geom.get("coordinates")
    depth = {"Point": 0, "MultiPoint": 1, "LineString": 1, "MultiLineString": 2, "Polygon": 2, "MultiPolygon": 3}
    if kind not in depth:
        raise ValueError(f"{where}: unknown geometry type {kind!r}")

    def flatten(c: Any, d: int) -> list:
        if d == 0:
            return [c]
        if not isinstance(c, list):
            raise ValueError(f"{where}: {kind} coordinates are nested wrongly")
        return [p for x in c for p in flatten(x, d - 1)]

    positions = flatten(coords, depth[kind])
    for pos in positions:
        _check_position(pos, f"{where} ({kind})")
    lines = [coords] if kind == "LineString" else coords if kind == "MultiLineString" else []
    if any(len(line) < 2 for line in lines):
        raise ValueError(f"{where}: a LineString needs at least 2 positions")
    rings = coords if kind == "Polygon" else [r for poly in coords for r in poly] if kind == "MultiPolygon" else []
    if any(len(r) < 4 or list(r[0]) != list(r[-1]) for r in rings):
        raise ValueError(f"{where}: a polygon ring needs ≥ 4 positions, first equal to last")
    return positions


def _check_finite(value: Any, where: str) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where}: {value} is not valid JSON")
    if isinstance(value, Mapping):
        for k, v in value.items():
            _check_finite(v, f"{where}.{k}")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_finite(v, f"{where}[{i}]")


def check_geojson(obj: Any) -> None:
    """Raise ValueError where obj breaks RFC 7946 in ways we care about.

    Checks: FeatureCollection/Feature/geometry types and required members, no 'crs'
    anywhere, positions of 2–3 finite numbers with lon ∈ [-180, 180] and lat ∈ [-90, 90],
    ≥ 2 positions per LineString, closed rings, Feature ids string or number, a bbox of
    2·dim finite numbers that contains every position, and no NaN/inf anywhere.
    """
    if not isinstance(obj, Mapping) or obj.get("type") != "FeatureCollection":
        raise ValueError("top level must be an object with type 'FeatureCollection'")
    _check_finite(obj, "$")
    if "crs" in obj:
        raise ValueError("RFC 7946 forbids a 'crs' member")
    features = obj.get("features")
    if not isinstance(features, list):
        raise ValueError("'features' must be an array")
    positions = []
    for i, f in enumerate(features):
        where = f"features[{i}]"
        if not isinstance(f, Mapping) or f.get("type") != "Feature":
            raise ValueError(f"{where}: type must be 'Feature'")
        if "crs" in f:
            raise ValueError(f"{where}: RFC 7946 forbids a 'crs' member")
        if "geometry" not in f or "properties" not in f:
            raise ValueError(f"{where}: a Feature needs 'geometry' and 'properties' members")
        if f["properties"] is not None and not isinstance(f["properties"], Mapping):
            raise ValueError(f"{where}: properties must be an object or null")
        if "id" in f and (isinstance(f["id"], bool) or not isinstance(f["id"], (str, int, float))):
            raise ValueError(f"{where}: id must be a string or a number")
        if f["geometry"] is not None:
            positions += _check_geometry(f["geometry"], f"{where}.geometry")
    if "bbox" in obj:
        bbox = obj["bbox"]
        if not isinstance(bbox, list) or len(bbox) not in (4, 6) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in bbox):
            raise ValueError("bbox must be 4 or 6 numbers")
        n = len(bbox) // 2
        west, south, east, north = bbox[0], bbox[1], bbox[n], bbox[n + 1]
        if south > north:
            raise ValueError(f"bbox south {south} > north {north}")
        for pos in positions:
            inside_lon = west <= pos[0] <= east if west <= east else (pos[0] >= west or pos[0] <= east)
            if not (inside_lon and south <= pos[1] <= north):
                raise ValueError(f"position {pos} lies outside bbox {bbox}")
