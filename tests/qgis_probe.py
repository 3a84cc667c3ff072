"""Run by Debian's /usr/bin/python3 (python3-qgis), offscreen: what QGIS itself makes of a run folder.

Prints one JSON object: each cost map's band statistics as QGIS computes them, and for each layer of
routes.gpkg (where there is one) the renderer and labelling QGIS applied on load (from the GeoPackage's stored
default style), and what it makes of the stored SLD loaded on its own.
"""

import json
import sqlite3
import sys
import tempfile
from pathlib import Path

from qgis.core import QgsApplication, QgsRasterBandStats, QgsRasterLayer, QgsVectorLayer


def colour(c):
    return "#%02x%02x%02x" % (c.red(), c.green(), c.blue())


def main(run: Path) -> dict:
    out = {"qgis": None, "cost": {}, "layers": {}}
    from qgis.core import Qgis

    out["qgis"] = Qgis.version()
    for tif in sorted((run / "cost").glob("*.tif")):
        layer = QgsRasterLayer(str(tif), tif.name)
        provider = layer.dataProvider()
        stats = provider.bandStatistics(1, QgsRasterBandStats.All, layer.extent(), 0)
        out["cost"][tif.name] = {"valid": layer.isValid(), "count": stats.elementCount, "min": stats.minimumValue,
                                 "max": stats.maximumValue, "mean": stats.mean, "nodata": provider.sourceNoDataValue(1)}
    for name in ("routes", "points") if (run / "routes.gpkg").exists() else ():
        layer = QgsVectorLayer(f"{run / 'routes.gpkg'}|layername={name}", name, "ogr")  # loads the default style
        r = layer.renderer()
        info = {"valid": layer.isValid(), "features": layer.featureCount(), "renderer": r.type(),
                "labels": bool(layer.labelsEnabled()), "label_field": layer.labeling().settings().fieldName if layer.labeling() else None}
        if r.type() == "RuleRenderer":
            rules = r.rootRule().children()
            info["rules"] = [{"label": x.label(), "filter": x.filterExpression(), "colour": colour(x.symbol().color()),
                              "width": x.symbol().width(), "dashed": bool(x.symbol().symbolLayer(0).useCustomDashPattern())}
                             for x in rules]
            counts = []
            for f in layer.getFeatures():  # which rules each feature is drawn by
                from qgis.core import QgsExpression, QgsExpressionContext, QgsExpressionContextUtils

                ctx = QgsExpressionContext(QgsExpressionContextUtils.globalProjectLayerScopes(layer))
                ctx.setFeature(f)
                counts.append([bool(QgsExpression(x.filterExpression()).evaluate(ctx)) for x in rules])
            info["feature_rules"] = counts
        elif r.type() == "categorizedSymbol":
            info["categories"] = {c.value(): colour(c.symbol().color()) for c in r.categories()}
        with sqlite3.connect(run / "routes.gpkg") as db:  # the stored SLD, loaded on its own
            (sld,) = db.execute("SELECT styleSLD FROM layer_styles WHERE f_table_name = ?", (name,)).fetchone()
        with tempfile.NamedTemporaryFile("w", suffix=".sld", delete=False) as f:
            f.write(sld)
        msg, ok = layer.loadSldStyle(f.name)
        info["sld"] = {"loaded": bool(ok), "message": msg, "renderer": layer.renderer().type(),
                       "rules": len(layer.renderer().rootRule().children()) if layer.renderer().type() == "RuleRenderer" else None}
        out["layers"][name] = info
    return out


if __name__ == "__main__":
    app = QgsApplication([], False)
    app.initQgis()
    try:
        print(json.dumps(main(Path(sys.argv[1]))))
    finally:
        app.exitQgis()
