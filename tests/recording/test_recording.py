"""riskflow.recording.recorder: files written by foxglove-sdk, checked with the independent `mcap` reader."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from affine import Affine
from helpers import REPO
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

import riskflow.raster.downsampling as downsampling
from riskflow import recording
from riskflow.raster import block_nanmean
from riskflow.recording import Recorder, format_summary, is_complete, recover, summarize

TRANSFORM = Affine(0.5, 0.0, 500000.0, 0.0, -0.5, 4_000_000.0)  # UTM-like, 0.5 m pixels
PALETTE = np.zeros((256, 4), np.uint8)
PALETTE[:3] = [(255, 0, 0, 255), (0, 255, 0, 255), (0, 0, 255, 255)]
EXPECTED = {  # topic -> (schema name, message encoding, count)
    "/log": ("foxglove.Log", "protobuf", 3),
    "/stages": ("riskflow.StageEvent", "json", 2),
    "/eff": ("riskflow.Efficiency", "json", 1),
    "/img": ("foxglove.CompressedImage", "protobuf", 1),
    "/labels": ("foxglove.Grid", "protobuf", 1),
    "/var": ("foxglove.Grid", "protobuf", 1),
    "/routes": ("foxglove.SceneUpdate", "protobuf", 1),
    "/geo": ("foxglove.GeoJSON", "protobuf", 1),
    "/fix": ("foxglove.LocationFix", "protobuf", 1),
}


def _labels() -> np.ndarray:
    """30×40: class 0 in the northern ten rows, 1 in the middle, 2 in the southern ten."""
    return np.repeat(np.arange(3, dtype=np.uint8), 10)[:, None].repeat(40, axis=1)


def _values() -> np.ndarray:
    v = np.arange(30 * 40, dtype=np.float32).reshape(30, 40)
    v[0, 0] = np.nan  # top-left block: mean of the other three cells
    v[28:30, 38:40] = np.inf  # bottom-right block: nothing finite
    return v


def _write_everything(path: Path) -> None:
    red = np.zeros((300, 200, 3), np.uint8)
    red[..., 0] = 255
    with Recorder(path) as rec:
        rec.attachment("job.yaml", b"seed: 0\n", "application/yaml")
        rec.metadata("run", {"seed": "0", "name": "demo"})
        rec.stage_start("infer")
        rec.log("infer", "warning", "tile 3 is all nodata")
        rec.json("/eff", {"path": "v1-d1", "e": np.float32(0.25), "c": np.inf, "s": np.arange(3)}, "riskflow.Efficiency")
        rec.image("/img", red, max_px=64)
        rec.label_grid("/labels", _labels(), PALETTE, TRANSFORM, max_px=20)
        rec.float_grid("/var", _values(), TRANSFORM, max_px=20, field="variance")
        rec.scene(
            "/routes",
            lines=[{"id": "v1-d1", "xy": np.array([[500001.0, 3999990.0], [500010.0, 3999985.0]]), "rgba": (1, 0, 0, 1), "width": 3}],
            points=[{"id": "v1", "xy": (500001.0, 3999990.0), "rgba": (0, 0, 1, 1), "label": "vehicle 1"}],
        )
        rec.geojson("/geo", {"type": "FeatureCollection", "features": []})
        rec.location_fix("/fix", 25.1, 55.2)
        rec.stage_end("infer", 1.5, tiles=4)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, int]:
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    t0 = time.time_ns()
    _write_everything(path)
    return path, t0, time.time_ns()


def _decode_all(path: Path) -> dict[str, list]:
    """topic -> [(log_time, decoded)] via make_reader with chunk CRC checks."""
    factory = DecoderFactory()
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, msg in reader.iter_messages():
            if channel.message_encoding == "json":
                value = json.loads(msg.data)
            else:
                value = factory.decoder_for(channel.message_encoding, schema)(msg.data)
            out.setdefault(channel.topic, []).append((msg.log_time, value))
    return out


def _raw(path: Path) -> list[tuple[str, str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, s.name, m.log_time, m.data) for s, c, m in make_reader(f).iter_messages()]


def test_file_structure(recorded: tuple[Path, int, int]) -> None:
    path, _, _ = recorded
    assert path.exists() and not path.with_name("run.mcap.partial").exists()
    assert is_complete(path)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {"zstd"}
        channels = {c.topic: c for c in summary.channels.values()}
        got = {
            t: (summary.schemas[c.schema_id].name, c.message_encoding, summary.statistics.channel_message_counts[c.id])
            for t, c in channels.items()
        }
        assert got == EXPECTED
        assert summary.schemas[channels["/stages"].schema_id].encoding == "jsonschema"
        assert summary.schemas[channels["/labels"].schema_id].encoding == "protobuf"
        attachments = list(reader.iter_attachments())
        assert [(a.name, a.media_type, a.data) for a in attachments] == [("job.yaml", "application/yaml", b"seed: 0\n")]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["run"] == {"seed": "0", "name": "demo"}
    assert meta["riskflow.map_frame"] == {"frame_id": "map", "origin_x": "500000.0", "origin_y": "4000000.0"}
    # the streaming reader checks every chunk CRC and the data-section CRC
    with open(path, "rb") as f:
        records = list(StreamReader(f, validate_crcs=True).records)
    assert sum(type(r).__name__ == "Message" for r in records) == sum(n for *_, n in EXPECTED.values())


def test_messages_decode_with_expected_values(recorded: tuple[Path, int, int]) -> None:
    path, t0, t1 = recorded
    msgs = _decode_all(path)
    times = [t for v in msgs.values() for t, _ in v]
    assert all(t0 <= t <= t1 for t in times) and len(set(times)) == len(times)

    logs = [m for _, m in msgs["/log"]]
    assert [m.name for m in logs] == ["infer"] * 3
    assert logs[1].message == "tile 3 is all nodata" and logs[1].level == 3  # WARNING
    assert logs[0].timestamp.seconds == msgs["/log"][0][0] // 10**9

    assert [m for _, m in msgs["/stages"]] == [
        {"stage": "infer", "event": "start", "status": "ran"},
        {"stage": "infer", "event": "end", "status": "ran", "seconds": 1.5, "tiles": 4},
    ]
    assert msgs["/eff"][0][1] == {"path": "v1-d1", "e": 0.25, "c": None, "s": [0, 1, 2]}

    img = msgs["/img"][0][1]
    assert img.format == "jpeg"
    bgr = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
    assert bgr.shape == (64, 42, 3)
    assert bgr[..., 2].min() > 240 and bgr[..., :2].max() < 15  # red stays red (RGB → BGR handled)

    grid = msgs["/labels"][0][1]
    assert (grid.column_count, grid.cell_stride, grid.row_stride) == (20, 4, 80)
    assert (grid.cell_size.x, grid.cell_size.y) == (1.0, 1.0)
    assert (grid.pose.position.x, grid.pose.position.y) == (0.0, -15.0)  # lower-left corner minus origin
    assert grid.frame_id == "map" and grid.pose.orientation.w == 1.0
    assert [(f.name, f.offset) for f in grid.fields] == [("red", 0), ("green", 1), ("blue", 2), ("alpha", 3)]
    cells = np.frombuffer(grid.data, np.uint8).reshape(15, 20, 4)
    assert tuple(cells[0, 0]) == (0, 0, 255, 255)  # first data row = southernmost = class 2
    assert tuple(cells[-1, 0]) == (255, 0, 0, 255)  # last data row = northernmost = class 0

    var = msgs["/var"][0][1]
    assert (var.pose.position.x, var.pose.position.y) == (pytest.approx(22.0), -15.0)  # beside /labels, 1.1 widths east
    assert [(f.name, f.type) for f in var.fields] == [("variance", 7)]  # FLOAT32
    v = np.frombuffer(var.data, "<f4").reshape(15, 20)
    assert v[-1, 0] == pytest.approx((1 + 40 + 41) / 3)  # north-west block, NaN ignored
    assert v[-1, 1] == pytest.approx((2 + 3 + 42 + 43) / 4)
    assert np.isnan(v[0, -1])  # south-east block was all inf

    scene = msgs["/routes"][0][1]
    line, point = scene.entities
    assert line.id == "v1-d1" and line.frame_id == "map"
    assert [(p.x, p.y) for p in line.lines[0].points] == [(1.0, -10.0), (10.0, -15.0)]
    assert line.lines[0].type == 0 and line.lines[0].thickness == 3.0  # LINE_STRIP
    assert (point.spheres[0].pose.position.x, point.spheres[0].pose.position.y) == (1.0, -10.0)
    assert point.texts[0].text == "vehicle 1"

    assert json.loads(msgs["/geo"][0][1].geojson) == {"type": "FeatureCollection", "features": []}
    fix = msgs["/fix"][0][1]
    assert (fix.latitude, fix.longitude) == (25.1, 55.2)


def test_summarize_and_format(recorded: tuple[Path, int, int]) -> None:
    path, t0, t1 = recorded
    d = summarize(path)
    assert {c["topic"]: (c["schema"], c["message_encoding"], c["message_count"]) for c in d["channels"]} == EXPECTED
    assert d["message_count"] == sum(n for *_, n in EXPECTED.values())
    assert t0 <= d["start_time"] <= d["end_time"] <= t1
    assert d["compression"] == ["zstd"] and d["attachments"] == ["job.yaml"]
    assert d["metadata"] == ["run", "riskflow.map_frame", "riskflow.grid_offsets"]
    assert d["stages"] == [{"stage": "infer", "status": "ran", "seconds": 1.5, "tiles": 4}]
    text = format_summary(d)
    rows = [ln for ln in text.splitlines() if ln.startswith("/")]
    assert len(rows) == len(EXPECTED)
    assert len({ln.index("foxglove.") if "foxglove." in ln else ln.index("riskflow.") for ln in rows}) == 1  # aligned
    assert "infer" in text and "1.500" in text


def test_recover_of_a_complete_file_keeps_everything(recorded: tuple[Path, int, int], tmp_path: Path) -> None:
    path, _, _ = recorded
    out = tmp_path / "copy.mcap"
    assert recover(path, out) == summarize(path)["message_count"]
    assert is_complete(out)
    assert _raw(out) == _raw(path)
    assert summarize(out)["metadata"] == ["run", "riskflow.map_frame", "riskflow.grid_offsets", "riskflow.recovered"]


def test_partial_name_until_close_and_close_is_idempotent(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = Recorder(path)
    rec.log("setup", "info", "hello")
    assert rec.partial_path.exists() and not path.exists()
    rec.close()
    rec.close()
    assert path.exists() and not rec.partial_path.exists() and is_complete(path)
    with pytest.raises(RuntimeError, match="closed"):
        rec.log("setup", "info", "late")


def test_exception_inside_with_leaves_a_valid_file(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with pytest.raises(ZeroDivisionError):
        with Recorder(path) as rec:
            rec.log("plan", "info", "before")
            1 / 0
    assert is_complete(path)
    logs = [m for _, m in _decode_all(path)["/log"]]
    assert logs[-1].level == 4 and "ZeroDivisionError" in logs[-1].message  # ERROR


def test_two_recorders_do_not_cross_talk(tmp_path: Path) -> None:
    with Recorder(tmp_path / "a.mcap") as a, Recorder(tmp_path / "b.mcap") as b:
        a.log("x", "info", "to a")
        b.log("x", "info", "to b")
        b.json("/only_b", {"k": 1}, "B")
    ma, mb = _decode_all(tmp_path / "a.mcap"), _decode_all(tmp_path / "b.mcap")
    assert [m.message for _, m in ma["/log"]] == ["to a"] and "/only_b" not in ma
    assert [m.message for _, m in mb["/log"]] == ["to b"] and mb["/only_b"][0][1] == {"k": 1}


def test_a_segment_takes_the_given_log_times_then_the_clock(tmp_path: Path) -> None:
    """segment(times) stamps the next messages (of any kind) with the given times, in order, and returns to the
    wall clock when they run out; end_segment returns every time used, and a Log's own timestamp matches it."""
    given = [1_000_000_000_000, 1_000_000_500_000, 1_000_002_000_000]
    with Recorder(tmp_path / "r.mcap") as rec:
        rec.segment()
        rec.log("a", "info", "first")
        rec.json("/j", {"k": 1}, "J")
        ran = rec.end_segment()
        rec.segment(given)
        rec.log("a", "info", "again")
        rec.json("/j", {"k": 2}, "J")
        rec.image("/img", np.zeros((4, 4, 3), np.uint8))
        t0 = time.time_ns()
        rec.log("a", "info", "past the given times")
        replayed = rec.end_segment()
    assert len(ran) == 2 and ran[0] < ran[1]
    assert replayed[:3] == given and replayed[3] >= t0
    logs = _decode_all(tmp_path / "r.mcap")["/log"]
    assert sorted(t for t, _ in logs) == sorted([ran[0], given[0], replayed[3]])
    assert [m.timestamp.seconds * 10**9 + m.timestamp.nanos for _, m in logs] == [t for t, _ in logs]


