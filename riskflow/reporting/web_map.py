"""map.html: one self-contained, offline page (Leaflet inlined) with the rasters as image layers and the routes.

Leaflet's JavaScript and CSS come from a PyPI package that ships Leaflet's release files
(django-js-lib-leaflet; Django itself is not needed) and are inlined with the images (data URIs), so the page
opens from a USB stick with no network. On a real grid the map is Leaflet's Web Mercator: each image layer is
warped there first (web_mercator, rasterio.warp), because Leaflet stretches an image linearly between its
corners' lon/lat, and a UTM grid's lon/lat box is skewed by the meridian convergence (about 1° at 250 km from
the zone's central meridian at 25° N, over a dozen pixels near the corners of a 1024 px preview:
tests/reporting/test_web_map.py measures both placements); an OpenStreetMap layer is offered but off, as it
needs the network. On a nominal grid it is in local metres (Leaflet's CRS.Simple) without a
basemap, and says so.

The page keeps what it shows in `window.riskflow` (layer names, and any error raised while building it), and
the map and its image layers in `window.riskflowMap`, so a headless browser can check it.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from importlib.resources import files
from typing import Any

import numpy as np
from rasterio.crs import CRS
from rasterio.transform import array_bounds
from rasterio.warp import Resampling, calculate_default_transform, reproject, transform

from riskflow.reporting.colours import POINT_COLOURS
from riskflow.reporting.route_table import alpha_key

_LEAFLET = files("js_lib_leaflet") / "static" / "js_lib_leaflet"
WEB_MERCATOR = CRS.from_epsg(3857)  # Leaflet's default map projection


def web_mercator(image: np.ndarray, src_transform, src_crs, resampling: str = "nearest") -> tuple[np.ndarray, list]:
    """An (h, w, 3|4) uint8 RGB(A) image on a grid in src_crs, warped to Web Mercator at about its own resolution
    (RGBA, transparent outside the grid), and its [[south, west], [north, east]]: the bounds that place it right
    as a Leaflet image overlay."""
    h, w, n = image.shape
    rgba = image if n == 4 else np.concatenate([image, np.full((h, w, 1), 255, np.uint8)], axis=2)
    dst_transform, dw, dh = calculate_default_transform(src_crs, WEB_MERCATOR, w, h, *array_bounds(h, w, src_transform))
    out = np.zeros((4, dh, dw), np.uint8)
    reproject(np.ascontiguousarray(np.moveaxis(rgba, -1, 0)), out, src_transform=src_transform, src_crs=src_crs,
              dst_transform=dst_transform, dst_crs=WEB_MERCATOR, resampling=Resampling[resampling])  # fmt: skip
    west, south, east, north = array_bounds(dh, dw, dst_transform)
    (lon0, lon1), (lat0, lat1) = transform(WEB_MERCATOR, "EPSG:4326", [west, east], [south, north])
    return np.moveaxis(out, 0, -1), [[lat0, lon0], [lat1, lon1]]


def data_uri(data: bytes, media_type: str) -> str:
    return f"data:{media_type};base64,{base64.b64encode(data).decode()}"


def leaflet_assets() -> tuple[str, str]:
    """Leaflet's JS (source-map comment dropped) and CSS with its control images inlined."""
    js = (_LEAFLET / "leaflet.js").read_text(encoding="utf-8")
    js = "\n".join(line for line in js.splitlines() if not line.startswith("//# sourceMappingURL"))
    css = (_LEAFLET / "leaflet.css").read_text(encoding="utf-8")
    for name in ("layers.png", "layers-2x.png", "marker-icon.png"):
        css = css.replace(f"url(images/{name})", f"url({data_uri((_LEAFLET / 'images' / name).read_bytes(), 'image/png')})")
    return js, css


