"""The GeoPackage's default styles: a `layer_styles` table QGIS reads, QML and SLD encoding the same rules in the
shared colours (QGIS itself applying them is tests/workflow/test_outputs_in_tools.py's)."""

import sqlite3
import xml.etree.ElementTree as ET

import pytest
import shapely

from riskflow.reporting import (
    POINT_COLOURS,
    hex_colour,
    lambda_colours,
    matches,
    points_qml,
    points_sld,
    route_colours,
    route_rules,
    routes_qml,
    routes_sld,
    style_rows,
    write_layers,
)

SLD = "{http://www.opengis.net/sld}"
OGC = "{http://www.opengis.net/ogc}"


def route(rid, lam, p_blocked, assigned=False, colour="#000000", **extra):
    return {"id": rid, "vehicle": "v" + rid, "demand": "d", "lambda": lam, "p_blocked": p_blocked, "assigned": assigned,
            "assigned_alphas": "0.1" if assigned else "", "colour": colour, **extra}  # fmt: skip


@pytest.fixture
def rows():
    tab = {k: hex_colour(c) for k, c in route_colours(["c2"]).items()}
    return [route("c0", 0.0, 0.1), route("c1", 50.0, 0.9), route("c2", 0.0, 0.0, True, tab["c2"]), route("c3", 50.0, 0.2)]


def lambda_hex():
    return {lam: hex_colour(c) for lam, c in lambda_colours([0, 50]).items()}


def test_every_route_meets_exactly_one_rule_in_its_colour(rows):
    rules = route_rules(lambda_hex(), rows)
    for r in rows:
        (rule,) = [x for x in rules if matches(x, r)]
        want = r["colour"] if r["assigned"] else lambda_hex()[r["lambda"]]
        assert rule.colour == want and rule.dashed == (r["p_blocked"] >= 0.5), (r, rule)
        assert rule.width_mm > 1 if r["assigned"] else rule.width_mm < 1
    assert len(rules) == 4  # only the rules some route meets: no dashed λ = 0 rule, no dashed assigned rule


def test_a_fallback_column_makes_fallback_routes_dashed(rows):
    rows = [{**r, "fallback": r["id"] == "c0"} for r in rows]
    rules = route_rules(lambda_hex(), rows)
    (rule,) = [x for x in rules if matches(x, rows[0])]
    assert rule.dashed and "fallback" in rule.label


def test_qml_and_sld_say_the_same_rules(rows):
    rules = route_rules(lambda_hex(), rows)
    qml = ET.fromstring(routes_qml(rules).split("\n", 1)[1])
    renderer = qml.find("renderer-v2")
    assert renderer.get("type") == "RuleRenderer"
    qrules = renderer.findall("rules/rule")
    assert [q.get("label") for q in qrules] == [r.label for r in rules]
    assert qrules[0].get("filter") == '"lambda" = 0.0 AND "assigned" = false AND "p_blocked" < 0.5'
    for q, r in zip(qrules, rules):
        sym = renderer.find(f"symbols/symbol[@name='{q.get('symbol')}']/layer/Option")
        opts = {o.get("name"): o.get("value") for o in sym}
        r8, g8, b8 = (int(v) for v in opts["line_color"].split(",")[:3])
        assert f"#{r8:02x}{g8:02x}{b8:02x}" == r.colour and opts["use_custom_dash"] == ("1" if r.dashed else "0")
    sld = ET.fromstring(routes_sld(rules))
    srules = list(sld.iter(f"{SLD}Rule"))
    assert [s.find(f"{SLD}Name").text for s in srules] == [r.label for r in rules]
    for s, r in zip(srules, rules):
        params = {p.get("name"): p.text for p in s.iter(f"{SLD}CssParameter")}
        assert params["stroke"] == r.colour and ("stroke-dasharray" in params) == r.dashed
        assert s.find(f"{OGC}Filter") is not None


def test_points_are_coloured_by_kind_and_labelled_by_name():
    qml = ET.fromstring(points_qml().split("\n", 1)[1])
    cats = {c.get("value"): c.get("symbol") for c in qml.iter("category")}
    assert set(cats) == set(POINT_COLOURS)
    assert qml.find("labeling/settings/text-style").get("fieldName") == "name"
    sld = ET.fromstring(points_sld())
    fills = [p.text for p in sld.iter(f"{SLD}CssParameter") if p.get("name") == "fill"]
    assert set(POINT_COLOURS.values()) <= set(fills)
    assert [p.text for p in sld.iter(f"{OGC}PropertyName")].count("name") == len(POINT_COLOURS)


def test_the_geopackage_keeps_one_default_style_per_layer(tmp_path, rows):
    rules = route_rules(lambda_hex(), rows)
    lines = [shapely.LineString([(i, 0), (i, 1)]) for i in range(len(rows))]
    path = write_layers(
        tmp_path / "routes.gpkg",
        {"routes": ("LineString", lines, rows), "points": ("Point", [shapely.Point(0, 0)], [{"name": "v0", "kind": "vehicle"}])},
        "EPSG:32640", {"riskflow_job": "t"},
        style_rows({"routes": (routes_qml(rules), routes_sld(rules)), "points": (points_qml(), points_sld())}, "test"),
    )  # fmt: skip
    with sqlite3.connect(path) as db:
        got = db.execute("SELECT f_table_name, f_geometry_column, useAsDefault, styleQML, styleSLD FROM layer_styles").fetchall()
        listed = {r[0] for r in db.execute("SELECT table_name FROM gpkg_contents WHERE data_type = 'attributes'")}
    assert [(t, g, d) for t, g, d, _, _ in got] == [("routes", "geom", 1), ("points", "geom", 1)]
    assert got[0][3] == routes_qml(rules) and got[1][4] == points_sld()
    assert listed == {"layer_styles"}  # an attribute table of the GeoPackage, as QGIS writes it
