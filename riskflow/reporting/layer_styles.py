"""The default styles stored inside routes.gpkg, which QGIS applies by itself when a layer is added.

A GeoPackage keeps them in a `layer_styles` table (the table QGIS and GDAL-based tools read: one row per
layer with a QGIS style, QML, and an OGC Styled Layer Descriptor, SLD, for other clients). Both encode the
same rules, in the colours every output shares (riskflow.reporting.colours):

- routes: each candidate thin in its λ's colour on the λ ramp; each assigned route thick in its
  assignment colour; a route blocked in at least BLOCKED_SHARE of the MC samples (or a fallback route,
  where the layer has a `fallback` column) dashed; one legend entry per rule that some route meets;
- points: vehicles and demands in their colours, labelled by name.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

from matplotlib.colors import to_rgb

from riskflow.reporting.colours import POINT_COLOURS

BLOCKED_SHARE = 0.5  # a route blocked in at least this share of the samples is drawn dashed
CANDIDATE_MM, ASSIGNED_MM = 0.5, 1.6  # line widths
DASH_MM = (3.0, 1.5)  # dash and gap
QML_DOCTYPE = "<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>\n"
SLD_NS = {"": "http://www.opengis.net/sld", "ogc": "http://www.opengis.net/ogc", "xlink": "http://www.w3.org/1999/xlink",
          "xsi": "http://www.w3.org/2001/XMLSchema-instance"}  # fmt: skip
Condition = tuple[str, str, Any]  # (field, "=" | "<" | ">=", value): a rule's filter is their conjunction


@dataclass(frozen=True)
class Rule:
    """One legend entry: the features that meet every condition of `conditions` and, when `any_of` is not
    empty, at least one of `any_of`, drawn in `colour` ('#rrggbb')."""

    label: str
    conditions: tuple[Condition, ...]
    colour: str
    width_mm: float = CANDIDATE_MM
    dashed: bool = False
    any_of: tuple[Condition, ...] = ()


def _holds(row: Mapping[str, Any], c: Condition) -> bool:
    field, op, value = c
    v = row.get(field)
    if v is None:
        return False
    return {"=": v == value, "<": v < value, ">=": v >= value}[op]


def matches(rule: Rule, row: Mapping[str, Any]) -> bool:
    """Whether a feature's attributes meet the rule (what QGIS's expression and the OGC filter select)."""
    return all(_holds(row, c) for c in rule.conditions) and (not rule.any_of or any(_holds(row, c) for c in rule.any_of))


def route_rules(lambda_colours: Mapping[float, str], rows: Sequence[Mapping[str, Any]]) -> list[Rule]:
    """The routes' rules for these route rows (riskflow.reporting.route_table): each candidate not assigned in
    its first λ's colour, each assigned route by id in its own `colour`; each solid, or dashed where the route
    is blocked in ≥ BLOCKED_SHARE of the samples or is a fallback route. Only the rules some route meets."""
    fallback = any("fallback" in r for r in rows)
    solid: tuple[Condition, ...] = (("p_blocked", "<", BLOCKED_SHARE), *((("fallback", "=", False),) if fallback else ()))
    dashed: tuple[Condition, ...] = (("p_blocked", ">=", BLOCKED_SHARE), *((("fallback", "=", True),) if fallback else ()))
    how = ", blocked or fallback" if fallback else ", blocked"
    rules = []
    for lam, colour in sorted(lambda_colours.items()):
        which = (("lambda", "=", float(lam)), ("assigned", "=", False))
        rules.append(Rule(f"candidate, λ = {lam:g}", which + solid, colour, CANDIDATE_MM))
        rules.append(Rule(f"candidate, λ = {lam:g}{how}", which, colour, CANDIDATE_MM, True, dashed))
    for r in rows:
        if r["assigned"]:
            label = f"assigned: {r['vehicle']} → {r['demand']} (α = {r['assigned_alphas']})"
            rules.append(Rule(label, (("id", "=", r["id"]), *solid), r["colour"], ASSIGNED_MM))
            rules.append(Rule(f"{label}{how}", (("id", "=", r["id"]),), r["colour"], ASSIGNED_MM, True, dashed))
    return [rule for rule in rules if any(matches(rule, r) for r in rows)]


# --- QGIS expressions and OGC filters -----------------------------------------------------------


def _literal(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return "'" + v.replace("'", "''") + "'"
    return repr(float(v))


def _expr(c: Condition) -> str:
    return f'"{c[0]}" {c[1]} {_literal(c[2])}'


def qgis_filter(rule: Rule) -> str:
    """The rule's selection as a QGIS expression."""
    parts = [_expr(c) for c in rule.conditions]
    if rule.any_of:
        parts.append("(" + " OR ".join(_expr(c) for c in rule.any_of) + ")")
    return " AND ".join(parts)


