"""Record every stage of a run to an MCAP file that Foxglove replays.

Writer: foxglove-sdk's own MCAP writer, on a dedicated ``foxglove.Context`` per
:class:`Recorder` so that two recorders in one process never see each other's
channels. It does everything needed here: Foxglove well-known schemas (protobuf),
JSON channels with a JSON schema, explicit ``log_time``, attachments, metadata,
zstd chunks with chunk/data/summary CRCs, and ``flush()``, which ends the open
chunk and writes it to the file. zstd runs single-threaded: the multithreaded
encoder keeps compressed output in memory, the single-threaded one streams it to
disk, so a killed writer leaves more behind for :func:`recover`.

Durability: the file is written as ``<path>.partial`` and renamed on close.
A process killed with SIGKILL leaves a ``.partial`` without summary or footer;
everything before the last :meth:`Recorder.flush` is on disk and
:func:`recover` rewrites it (plus any readable part of the open chunk) as a
valid indexed file. SIGTERM, once :meth:`Recorder.install_sigterm` is called,
closes the file and exits with status 143.

Map frame: Grids and SceneUpdates are in one frame (``frame_id``, default
"map") whose coordinates are the raster CRS coordinates minus a fixed
``origin`` (so float32 positions in the renderer keep their precision). No
FrameTransform is published: with a single frame and no transforms, the 3D panel
uses that frame as its display frame, and a world→map transform would bring the
large CRS offsets back. The origin is recorded as metadata "riskflow.map_frame".

Log times: every message is stamped with the wall clock when it is written, except where the driver
replays a stage a rerun skipped: :meth:`Recorder.segment` hands the log times a stage's messages had when
it ran (kept in the run folder) to the messages it republishes, in order, so a rerun's record keeps the
run's timeline; :meth:`Recorder.end_segment` returns the times of the messages written since.

Grids side by side: the first Grid topic (the label map, under the routes) sits where the raster is;
each further Grid topic is shifted east by GRID_SPACING raster widths, so all of them show at once in a
3D panel instead of overlapping (metadata "riskflow.grid_offsets" lists each topic's shift in metres).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import foxglove
import numpy as np
from foxglove import channels as fch
from foxglove import messages as fm
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from riskflow.jsonable import jsonable
from riskflow.raster import block_nanmean, thumbnail_factor

if TYPE_CHECKING:
    from affine import Affine

MCAP_MAGIC = b"\x89MCAP0\r\n"
STAGES_TOPIC = "/stages"
LOG_TOPIC = "/log"
SKIPPED = "skipped (up to date)"  # the status of a stage event for a stage a rerun did not need to run
_STAGE_SCHEMA: dict[str, Any] = {
    "title": "riskflow.StageEvent",
    "type": "object",
    "properties": {
        "stage": {"type": "string"},
        "event": {"type": "string", "enum": ["start", "end"]},
        "status": {"type": "string", "enum": ["ran", SKIPPED]},
        "seconds": {"type": "number"},
    },
    "required": ["stage", "event"],
    "additionalProperties": True,
}
_LEVELS = {
    "debug": fm.LogLevel.Debug,
    "info": fm.LogLevel.Info,
    "warning": fm.LogLevel.Warning,
    "warn": fm.LogLevel.Warning,
    "error": fm.LogLevel.Error,
    "fatal": fm.LogLevel.Fatal,
    "critical": fm.LogLevel.Fatal,
}
_IDENTITY = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
_SCENE_Z = 0.5  # lines and markers sit just above the grids (z = 0)
GRID_SPACING = 1.1  # a Grid topic's eastward shift per slot, in widths of its raster


class Recorder:
    """One MCAP recording: Foxglove messages on named topics, closed atomically.

    Thread-safe; use as a context manager. Every message gets ``log_time`` =
    wall-clock ns (strictly increasing within the recorder), or the next of the times given to
    :meth:`segment`.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        frame_id: str = "map",
        origin: tuple[float, float] | None = None,
    ) -> None:
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + ".partial")
        self.frame_id = frame_id
        self.origin: tuple[float, float] | None = None
        self._lock = threading.RLock()
        self._last_ns = 0
        self._times: list[int] = []  # the log times of the messages since segment()
        self._given: deque[int] = deque()  # log times handed to segment() not used yet
        self._channels: dict[str, tuple[str, Any]] = {}
        self._grid_offsets: dict[str, float] = {}
        self._previous_sigterm: Any = None
        self._sigterm_installed = False
        self._context = foxglove.Context()
        options = MCAPWriteOptions(compression=MCAPCompression.Zstd, compression_threads=0)
        self._writer: foxglove.mcap.MCAPWriter | None = foxglove.open_mcap(
            self.partial_path, allow_overwrite=True, context=self._context, writer_options=options
        )
        if origin is not None:
            self._set_origin(*origin)

    # --- lifetime -------------------------------------------------------------------------------

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        if exc is not None and self._writer is not None:
            self.log("recorder", "error", f"run aborted: {type(exc).__name__}: {exc}")
        self.close()

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._writer is None

    def flush(self) -> None:
        """End the open chunk and write it to the file: it survives a killed process (no fsync)."""
        with self._lock:
            self._open().flush()

    def close(self) -> None:
        """Write the summary and rename ``<path>.partial`` to ``path``; idempotent."""
        with self._lock:
            if self._writer is None:
                return
            if self._grid_offsets:
                self.metadata("riskflow.grid_offsets", {k: f"{v:.3f}" for k, v in self._grid_offsets.items()})
            writer, self._writer = self._writer, None
            writer.close()
            os.replace(self.partial_path, self.path)
            if self._sigterm_installed and threading.current_thread() is threading.main_thread():
                previous = self._previous_sigterm
                signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
                self._sigterm_installed = False

    def install_sigterm(self) -> None:
        """On SIGTERM: close the file, then exit with status 128 + 15 (main thread only)."""
        self._previous_sigterm = signal.signal(signal.SIGTERM, self._on_sigterm)
        self._sigterm_installed = True

    def _on_sigterm(self, signum: int, frame: Any) -> None:
        self.close()
        raise SystemExit(128 + signum)

    def segment(self, times: Sequence[int] = ()) -> None:
        """Start a segment (one stage's messages): its messages take ``times`` in order while they
        last (the times they had when the stage ran), then the clock again."""
        with self._lock:
            self._times = []
            self._given = deque(int(t) for t in times)

    def end_segment(self) -> list[int]:
        """The log times of the messages written since :meth:`segment`, in order; unused given times are dropped."""
        with self._lock:
            times, self._times, self._given = self._times, [], deque()
            return times

    # --- file-level records ---------------------------------------------------------------------

    def attachment(self, name: str, data: bytes, media_type: str) -> None:
        """Attach a file (config, manifest, GeoJSON) to the recording."""
        with self._lock:
            self._open()
            t = time.time_ns()  # an attachment is not a message: it neither takes a given time nor moves the clock
            self._open().attach(log_time=t, create_time=t, name=name, media_type=media_type, data=bytes(data))

    def metadata(self, name: str, values: Mapping[str, str]) -> None:
        """A named string→string metadata record (foxglove-sdk skips an empty one)."""
        bad = [k for k, v in values.items() if not (isinstance(k, str) and isinstance(v, str))]
        if bad:
            raise TypeError(f"metadata {name!r}: keys and values must be str (offending keys: {bad})")
        with self._lock:
            self._open().write_metadata(name, dict(values))

    # --- logs and stages ------------------------------------------------------------------------

    def log(self, stage: str, level: str | int, message: str) -> None:
        """A foxglove Log on /log; ``level`` is a name (debug…fatal) or a logging level number."""
        lvl = _log_level(level)
        with self._lock:
            t = self._now()
            msg = fm.Log(timestamp=_stamp(t), level=lvl, message=message, name=stage)
            self._typed(LOG_TOPIC, fch.LogChannel).log(msg, log_time=t)

    def stage_start(self, stage: str, status: str = "ran") -> None:
        """Mark the start of a stage: a Log and a /stages event (status "skipped (up to date)" for a skipped one)."""
        self.log(stage, "info", f"{stage}: start" if status == "ran" else f"{stage}: {status}")
        self.json(STAGES_TOPIC, {"stage": stage, "event": "start", "status": status}, "riskflow.StageEvent", schema=_STAGE_SCHEMA)

    def stage_end(self, stage: str, seconds: float, status: str = "ran", **info: Any) -> None:
        """Mark the end of a stage (a Log and a /stages event with ``seconds`` and ``info``), then flush.

        A skipped stage ends with status "skipped (up to date)" and the seconds it took when it ran."""
        extra = "".join(f", {k}={v}" for k, v in info.items())
        done = f"done in {seconds:.3f} s" if status == "ran" else f"{status}; it ran in {seconds:.3f} s"
        self.log(stage, "info", f"{stage}: {done}{extra}")
        event: dict[str, Any] = {"stage": stage, "event": "end", "status": status, "seconds": float(seconds)}
        event.update((k, v) for k, v in info.items() if k not in event)
        self.json(STAGES_TOPIC, event, "riskflow.StageEvent", schema=_STAGE_SCHEMA)
        self.flush()

    def json(self, topic: str, obj: Mapping[str, Any], schema_name: str, *, schema: dict[str, Any] | None = None) -> None:
        """A JSON message; the channel's JSON schema is ``schema`` or a permissive one derived from
        the first message. numpy values become JSON numbers/lists, non-finite floats become null."""
        if not isinstance(obj, Mapping):
            raise TypeError(f"json({topic!r}): a message must be a mapping, not {type(obj).__name__}")
        payload = jsonable(obj)
        data = json.dumps(payload, allow_nan=False, separators=(",", ":")).encode()

        def make() -> foxglove.Channel:
            js = dict(schema) if schema is not None else _derive_schema(payload)
            js["title"] = schema_name
            return foxglove.Channel(topic, schema=js, context=self._context)

        with self._lock:
            self._channel(topic, "json", make).log(data, log_time=self._now())

    # --- images and grids -----------------------------------------------------------------------

    def image(self, topic: str, rgb: np.ndarray, max_px: int = 1024, fmt: str = "jpeg") -> None:
        """A CompressedImage of an (H, W, 3) uint8 RGB array, area-downsampled so max(H, W) ≤ max_px."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"image({topic!r}): expected (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
        if fmt not in ("jpeg", "png"):
            raise ValueError(f"image({topic!r}): fmt must be 'jpeg' or 'png', not {fmt!r}")
        h, w = rgb.shape[:2]
        if max(h, w) > max_px:
            s = max_px / max(h, w)
            rgb = cv2.resize(rgb, (max(1, int(w * s)), max(1, int(h * s))), interpolation=cv2.INTER_AREA)
        params = [cv2.IMWRITE_JPEG_QUALITY, 90] if fmt == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
        ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
        if not ok:
            raise ValueError(f"image({topic!r}): OpenCV could not encode {fmt}")
        with self._lock:
            t = self._now()
            msg = fm.CompressedImage(timestamp=_stamp(t), frame_id="image", data=buf.tobytes(), format=fmt)
            self._typed(topic, fch.CompressedImageChannel).log(msg, log_time=t)

    def label_grid(self, topic: str, labels: np.ndarray, palette: np.ndarray, transform: Affine, max_px: int = 1024) -> None:
        """A Grid with uint8 red/green/blue/alpha fields in class colours (nearest downsampling)."""
        if labels.ndim != 2 or labels.dtype != np.uint8:
            raise ValueError(f"label_grid({topic!r}): expected (H, W) uint8 labels, got {labels.shape} {labels.dtype}")
        if palette.shape != (256, 4) or palette.dtype != np.uint8:
            raise ValueError(f"label_grid({topic!r}): palette must be (256, 4) uint8, got {palette.shape} {palette.dtype}")
        f = thumbnail_factor(*labels.shape, max_px)
        rows = np.minimum(np.arange(0, labels.shape[0], f) + f // 2, labels.shape[0] - 1)
        cols = np.minimum(np.arange(0, labels.shape[1], f) + f // 2, labels.shape[1] - 1)
        rgba = palette[labels[np.ix_(rows, cols)]][::-1]
        fields = [
            fm.PackedElementField(name=n, offset=i, type=fm.PackedElementFieldNumericType.Uint8)
            for i, n in enumerate(("red", "green", "blue", "alpha"))
        ]
        self._grid(topic, rgba, 4, fields, transform, f)

    def float_grid(self, topic: str, values: np.ndarray, transform: Affine, max_px: int = 1024, field: str = "value") -> None:
        """A Grid with one float32 field: block means ignoring NaN (inf counts as NaN)."""
        if values.ndim != 2:
            raise ValueError(f"float_grid({topic!r}): expected an (H, W) array, got shape {values.shape}")
        f = thumbnail_factor(*values.shape, max_px)
        mean = block_nanmean(values, f)[::-1].astype("<f4")
        fields = [fm.PackedElementField(name=field, offset=0, type=fm.PackedElementFieldNumericType.Float32)]
        self._grid(topic, mean, 4, fields, transform, f)

    def _grid(self, topic: str, cells: np.ndarray, cell_bytes: int, fields: list[Any], transform: Affine, f: int) -> None:
        """Log bottom-up ``cells`` (row 0 = southernmost) with the pose at the grid's lower-left corner.

        The north-west corner is exact; when f does not divide the raster size the grid reaches
        less than f pixels past its southern/eastern edge."""
        if not (transform.b == 0 and transform.d == 0 and transform.a > 0 and transform.e < 0):
            raise ValueError(f"{topic}: transform must be north-up (no rotation, x size > 0, y size < 0): {transform!r}")
        h, w = cells.shape[:2]
        x0, y0 = self._origin_for(transform.c, transform.f)
        bottom = transform.f + transform.e * f * h
        with self._lock:
            if topic not in self._grid_offsets:
                self._grid_offsets[topic] = len(self._grid_offsets) * GRID_SPACING * transform.a * f * w
            dx = self._grid_offsets[topic]
            t = self._now()
            msg = fm.Grid(
                timestamp=_stamp(t),
                frame_id=self.frame_id,
                pose=fm.Pose(position=fm.Vector3(x=transform.c - x0 + dx, y=bottom - y0, z=0.0), orientation=_IDENTITY),
                column_count=w,
                cell_size=fm.Vector2(x=transform.a * f, y=-transform.e * f),
                row_stride=w * cell_bytes,
                cell_stride=cell_bytes,
                fields=fields,
                data=np.ascontiguousarray(cells).tobytes(),
            )
            self._typed(topic, fch.GridChannel).log(msg, log_time=t)

    # --- scene and map --------------------------------------------------------------------------

    def scene(
        self,
        topic: str,
        lines: Sequence[Mapping[str, Any]] = (),
        points: Sequence[Mapping[str, Any]] = (),
        *,
        point_size: float = 10.0,
    ) -> None:
        """A SceneUpdate in the map frame: one entity per line (a line strip, ``width`` in screen
        pixels) and per point (a sphere of ``size``/``point_size`` map units and its ``label``)."""
        first = next((np.asarray(d["xy"], float).reshape(-1, 2)[0] for d in [*lines, *points]), None)
        x0, y0 = self._origin_for(float(first[0]), float(first[1])) if first is not None else (0.0, 0.0)
        with self._lock:
            t = self._now()
            entities = []
            for ln in lines:
                xy = np.asarray(ln["xy"], float).reshape(-1, 2)
                prim = fm.LinePrimitive(
                    type=fm.LinePrimitiveLineType.LineStrip,
                    pose=fm.Pose(position=fm.Vector3(), orientation=_IDENTITY),
                    thickness=float(ln.get("width", 2.0)),
                    scale_invariant=True,
                    points=[fm.Point3(x=x - x0, y=y - y0, z=_SCENE_Z) for x, y in xy],
                    color=_color(ln["rgba"]),
                )
                entities.append(fm.SceneEntity(timestamp=_stamp(t), frame_id=self.frame_id, id=str(ln["id"]), lines=[prim]))
            for pt in points:
                x, y = np.asarray(pt["xy"], float).reshape(2)
                size = float(pt.get("size", point_size))
                colour = _color(pt["rgba"])
                sphere = fm.SpherePrimitive(
                    pose=fm.Pose(position=fm.Vector3(x=x - x0, y=y - y0, z=_SCENE_Z), orientation=_IDENTITY),
                    size=fm.Vector3(x=size, y=size, z=size),
                    color=colour,
                )
                text = fm.TextPrimitive(
                    pose=fm.Pose(position=fm.Vector3(x=x - x0, y=y - y0, z=_SCENE_Z + size), orientation=_IDENTITY),
                    billboard=True,
                    font_size=14.0,
                    scale_invariant=True,
                    color=colour,
                    text=str(pt.get("label", pt["id"])),
                )
                entities.append(
                    fm.SceneEntity(timestamp=_stamp(t), frame_id=self.frame_id, id=str(pt["id"]), spheres=[sphere], texts=[text])
                )
            self._typed(topic, fch.SceneUpdateChannel).log(fm.SceneUpdate(entities=entities), log_time=t)

    def geojson(self, topic: str, feature_collection: Mapping[str, Any]) -> None:
        """A foxglove GeoJSON message (WGS84 lon/lat) for the Map panel."""
        if "type" not in feature_collection:
            raise ValueError(f"geojson({topic!r}): not a GeoJSON object (no 'type')")
        text = json.dumps(jsonable(feature_collection), allow_nan=False)
        with self._lock:
            self._typed(topic, fch.GeoJsonChannel).log(fm.GeoJson(geojson=text), log_time=self._now())

    def location_fix(self, topic: str, lat: float, lon: float, frame_id: str = "wgs84") -> None:
        """A LocationFix (degrees) for the Map panel."""
        with self._lock:
            t = self._now()
            msg = fm.LocationFix(timestamp=_stamp(t), frame_id=frame_id, latitude=float(lat), longitude=float(lon))
            self._typed(topic, fch.LocationFixChannel).log(msg, log_time=t)

    # --- internals ------------------------------------------------------------------------------

    def _open(self) -> foxglove.mcap.MCAPWriter:
        if self._writer is None:
            raise RuntimeError(f"recorder for {self.path} is closed")
        return self._writer

    def _now(self) -> int:
        self._open()
        if self._given:
            t = self._given.popleft()
            self._last_ns = max(t, self._last_ns)
        else:
            t = self._last_ns = max(time.time_ns(), self._last_ns + 1)
        self._times.append(t)
        return t

    def _channel(self, topic: str, kind: str, make: Any) -> Any:
        known = self._channels.get(topic)
        if known is None:
            known = self._channels[topic] = (kind, make())
        elif known[0] != kind:
            raise ValueError(f"topic {topic!r} already carries {known[0]} messages, not {kind}")
        return known[1]

    def _typed(self, topic: str, cls: Any) -> Any:
        return self._channel(topic, cls.__name__, lambda: cls(topic, context=self._context))

    def _set_origin(self, x0: float, y0: float) -> None:
        self.origin = (float(x0), float(y0))
        self.metadata(
            "riskflow.map_frame",
            {"frame_id": self.frame_id, "origin_x": repr(self.origin[0]), "origin_y": repr(self.origin[1])},
        )

    def _origin_for(self, x: float, y: float) -> tuple[float, float]:
        """The map origin, set from the first coordinates seen unless given to the constructor."""
        with self._lock:
            if self.origin is None:
                self._set_origin(x, y)
            assert self.origin is not None
            return self.origin


def _stamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _log_level(level: str | int) -> Any:
    if isinstance(level, str):
        try:
            return _LEVELS[level.lower()]
        except KeyError:
            raise ValueError(f"log level {level!r} is not one of {sorted(_LEVELS)}") from None
    for threshold, lvl in ((logging.CRITICAL, "fatal"), (logging.ERROR, "error"), (logging.WARNING, "warning"), (logging.INFO, "info")):
        if level >= threshold:
            return _LEVELS[lvl]
    return _LEVELS["debug"]


def _color(rgba: Sequence[float]) -> fm.Color:
    r, g, b, a = (float(v) for v in rgba)
    return fm.Color(r=r, g=g, b=b, a=a)


def _derive_schema(value: Any) -> dict[str, Any]:
    """A permissive JSON schema from an example: types of the keys seen, nulls and extra keys allowed."""
    if isinstance(value, dict):
        return {
            "type": "object",
            "properties": {k: _derive_schema(v) for k, v in value.items()},
            "additionalProperties": True,
        }
    if isinstance(value, list):
        return {"type": "array"}
    if isinstance(value, bool):
        return {"type": ["boolean", "null"]}
    if isinstance(value, (int, float)):
        return {"type": ["number", "null"]}
    if isinstance(value, str):
        return {"type": ["string", "null"]}
    return {}