def test_bad_inputs_raise(tmp_path: Path) -> None:
    with Recorder(tmp_path / "r.mcap") as rec:
        rec.log("a", "info", "x")
        with pytest.raises(ValueError, match="already carries"):
            rec.json("/log", {"a": 1}, "X")
        with pytest.raises(ValueError, match="north-up"):
            rec.float_grid("/g", np.zeros((4, 4), np.float32), Affine(1, 0.2, 0, 0, -1, 0))
        with pytest.raises(ValueError, match="uint8"):
            rec.label_grid("/l", np.zeros((4, 4), np.int32), PALETTE, TRANSFORM)
        with pytest.raises(ValueError, match="log level"):
            rec.log("a", "loud", "x")


def test_block_mean_in_bands_matches_direct(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(0)
    v = rng.random((53, 47)).astype(np.float32)
    v[rng.random(v.shape) < 0.2] = np.nan
    monkeypatch.setattr(downsampling, "BAND_CELLS", 50)  # forces one output row per band
    got = block_nanmean(v, 4)
    pad = np.full((56, 48), np.nan)
    pad[:53, :47] = v
    want = np.nanmean(pad.reshape(14, 4, 12, 4), axis=(1, 3))
    np.testing.assert_allclose(got, want, rtol=1e-6)


_CHILD = """
import os, signal, sys, time
from riskflow.recording.recorder import Recorder
path, mode = sys.argv[1], sys.argv[2]
rec = Recorder(path)
rec.attachment("job.yaml", b"seed: 0", "application/yaml")
rec.metadata("run", {{"seed": "0"}})
for i in range({flushed}):
    rec.json("/progress", {{"i": i}}, "riskflow.Progress")
rec.stage_end("infer", 0.5)  # flushes
if mode == "term":
    rec.install_sigterm()
    print("ready", flush=True)
    time.sleep(60)
for i in range({flushed}, {flushed} + 30):  # ~600 kB of incompressible-ish text in the open chunk
    rec.json("/progress", {{"i": i, "pad": os.urandom(10000).hex()}}, "riskflow.Progress")
print("ready", flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""
FLUSHED = 20


def _child(path: Path, mode: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    code = textwrap.dedent(_CHILD.format(flushed=FLUSHED))
    return subprocess.Popen([sys.executable, "-c", code, str(path), mode], stdout=subprocess.PIPE, text=True, env=env)


def test_sigkill_after_flush_is_recoverable(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    proc = _child(path, "kill")
    assert proc.communicate(timeout=60)[0].strip() == "ready"
    assert proc.returncode == -signal.SIGKILL
    partial = tmp_path / "run.mcap.partial"
    assert partial.exists() and not path.exists() and not is_complete(partial)
    with pytest.raises(ValueError, match="recover"):
        summarize(partial)

    out = tmp_path / "recovered.mcap"
    n = recover(partial, out)
    assert is_complete(out)
    msgs = _decode_all(out)
    progress = [m["i"] for _, m in msgs["/progress"]]
    assert progress == list(range(len(progress)))  # in order, no gaps
    assert FLUSHED < len(progress) < FLUSHED + 30  # all flushed ones, plus part of the open chunk
    assert [m for _, m in msgs["/stages"]] == [{"stage": "infer", "event": "end", "status": "ran", "seconds": 0.5}]
    assert n == len(progress) + 2  # + the stage Log and /stages event
    d = summarize(out)
    assert d["attachments"] == ["job.yaml"] and d["metadata"] == ["run", "riskflow.recovered"]
    with open(out, "rb") as f:
        assert sum(type(r).__name__ == "Message" for r in StreamReader(f, validate_crcs=True).records) == n


def test_sigterm_closes_to_a_valid_file(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    proc = _child(path, "term")
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 128 + signal.SIGTERM
    assert is_complete(path) and not (tmp_path / "run.mcap.partial").exists()
    assert summarize(path)["channels"][1] == {
        "topic": "/progress",
        "schema": "riskflow.Progress",
        "message_encoding": "json",
        "message_count": FLUSHED,
    }


def test_recover_rejects_what_is_not_mcap(tmp_path: Path) -> None:
    bad = tmp_path / "notes.txt"
    bad.write_bytes(b"hello, this is text\n")
    with pytest.raises(ValueError, match=r"notes\.txt is not an MCAP file"):
        recover(bad, tmp_path / "out.mcap")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(recording.MCAP_MAGIC + b"\x01\x40\x00")  # magic, then a torn header
    with pytest.raises(ValueError, match="nothing to recover"):
        recover(empty, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "out.mcap.partial").exists()
    assert not is_complete(bad) and not is_complete(empty)