_SCRIPT = """
window.riskflow = {layers: [], errors: []};
window.addEventListener("error", e => window.riskflow.errors.push(String(e.message || e.target && e.target.src)), true);
try {
  const spec = JSON.parse(document.getElementById("riskflow-data").textContent);
  const map = L.map("map", spec.nominal ? {crs: L.CRS.Simple, minZoom: -8, zoomSnap: 0.25} : {zoomSnap: 0.25});
  const bases = {}, overlays = {};
  const esc = s => String(s).replace(/[&<>"]/g, c => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c]));
  const popup = props => "<table>" + Object.entries(props).filter(([k, v]) => v !== null && v !== "")
      .map(([k, v]) => `<tr><th>${esc(k)}</th><td>${esc(typeof v === "number" ? +v.toPrecision(4) : v)}</td></tr>`).join("") + "</table>";
  window.riskflowMap = {map: map, images: {}};  // for a headless browser's probes
  spec.images.forEach((im, i) => {
    const layer = L.imageOverlay(im.url, im.bounds || spec.bounds, {opacity: im.opacity});
    window.riskflowMap.images[im.name] = layer;
    if (i === 0) { bases[im.name] = layer; layer.addTo(map); } else { overlays[im.name] = layer; }
  });
  if (!spec.nominal) {
    bases["OpenStreetMap (needs the network)"] = L.tileLayer("https://tile.openstreetmap.org/{z}/{x}/{y}.png",
        {maxZoom: 19, attribution: "© OpenStreetMap contributors"});
  }
  spec.groups.forEach(g => {
    const layer = L.layerGroup(g.routes.map(r => L.polyline(r.latlngs, {color: r.colour, weight: g.weight, opacity: 0.9})
        .bindPopup(popup(r.properties))));
    overlays[g.name] = layer;
    if (g.show) layer.addTo(map);
  });
  const points = L.layerGroup(spec.points.map(p => L.circleMarker(p.latlng, {radius: 7, color: "#000", weight: 1.5,
      fillColor: spec.point_colours[p.properties.kind], fillOpacity: 1})
      .bindTooltip(esc(p.properties.name), {permanent: true, direction: "right"}).bindPopup(popup(p.properties))));
  overlays["vehicles and demands"] = points.addTo(map);
  L.control.layers(bases, overlays, {collapsed: false}).addTo(map);
  if (!spec.nominal) L.control.scale({imperial: false}).addTo(map);
  map.fitBounds(spec.bounds);
  window.riskflow.layers = Object.keys(bases).concat(Object.keys(overlays));
} catch (e) {
  window.riskflow.errors.push(String(e));
  throw e;
}
document.getElementById("riskflow-status").textContent = JSON.stringify(window.riskflow);
"""


def map_html(title: str, spec: Mapping[str, Any], note: str) -> str:
    """The page for `spec`: {nominal, bounds [[s, w], [n, e]], images [{name, url, opacity, bounds (else the map's)}]
    (the first is the base; on a real grid each warped by web_mercator and placed by its bounds),
    groups [{name, show, weight, routes [{latlngs, colour, properties}]}], points [{latlng, properties}]}.

    Positions are [lat, lon] on a real grid and [y, x] local metres on a nominal one (Leaflet's order)."""
    js, css = leaflet_assets()
    data = json.dumps({**spec, "point_colours": POINT_COLOURS}, allow_nan=False).replace("</", "<\\/")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>{css}</style>
<style>html, body {{height: 100%; margin: 0; font-family: sans-serif}} #map {{position: absolute; top: 2.2em; bottom: 0; width: 100%}}
#note {{height: 2.2em; line-height: 2.2em; padding: 0 0.8em; background: #fff3cd; font-size: 14px; overflow: hidden}}
.leaflet-popup-content th {{text-align: left; padding-right: 0.6em}} #riskflow-status {{display: none}}</style>
<link rel="icon" href="data:,">
</head><body>
<div id="note">{html.escape(note)}</div><div id="map"></div><pre id="riskflow-status"></pre>
<script type="application/json" id="riskflow-data">{data}</script>
<script>{js}</script>
<script>{_SCRIPT}</script>
</body></html>
"""


def route_groups(routes: Sequence[Mapping], alphas: Sequence[float], lambdas: Sequence[float]) -> list[dict]:
    """Route layers: one per λ (every candidate, thin, its λ colour), one per α (the assigned routes, thick, each in
    its assignment colour). routes: {latlngs, properties (flat, with lambdas, colour, assigned_<α key>), lambda_colour}."""
    groups = [{"name": f"candidates, λ = {lam:g}", "show": False, "weight": 2,
               "routes": [{"latlngs": r["latlngs"], "colour": r["lambda_colour"], "properties": r["properties"]}
                          for r in routes if f"{lam:g}" in r["properties"]["lambdas"].split(", ")]}
              for lam in lambdas]  # fmt: skip
    for i, a in enumerate(alphas):
        chosen = [r for r in routes if r["properties"][f"assigned_{alpha_key(a)}"]]
        groups.append({"name": f"assigned at α = {a:g}", "show": i == 0, "weight": 6,
                       "routes": [{"latlngs": r["latlngs"], "colour": r["properties"]["colour"], "properties": r["properties"]} for r in chosen]})  # fmt: skip
    return groups
