"""What a GIS needs to show a label raster as named classes: GDAL category names and a QGIS style beside it.

rasterio writes colour tables but not category names, so the names go into GDAL's own sidecar,
`label.tif.aux.xml` (PAM: <CategoryNames>, which gdalinfo prints as "Categories" and GDAL-based tools read);
`label.qml` is a QGIS paletted-renderer style (name, colour and cost per value), which QGIS loads by itself
for a raster of the same name.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from riskflow.classes import ClassSpec
from riskflow.raster import atomic_path


def category_names_xml(classes: list[ClassSpec]) -> str:
    """A PAM document naming band 1's values 0..n-1 after the classes (255, nodata, stays unnamed)."""
    root = ET.Element("PAMDataset")
    band = ET.SubElement(root, "PAMRasterBand", band="1")
    cats = ET.SubElement(band, "CategoryNames")
    for c in classes:
        ET.SubElement(cats, "Category").text = c.name
    return ET.tostring(root, encoding="unicode")


def paletted_qml(classes: list[ClassSpec]) -> str:
    """A QGIS style: a paletted renderer with one legend entry (name, cost) per class, nodata transparent."""
    root = ET.Element("qgis", version="3.28", styleCategories="AllStyleCategories")
    pipe = ET.SubElement(root, "pipe")
    renderer = ET.SubElement(pipe, "rasterrenderer", type="paletted", band="1", opacity="1", alphaBand="-1", nodataColor="")
    palette = ET.SubElement(renderer, "colorPalette")
    for value, c in enumerate(classes):
        colour = "#%02x%02x%02x" % tuple(c.color)
        ET.SubElement(palette, "paletteEntry", value=str(value), color=colour, alpha="255", label=f"{c.name} (cost {c.cost:g})")
    return "<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>\n" + ET.tostring(root, encoding="unicode")


def write_label_styles(raster: Path, classes: list[ClassSpec]) -> list[Path]:
    """`<raster>.aux.xml` and `<raster stem>.qml` beside a label raster, each written atomically."""
    out = []
    for path, text in ((raster.with_name(raster.name + ".aux.xml"), category_names_xml(classes)),
                       (raster.with_suffix(".qml"), paletted_qml(classes))):  # fmt: skip
        with atomic_path(path) as tmp:
            tmp.write_text(text, encoding="utf-8")
        out.append(path)
    return out
