"""A Foxglove layout for a run's record: the file that Foxglove's "Layouts → Import from file…" takes.

The file has the shape of a layout that Foxglove exports (`configById`, `globalVariables`, `userNodes`,
`playbackConfig` and `layout`, a tree of row/column splits whose leaves are panel ids "<type>!<name>").
Each panel's configuration is built with foxglove-sdk's typed layout classes (`foxglove.layouts`, generated
from Foxglove's own panel schemas), so the keys and enumerations are Foxglove's, not ours.

Panels: a 3D panel (label Grid in its own colours, the float Grids side by side in a colour map, the routes
scene), a Map (GeoJSON routes and LocationFix points; not on a nominal grid, which has no position), the
mosaic preview in an Image panel, a Plot of the per-path efficiency samples, the assignment in a Table, the
evaluation in Raw Messages, and the Log.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import foxglove.layouts as fl

from riskflow.raster import atomic_path
from riskflow.recording.readback import summarize

PANEL_TYPES = {"3D", "map", "Image", "Plot", "Table", "RawMessages", "RosOut"}  # Foxglove's ids of these panels


def _config(obj: Any) -> dict:
    """A foxglove.layouts config object as the plain JSON of a panel config (unset options left out)."""
    return json.loads(obj.to_json())


def _split(direction: str, first: Any, second: Any, percent: float) -> dict:
    return {"direction": direction, "first": first, "second": second, "splitPercentage": percent}


def layout(topics: Mapping[str, str], extent_m: tuple[float, float], nominal: bool) -> dict:
    """The layout for a record whose channels are `topics` (topic → schema name).

    extent_m is the raster's (width, height) in metres: the 3D camera looks straight down at the label Grid."""
    grids = {t: s for t, s in topics.items() if s == "foxglove.Grid"}
    settings: dict[str, Any] = {}
    for topic in grids:
        if topic == "/maps/label":
            settings[topic] = fl.BaseRendererGridTopicSettings(visible=True, color_mode="rgba-fields", frame_locked=True)
        else:
            field = "cost" if topic.startswith("/maps/cost_") else topic.rsplit("/", 1)[-1]
            settings[topic] = fl.BaseRendererGridTopicSettings(visible=True, color_mode="colormap", color_map="turbo", color_field=field)
    for topic, schema in topics.items():
        if schema == "foxglove.SceneUpdate":
            settings[topic] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
    w, h = extent_m
    camera = fl.ThreeDeeCameraState(distance=1.6 * max(w, h), perspective=False, phi=0.0, target=(w / 2, -h / 2, 0.0),
                                    target_offset=(0.0, 0.0, 0.0), target_orientation=(0.0, 0.0, 0.0, 1.0), theta_offset=0.0)  # fmt: skip
    panels: dict[str, dict] = {
        "3D!riskflow": _config(fl.ThreeDeeConfig(topics=settings, follow_tf="map", camera_state=camera)),
        "Image!mosaic": _config(fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic="/input/mosaic"))),
        "Plot!efficiency": _config(fl.PlotConfig(
            paths=[fl.PlotSeries(value="/sample/path_efficiency.efficiency[:]", label="efficiency per MC sample (latest path)")],
            x_axis_val="index", show_legend=True, y_axis_label="e = 1000 / cost",
        )),  # fmt: skip
        "Table!assignment": _config(fl.TableConfig(topic_path="/assign/assignment.assignment")),
        "RawMessages!evaluation": _config(fl.RawMessagesConfig(topic_path="/evaluate/report" if "/evaluate/report" in topics else "/assign/assignment")),
        "RosOut!log": _config(fl.LogConfig(topic_to_render="/log", min_log_level=1)),
    }
    if not nominal and "/plan/geojson" in topics:
        panels["map!routes"] = _config(fl.MapConfig(layer="map", disabled_topics=[]))
        bottom_left: Any = _split("row", "Image!mosaic", "map!routes", 50)
    else:
        bottom_left = "Image!mosaic"
    left = _split("column", "3D!riskflow", bottom_left, 62)
    right = _split("column", "Plot!efficiency", _split("column", "Table!assignment", _split("column", "RawMessages!evaluation", "RosOut!log", 45), 35), 30)
    return {
        "configById": panels,
        "globalVariables": {},
        "userNodes": {},
        "linkedGlobalVariables": [],
        "playbackConfig": {"speed": 1, "messageOrder": "receiveTime"},
        "layout": _split("row", left, right, 62),
    }


def leaves(node: Any) -> list[str]:
    """The panel ids of a layout tree, left to right."""
    return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])


def write_layout(mcap: Path, extent_m: tuple[float, float], nominal: bool) -> Path:
    """`<record>.layout.json` beside a closed record, for the channels it holds; written atomically."""
    topics = {c["topic"]: c["schema"] for c in summarize(mcap)["channels"]}
    out = mcap.with_suffix(".layout.json")
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(layout(topics, extent_m, nominal), indent=2) + "\n", encoding="utf-8")
    return out
