"""Recovering the MCAP record a killed writer left: its flushed chunks (and any readable part of the open one) rewritten as a valid indexed file."""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from io import BytesIO
from pathlib import Path
from typing import Any

import mcap.writer
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk

from riskflow.recording.recorder import MCAP_MAGIC


def recover(path: str | os.PathLike[str], out_path: str | os.PathLike[str]) -> int:
    """Rewrite an MCAP file left by a killed writer (no summary/footer) as a valid indexed file.

    Keeps every schema, channel, message, attachment and metadata record that reached disk
    complete, in order, plus the messages that can be decompressed from a final open chunk;
    a complete chunk that fails its CRC is dropped. Writes with mcap's Writer (zstd, CRCs) to
    ``out_path`` via a temporary name and returns the number of messages written. Raises
    ValueError when ``path`` is not MCAP or holds nothing recoverable.
    """
    path, out_path = Path(path), Path(out_path)
    with open(path, "rb") as f:
        head = f.read(8)
        if head != MCAP_MAGIC:
            raise ValueError(f"{path} is not an MCAP file: it starts with {head!r}, not the MCAP magic {MCAP_MAGIC!r}")
        size = os.fstat(f.fileno()).st_size
        records = _data_records(f, size)
        first = next(records, None)
        if not isinstance(first, Header):
            raise ValueError(f"{path}: MCAP magic but no complete header record; nothing to recover")
        tmp = out_path.with_name(out_path.name + ".partial")
        try:
            count = _rewrite(first, records, tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    os.replace(tmp, out_path)
    return count


def _rewrite(header: Header, records: Iterator[Any], out: Path, source: Path) -> int:
    schema_ids: dict[int, int] = {0: 0}
    channel_ids: dict[int, int] = {}
    messages = kept = 0
    with open(out, "wb") as f:
        writer = mcap.writer.Writer(f, compression=mcap.writer.CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
        writer.start(profile=header.profile, library=header.library)
        for rec in records:
            if isinstance(rec, Schema) and rec.id not in schema_ids:
                schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and rec.id not in channel_ids and rec.schema_id in schema_ids:
                channel_ids[rec.id] = writer.register_channel(
                    rec.topic, rec.message_encoding, schema_ids[rec.schema_id], dict(rec.metadata)
                )
            elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                writer.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                messages += 1
            elif isinstance(rec, Attachment):
                writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                kept += 1
            elif isinstance(rec, Metadata):
                writer.add_metadata(rec.name, dict(rec.metadata))
                kept += 1
        if messages + kept == 0:
            raise ValueError(f"{source}: an MCAP file with no complete message, attachment or metadata; nothing to recover")
        writer.add_metadata("riskflow.recovered", {"source": source.name, "messages": str(messages)})
        writer.finish()
    return messages


def _data_records(f: Any, size: int) -> Iterator[Any]:
    """Data-section records of an MCAP file, in order, up to DataEnd or the first incomplete record.

    mcap's StreamReader accepts short reads at a truncated end, so record bounds are checked here
    against the file size and each complete record is parsed with mcap's record classes.
    """
    while True:
        start = f.tell()
        head = f.read(9)
        if len(head) < 9:
            return
        opcode, length = struct.unpack("<BQ", head)
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            return
        if length > size - start - 9:
            if opcode == Opcode.CHUNK:
                yield from _salvage_chunk(f.read())
            return
        body = f.read(length)
        stream = ReadDataStream(BytesIO(body))
        if opcode == Opcode.CHUNK:
            try:
                yield from breakup_chunk(Chunk.read(stream), validate_crc=True)
            except (CRCValidationError, zstandard.ZstdError, McapError, struct.error):
                continue
        elif opcode == Opcode.ATTACHMENT:
            att = Attachment.read(stream)
            if _attachment_crc_ok(body):
                yield att
        elif opcode == Opcode.HEADER:
            yield Header.read(stream)
        elif opcode == Opcode.METADATA:
            yield Metadata.read(stream)
        else:
            rec = _read_inner(opcode, length, stream)
            if rec is not None:
                yield rec


def _read_inner(opcode: int, length: int, stream: ReadDataStream) -> Any:
    """A Schema, Channel or Message record from its body, else None."""
    if opcode == Opcode.SCHEMA:
        return Schema.read(stream)
    if opcode == Opcode.CHANNEL:
        return Channel.read(stream)
    if opcode == Opcode.MESSAGE:
        return Message.read(stream, length)
    return None


def _attachment_crc_ok(body: bytes) -> bool:
    (crc,) = struct.unpack("<I", body[-4:])
    return crc == 0 or crc == zlib.crc32(body[:-4])


def _salvage_chunk(data: bytes) -> Iterator[Any]:
    """The complete Schema/Channel/Message records in the decodable part of a truncated chunk."""
    if len(data) < 32:
        return
    (clen,) = struct.unpack_from("<I", data, 28)
    compression = data[32 : 32 + clen].decode("utf-8", "replace")
    payload = data[32 + clen + 8 :]
    if compression == "zstd":
        try:
            inner = zstandard.ZstdDecompressor().decompressobj().decompress(payload)
        except zstandard.ZstdError:
            return
    elif compression == "":
        inner = payload
    else:
        return
    pos = 0
    while pos + 9 <= len(inner):
        opcode, length = struct.unpack_from("<BQ", inner, pos)
        if length > len(inner) - pos - 9:
            return
        rec = _read_inner(opcode, length, ReadDataStream(BytesIO(inner[pos + 9 : pos + 9 + length])))
        if rec is not None:
            yield rec
        pos += 9 + length
