"""map.html's image layers are warped to Web Mercator, so a route and the imagery under it stay registered anywhere
in a UTM zone: checked in headless Chromium on a mosaic 250 km east of its zone's central meridian."""

import json

import cv2
import numpy as np
from helpers import SCREENSHOTS, open_in_chromium
from rasterio.crs import CRS
from rasterio.transform import from_origin
from rasterio.warp import transform

from riskflow.reporting import data_uri, map_html, web_mercator

UTM40N = CRS.from_epsg(32640)  # central meridian 57° E
N, PIXEL_M = 1024, 25.0  # a 1024² preview of 25.6 km
MARKER = (255, 0, 0)


def scene():
    """A grey preview, centred 250 km east of the central meridian near 25° N, with a red 3×3 marker at each of 9
    pixels spread over it (near the corners too, where the skew is largest); the markers' UTM centres."""
    t = from_origin(750_000 - N / 2 * PIXEL_M, 2_770_000 + N / 2 * PIXEL_M, PIXEL_M, PIXEL_M)
    img = np.full((N, N, 3), 128, np.uint8)
    rc = [(r, c) for r in (20, N // 2, N - 21) for c in (20, N // 2, N - 21)]
    for r, c in rc:
        img[r - 1 : r + 2, c - 1 : c + 2] = MARKER
    xy = [t * (c + 0.5, r + 0.5) for r, c in rc]
    return img, t, xy


def png(image):
    code = cv2.COLOR_RGBA2BGRA if image.shape[2] == 4 else cv2.COLOR_RGB2BGR
    return data_uri(cv2.imencode(".png", cv2.cvtColor(image, code))[1].tobytes(), "image/png")


def probe_page(tmp_path, name, image, bounds, latlngs):
    """map.html with one image layer and one route; in the browser, each route vertex's position over the image as
    fractions of its width and height, measured in Leaflet's layer pixels two zoom levels in (where a screen pixel
    is smaller than an image pixel)."""
    spec = {"nominal": False, "bounds": bounds, "points": [],
            "images": [{"name": "mosaic", "url": png(image), "opacity": 1, "bounds": bounds}],
            "groups": [{"name": "route", "show": True, "weight": 2,
                        "routes": [{"latlngs": latlngs, "colour": "#0000ff", "properties": {"id": "c0"}}]}]}  # fmt: skip
    probe = f"""<script>
const m = window.riskflowMap.map, b = window.riskflowMap.images["mosaic"].getBounds();
m.setZoom(m.getZoom() + 2, {{animate: false}});
const nw = m.latLngToLayerPoint(b.getNorthWest()), se = m.latLngToLayerPoint(b.getSouthEast());
window.riskflow.probe = {json.dumps(latlngs)}.map(v => {{ const p = m.latLngToLayerPoint(v);
  return [(p.x - nw.x) / (se.x - nw.x), (p.y - nw.y) / (se.y - nw.y)]; }});
document.getElementById("riskflow-status").textContent = JSON.stringify(window.riskflow);
</script></body>"""
    page = tmp_path / f"{name}.html"
    page.write_text(map_html(name, spec, "probe").replace("</body>", probe))
    status = open_in_chromium(page, SCREENSHOTS / f"{name}.png")
    h, w = image.shape[:2]
    return [(fy * h, fx * w) for fx, fy in status["probe"]]


def misses(image, at):
    """For each (row, col) in image pixels, how far (in pixels) the nearest marker pixel's centre is from it."""
    rr, cc = np.nonzero(np.all(image[..., :3] == MARKER, axis=-1))
    return [float(np.min(np.hypot(rr + 0.5 - r, cc + 0.5 - c))) for r, c in at]


def test_routes_and_warped_imagery_coincide_far_from_the_central_meridian(tmp_path):
    img, t, xy = scene()
    lon, lat = transform(UTM40N, "EPSG:4326", [p[0] for p in xy], [p[1] for p in xy])
    latlngs = [[la, lo] for la, lo in zip(lat, lon)]
    assert min(lon) > 57 + 2.2  # 250 km east of 57° E at 25° N: more than 2° of longitude

    warped, bounds = web_mercator(img, t, UTM40N, "nearest")
    assert warped.shape[2] == 4 and warped[0, 0, 3] == 0 and warped[N // 2, N // 2, 3] == 255  # transparent outside
    got = misses(warped, probe_page(tmp_path, "map_warped", warped, bounds, latlngs))
    assert max(got) <= 1.0, got  # within one preview pixel at every vertex

    # The control: the unwarped preview placed by its lon/lat box, as map.html did, misses the corners.
    left, top = t * (0, 0)
    right, bottom = t * (N, N)
    blon, blat = transform(UTM40N, "EPSG:4326", [left, left, right, right], [bottom, top, bottom, top])
    box = [[min(blat), min(blon)], [max(blat), max(blon)]]
    skewed = misses(img, probe_page(tmp_path, "map_unwarped", img, box, latlngs))
    assert max(skewed) > 3.0, skewed
    print(f"\nroute vertex to marker: warped ≤ {max(got):.2f} px, unwarped up to {max(skewed):.2f} px")