def _ogc(parent: ET.Element, c: Condition) -> None:
    field, op, value = c
    tag = {"=": "PropertyIsEqualTo", "<": "PropertyIsLessThan", ">=": "PropertyIsGreaterThanOrEqualTo"}[op]
    cmp = ET.SubElement(parent, f"ogc:{tag}")
    ET.SubElement(cmp, "ogc:PropertyName").text = field
    ET.SubElement(cmp, "ogc:Literal").text = ("1" if value else "0") if isinstance(value, bool) else (value if isinstance(value, str) else f"{value:g}")


def ogc_filter(parent: ET.Element, rule: Rule) -> None:
    """The rule's selection as an <ogc:Filter> under `parent` (booleans as 1/0, as SQLite stores them)."""
    f = ET.SubElement(parent, "ogc:Filter")
    n = len(rule.conditions) + bool(rule.any_of)
    node = ET.SubElement(f, "ogc:And") if n > 1 else f
    for c in rule.conditions:
        _ogc(node, c)
    if rule.any_of:
        either = ET.SubElement(node, "ogc:Or") if len(rule.any_of) > 1 else node
        for c in rule.any_of:
            _ogc(either, c)


# --- QML ------------------------------------------------------------------------------------------


def _rgba(hex_colour: str, alpha: int = 255) -> str:
    r, g, b = (round(255 * v) for v in to_rgb(hex_colour))
    return f"{r},{g},{b},{alpha}"


def _options(parent: ET.Element, values: Mapping[str, str]) -> None:
    opt = ET.SubElement(parent, "Option", type="Map")
    for k, v in values.items():
        ET.SubElement(opt, "Option", name=k, value=v, type="QString")


def _line_symbol(symbols: ET.Element, name: str, rule: Rule) -> None:
    sym = ET.SubElement(symbols, "symbol", type="line", name=name, alpha="0.9", clip_to_extent="1", force_rhr="0")
    layer = ET.SubElement(sym, "layer", {"class": "SimpleLine", "enabled": "1", "locked": "0", "pass": "0"})
    _options(layer, {
        "line_color": _rgba(rule.colour), "line_width": f"{rule.width_mm:g}", "line_width_unit": "MM",
        "line_style": "solid", "use_custom_dash": "1" if rule.dashed else "0",
        "customdash": ";".join(f"{v:g}" for v in DASH_MM), "customdash_unit": "MM",
        "capstyle": "round", "joinstyle": "round",
    })  # fmt: skip


def _marker_symbol(symbols: ET.Element, name: str, colour: str) -> None:
    sym = ET.SubElement(symbols, "symbol", type="marker", name=name, alpha="1", clip_to_extent="1", force_rhr="0")
    layer = ET.SubElement(sym, "layer", {"class": "SimpleMarker", "enabled": "1", "locked": "0", "pass": "0"})
    _options(layer, {"name": "circle", "color": _rgba(colour), "outline_color": "0,0,0,255", "outline_width": "0.3",
                     "outline_width_unit": "MM", "size": "3.5", "size_unit": "MM"})  # fmt: skip


def _root() -> ET.Element:
    return ET.Element("qgis", version="3.22.16", styleCategories="Symbology|Labeling")


def routes_qml(rules: Sequence[Rule]) -> str:
    """A QGIS rule-based renderer with one rule and line symbol per Rule."""
    root = _root()
    renderer = ET.SubElement(root, "renderer-v2", type="RuleRenderer", symbollevels="0", enableorderby="0", forceraster="0")
    tree = ET.SubElement(renderer, "rules", key="root")
    symbols = ET.SubElement(renderer, "symbols")
    for i, r in enumerate(rules):
        ET.SubElement(tree, "rule", key=f"r{i}", filter=qgis_filter(r), label=r.label, symbol=str(i))
        _line_symbol(symbols, str(i), r)
    return QML_DOCTYPE + ET.tostring(root, encoding="unicode")


def points_qml(name_field: str = "name", kind_field: str = "kind") -> str:
    """A categorized renderer by kind (vehicle, demand) in their colours, each point labelled by name."""
    root = _root()
    renderer = ET.SubElement(root, "renderer-v2", type="categorizedSymbol", attr=kind_field, symbollevels="0", enableorderby="0", forceraster="0")
    cats = ET.SubElement(renderer, "categories")
    symbols = ET.SubElement(renderer, "symbols")
    for i, (kind, colour) in enumerate(POINT_COLOURS.items()):
        ET.SubElement(cats, "category", value=kind, label=kind, symbol=str(i), render="true")
        _marker_symbol(symbols, str(i), colour)
    labeling = ET.SubElement(root, "labeling", type="simple")
    settings = ET.SubElement(labeling, "settings", calloutType="simple")
    ET.SubElement(settings, "text-style", fieldName=name_field, isExpression="0", fontSize="10", fontSizeUnit="Point",
                  textColor="0,0,0,255", textOpacity="1", fontWeight="75")  # fmt: skip
    ET.SubElement(settings, "text-buffer", bufferDraw="1", bufferSize="1", bufferSizeUnits="MM", bufferColor="255,255,255,255", bufferOpacity="1")
    ET.SubElement(settings, "placement", placement="6", dist="2", distUnits="MM")  # around the point
    ET.SubElement(settings, "rendering", drawLabels="1", obstacle="1", scaleVisibility="0")
    ET.SubElement(root, "layerGeometryType").text = "0"
    return QML_DOCTYPE + ET.tostring(root, encoding="unicode")


