"""A small chunked MCAP writer with a cheap per-message path.

The file it writes has the layout of the ``mcap`` package's
:class:`mcap.writer.Writer` with its defaults (MCAP spec, "Records" and
"Summary Section"): magic, header, then per chunk a Chunk record (zstd)
followed by one MessageIndex per channel in it; schema and channel records
go into the chunk in progress when registered (so a reader of a cut-short
file meets them before their messages), metadata and attachments between
chunks; then DataEnd, the summary (schemas, channels, statistics, chunk,
attachment and metadata indexes, each group with a SummaryOffset), the
footer (with the summary's CRC) and the magic again. Every record but
Message is written by ``mcap.records``' own classes.

Why not ``mcap``'s writer: its ``add_message`` builds a ``Message`` record
object and writes it field by field into a ``BytesIO`` (about 10 us a
message: a third of Example 1's MCAP worker, six messages a tick), and it
compresses with ``zstandard.compress`` at level 3, with no way to pass a
compressor (a third of the worker at N = 1024). Here a message is one
``struct.pack`` of its 31-byte header and an append, and the level is a
parameter.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from typing import IO, Any

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = ["BulkMcapWriter", "MAGIC"]

MAGIC = b"\x89MCAP0\r\n"
#: A Message record's head: opcode, record length, channel id, sequence, log and publish time (ns).
_MESSAGE = struct.Struct("<BQHIQQ")


class BulkMcapWriter:
    """Writes an MCAP file to ``stream`` (binary, positioned at its start).

    chunk_size: bytes of records after which a chunk is closed (besides
    :meth:`flush`); zstd_level: the chunks' zstd level (3 is ``mcap``'s and
    zstd's default; 1 is about twice as fast, a few percent larger).
    """

    def __init__(self, stream: IO[bytes], chunk_size: int = 1 << 22, zstd_level: int = 1):
        self._out = stream
        self._chunk_size = chunk_size
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self._rb = RecordBuilder()  # non-message records on their way to the stream
        self._pos = 0  # bytes written to the stream
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: defaultdict[int, int] = defaultdict(int)  # channel id -> messages
        self._stats = dict(messages=0, chunks=0, attachments=0, metadata=0, start=0, end=0)
        # The chunk in progress: its records, their bytes, per channel (log time, offset) of each
        # message, its message count and first and last log time (ns).
        self._parts: list[bytes] = []
        self._size = 0
        self._index: defaultdict[int, list[tuple[int, int]]] = defaultdict(list)
        self._chunk_messages = 0
        self._t0 = self._t1 = 0

    # -- the data section -------------------------------------------------
    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MAGIC)
        Header(profile, library).write(self._rb)
        self._drain()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        self._schemas[sid] = s = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._in_chunk(s)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata=None) -> int:
        cid = len(self._channels) + 1
        self._channels[cid] = c = Channel(
            id=cid, topic=topic, message_encoding=message_encoding, schema_id=schema_id, metadata=metadata or {}
        )
        self._in_chunk(c)
        return cid

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """One message (times in ns). Messages are expected in log-time order
        per chunk only as far as the chunk's time range goes (min/max kept)."""
        head = _MESSAGE.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
        self._index[channel_id].append((log_time, self._size))
        self._parts += (head, data)
        self._size += 31 + len(data)
        if self._chunk_messages == 0 or log_time < self._t0:
            self._t0 = log_time
        if log_time > self._t1:
            self._t1 = log_time
        self._chunk_messages += 1
        self._counts[channel_id] += 1
        if self._size > self._chunk_size:
            self._finish_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._finish_chunk()
        at = self._pos + self._rb.count
        Metadata(name=name, metadata=data).write(self._rb)
        self._metadata_indexes.append(MetadataIndex(offset=at, length=self._pos + self._rb.count - at, name=name))
        self._stats["metadata"] += 1
        self._drain()

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        self._finish_chunk()
        at = self._pos + self._rb.count
        Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data).write(
            self._rb
        )
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=at,
                length=self._pos + self._rb.count - at,
                create_time=create_time,
                log_time=log_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self._stats["attachments"] += 1
        self._drain()

    def flush(self) -> None:
        """Close the chunk in progress (if it has messages) and hand everything to the OS."""
        self._finish_chunk()
        self._drain()
        self._out.flush()

    # -- the summary --------------------------------------------------------
    def finish(self) -> None:
        """The last chunk, DataEnd, the summary and the footer (the stream stays open)."""
        self._finish_chunk()
        DataEnd(0).write(self._rb)
        self._drain()
        start = self._pos
        sb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: Any) -> None:
            at = sb.count
            for r in records:
                r.write(sb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=start + at, group_length=sb.count - at))

        st = self._stats
        stats = Statistics(
            attachment_count=st["attachments"],
            channel_count=len(self._channels),
            channel_message_counts=dict(self._counts),
            chunk_count=st["chunks"],
            message_count=st["messages"],
            message_start_time=st["start"],
            message_end_time=st["end"],
            metadata_count=st["metadata"],
            schema_count=len(self._schemas),
        )
        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, start, offset_start), crc)
        self._write(summary)
        Footer(summary_start=start, summary_offset_start=offset_start, summary_crc=crc).write(self._rb)
        self._drain()
        self._write(MAGIC)

    # -- internals ------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._out.write(data)
        self._pos += len(data)

    def _drain(self) -> None:
        self._write(self._rb.end())

    def _new_chunk(self) -> None:
        self._parts = []
        self._size = 0
        self._index = defaultdict(list)
        self._chunk_messages = 0
        self._t0 = self._t1 = 0

    def _in_chunk(self, record: Any) -> None:
        """A schema or channel record into the chunk in progress."""
        rb = RecordBuilder()
        record.write(rb)
        data = rb.end()
        self._parts.append(data)
        self._size += len(data)

    def _finish_chunk(self) -> None:
        if not self._chunk_messages:
            return
        raw = b"".join(self._parts)
        data = self._zstd.compress(raw)
        st = self._stats
        st["start"] = self._t0 if not st["chunks"] else min(st["start"], self._t0)
        st["end"] = max(st["end"], self._t1)
        st["chunks"] += 1
        st["messages"] += self._chunk_messages
        chunk = Chunk(
            compression="zstd",
            data=data,
            message_start_time=self._t0,
            message_end_time=self._t1,
            uncompressed_crc=zlib.crc32(raw),
            uncompressed_size=len(raw),
        )
        self._drain()
        chunk_at = self._pos
        chunk.write(self._rb)
        chunk_len = self._rb.count
        index = ChunkIndex(
            message_start_time=self._t0,
            message_end_time=self._t1,
            chunk_start_offset=chunk_at,
            chunk_length=chunk_len,
            message_index_offsets={},
            message_index_length=0,
            compression="zstd",
            compressed_size=len(data),
            uncompressed_size=len(raw),
        )
        self._drain()
        index_at = self._pos
        for cid, records in self._index.items():
            index.message_index_offsets[cid] = index_at + self._rb.count
            MessageIndex(channel_id=cid, records=records).write(self._rb)
        index.message_index_length = self._rb.count
        self._drain()
        self._chunk_indexes.append(index)
        self._new_chunk()
