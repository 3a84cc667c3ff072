"""Reading a run's MCAP record back: is it complete, what channels, counts, time range and stage timings it holds."""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader

from riskflow.recording.recorder import MCAP_MAGIC, STAGES_TOPIC


def is_complete(path: str | os.PathLike[str]) -> bool:
    """True when the file is MCAP with a readable footer and summary section."""
    with open(path, "rb") as f:
        if os.fstat(f.fileno()).st_size < 16:
            return False
        f.seek(-8, os.SEEK_END)
        if f.read(8) != MCAP_MAGIC:
            return False
        f.seek(0)
        try:
            return make_reader(f).get_summary() is not None
        except (McapError, ValueError, struct.error, OSError):
            return False


def summarize(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What an indexed MCAP file holds: header, time range, schemas, channels with message
    counts, chunk compression, attachment and metadata names, and stage timings from /stages."""
    if not is_complete(path):
        raise ValueError(f"{path}: not a complete MCAP file (no summary: a killed writer?); try recover()")
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        schemas = summary.schemas
        stages = []
        if any(c.topic == STAGES_TOPIC for c in summary.channels.values()):
            for _, _, msg in reader.iter_messages(topics=[STAGES_TOPIC]):
                event = json.loads(msg.data)
                if event.get("event") == "end":
                    stages.append({k: v for k, v in event.items() if k != "event"})
    return {
        "path": str(path),
        "size_bytes": os.path.getsize(path),
        "library": header.library,
        "profile": header.profile,
        "start_time": stats.message_start_time,
        "end_time": stats.message_end_time,
        "message_count": stats.message_count,
        "chunk_count": stats.chunk_count,
        "compression": sorted({c.compression for c in summary.chunk_indexes}),
        "schemas": [{"id": s.id, "name": s.name, "encoding": s.encoding} for s in schemas.values()],
        "channels": [
            {
                "topic": c.topic,
                "schema": schemas[c.schema_id].name if c.schema_id in schemas else "",
                "message_encoding": c.message_encoding,
                "message_count": stats.channel_message_counts.get(c.id, 0),
            }
            for c in sorted(summary.channels.values(), key=lambda c: c.topic)
        ],
        "attachments": [a.name for a in summary.attachment_indexes],
        "metadata": [m.name for m in summary.metadata_indexes],
        "stages": stages,
    }


def format_summary(d: Mapping[str, Any]) -> str:
    """A plain aligned text rendering of :func:`summarize`'s dict."""

    def when(ns: int) -> str:
        return datetime.fromtimestamp(ns / 1e9, timezone.utc).isoformat(timespec="milliseconds")

    span = (d["end_time"] - d["start_time"]) / 1e9
    out = [
        f"file         {d['path']} ({d['size_bytes']:,} bytes, {d['library']})",
        f"time         {when(d['start_time'])} .. {when(d['end_time'])} ({span:.3f} s)",
        f"messages     {d['message_count']} in {d['chunk_count']} chunks ({', '.join(d['compression']) or 'none'})",
        f"attachments  {', '.join(d['attachments']) or '-'}",
        f"metadata     {', '.join(d['metadata']) or '-'}",
        "",
    ]
    out += _table(
        ["topic", "schema", "encoding", "messages"],
        [[c["topic"], c["schema"], c["message_encoding"], str(c["message_count"])] for c in d["channels"]],
        right=[3],
    )
    if d["stages"]:
        out.append("")
        rows = [[s["stage"], f"{s.get('seconds', float('nan')):.3f}", s.get("status", "ran")] for s in d["stages"]]
        out += _table(["stage", "seconds", "status"], rows, right=[1])
    return "\n".join(out)


def _table(headers: list[str], rows: list[list[str]], right: Sequence[int] = ()) -> list[str]:
    widths = [max(len(r[i]) for r in [headers, *rows]) for i in range(len(headers))]
    fmt = [lambda s, w=w, i=i: s.rjust(w) if i in right else s.ljust(w) for i, w in enumerate(widths)]
    lines = [[f(h) for f, h in zip(fmt, headers)], ["-" * w for w in widths]]
    lines += [[f(c) for f, c in zip(fmt, r)] for r in rows]
    return ["  ".join(cells).rstrip() for cells in lines]
