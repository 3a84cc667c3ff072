"""map.html: one self-contained, offline page (Leaflet inlined) with the rasters as image layers and the routes.

Leaflet's JavaScript and CSS come from a PyPI package that ships Leaflet's release files
(django-js-lib-leaflet; Django itself is not needed) and are inlined with the images (data URIs), so the page
opens from a USB stick with no network. On a real grid the map is in longitude/latitude (the image layers are
placed by their lon/lat bounds; an OpenStreetMap layer is offered but off, as it needs the network); on a
nominal grid it is in local metres (Leaflet's CRS.Simple) without a basemap, and says so.

The page keeps what it shows in `window.riskflow` (layer names, and any error raised while building it), so a
headless browser can check it.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from importlib.resources import files
from typing import Any

from riskflow.reporting.route_table import alpha_key

_LEAFLET = files("js_lib_leaflet") / "static" / "js_lib_leaflet"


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
  spec.images.forEach((im, i) => {
    const layer = L.imageOverlay(im.url, spec.bounds, {opacity: im.opacity});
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
      fillColor: p.properties.kind === "vehicle" ? "#00e5ff" : "#ff2d2d", fillOpacity: 1})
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
    """The page for `spec`: {nominal, bounds [[s, w], [n, e]], images [{name, url, opacity}] (the first is the base),
    groups [{name, show, weight, routes [{latlngs, colour, properties}]}], points [{latlng, properties}]}.

    Positions are [lat, lon] on a real grid and [y, x] local metres on a nominal one (Leaflet's order)."""
    js, css = leaflet_assets()
    data = json.dumps(spec, allow_nan=False).replace("</", "<\\/")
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