# --- SLD ------------------------------------------------------------------------------------------


def _sld(layer: str) -> tuple[ET.Element, ET.Element]:
    root = ET.Element("StyledLayerDescriptor", {"version": "1.0.0", "xmlns": SLD_NS[""], "xmlns:ogc": SLD_NS["ogc"],
                      "xmlns:xlink": SLD_NS["xlink"], "xmlns:xsi": SLD_NS["xsi"],
                      "xsi:schemaLocation": "http://www.opengis.net/sld http://schemas.opengis.net/sld/1.0.0/StyledLayerDescriptor.xsd"})  # fmt: skip
    named = ET.SubElement(root, "NamedLayer")
    ET.SubElement(named, "Name").text = layer
    style = ET.SubElement(named, "UserStyle")
    ET.SubElement(style, "Name").text = layer
    return root, ET.SubElement(style, "FeatureTypeStyle")


def _css(parent: ET.Element, name: str, value: str) -> None:
    ET.SubElement(parent, "CssParameter", name=name).text = value


def routes_sld(rules: Sequence[Rule], layer: str = "routes") -> str:
    """The same rules as an SLD 1.0 document (widths in pixels at 96 dpi)."""
    root, fts = _sld(layer)
    for r in rules:
        rule = ET.SubElement(fts, "Rule")
        ET.SubElement(rule, "Name").text = r.label
        ogc_filter(rule, r)
        stroke = ET.SubElement(ET.SubElement(rule, "LineSymbolizer"), "Stroke")
        _css(stroke, "stroke", r.colour)
        _css(stroke, "stroke-opacity", "0.9")
        _css(stroke, "stroke-width", f"{r.width_mm * 96 / 25.4:.1f}")
        _css(stroke, "stroke-linecap", "round")
        if r.dashed:
            _css(stroke, "stroke-dasharray", " ".join(f"{v * 96 / 25.4:.0f}" for v in DASH_MM))
    return ET.tostring(root, encoding="unicode")


def points_sld(layer: str = "points", name_field: str = "name", kind_field: str = "kind") -> str:
    """Vehicles and demands as coloured circles with their names, as an SLD 1.0 document."""
    root, fts = _sld(layer)
    for kind, colour in POINT_COLOURS.items():
        rule = ET.SubElement(fts, "Rule")
        ET.SubElement(rule, "Name").text = kind
        ogc_filter(rule, Rule(kind, ((kind_field, "=", kind),), colour))
        graphic = ET.SubElement(ET.SubElement(rule, "PointSymbolizer"), "Graphic")
        mark = ET.SubElement(graphic, "Mark")
        ET.SubElement(mark, "WellKnownName").text = "circle"
        _css(ET.SubElement(mark, "Fill"), "fill", colour)
        _css(ET.SubElement(mark, "Stroke"), "stroke", "#000000")
        ET.SubElement(graphic, "Size").text = "13"
        text = ET.SubElement(rule, "TextSymbolizer")
        ET.SubElement(ET.SubElement(text, "Label"), "ogc:PropertyName").text = name_field
        halo = ET.SubElement(text, "Halo")
        ET.SubElement(halo, "Radius").text = "2"
        _css(ET.SubElement(halo, "Fill"), "fill", "#ffffff")
    return ET.tostring(root, encoding="unicode")


def style_rows(styles: Mapping[str, tuple[str, str]], description: str, geometry_column: str = "geom") -> list[dict[str, Any]]:
    """`layer_styles` rows, one default style per layer ({layer: (QML, SLD)}), with the columns QGIS reads."""
    now = datetime.now(timezone.utc).replace(tzinfo=None, microsecond=0)
    return [
        {"f_table_catalog": "", "f_table_schema": "", "f_table_name": layer, "f_geometry_column": geometry_column,
         "styleName": layer, "styleQML": qml, "styleSLD": sld, "useAsDefault": True, "description": description,
         "owner": "riskflow", "ui": "", "update_time": now}  # fmt: skip
        for layer, (qml, sld) in styles.items()
    ]
