"""Reading runs back from their ``run.mcap`` (the log is the source of truth).

:func:`read_header` gives what produced the run (a
:class:`~mjtrack.sim.records.RunHeader`) and :func:`read_end` how it ended;
:func:`iter_batches` yields the run's ticks as
:class:`~mjtrack.sim.fields.TickBatch` es in time order, decoded with the
protobuf schemas embedded in the file and named by the field table
:data:`~mjtrack.sim.fields.FIELDS` (logs of mjtrack 0.1 read through the
table's aliases). A log cut short by a hard kill has no index: it is then
read record by record up to the last complete chunk, with a warning.
"""

from __future__ import annotations

import os
import struct
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np

from ..sim.fields import ESTIMATOR_FIELDS, ESTIMATOR_TOPIC, GROUPS, TOPICS, Field, TickBatch
from ..sim.records import RunEnd, RunHeader

__all__ = [
    "LogError",
    "read_header",
    "read_end",
    "read_meta",
    "iter_messages",
    "iter_batches",
    "iter_ticks",
    "NUMERIC_TOPICS",
    "decode",
    "columns_from",
]

#: topic -> field group.
NUMERIC_TOPICS: dict[str, str] = {topic: group for group, (topic, _name) in TOPICS.items()}
_ESTIMATOR_PREFIX = ESTIMATOR_TOPIC.split("{")[0]


def topic_group(topic: str) -> str | None:
    """The field group of a numeric topic (``estimator`` for a shadow
    estimator's ``/estimators/METHOD``), or None."""
    return NUMERIC_TOPICS.get(topic) or ("estimator" if topic.startswith(_ESTIMATOR_PREFIX) else None)


def log_topics(header: RunHeader) -> list[str]:
    """Every numeric topic of a run's log: the fields' and its shadow estimators'."""
    return [*NUMERIC_TOPICS, *(ESTIMATOR_TOPIC.format(method=m) for m in header.shadows)]


class LogError(Exception):
    """A log that cannot be read (one line: file and reason)."""


_FOOTER = struct.Struct("<BQQQI")  # the Footer record: opcode, length, summary_start, summary_offset_start, summary_crc
_MAGIC_LEN = 8


def _footer(f: IO[bytes]) -> tuple[int, int] | None:
    """(summary_start, summary_crc) of the log's Footer record, or None where
    the file does not end in one (cut short before its summary was written)."""
    size = f.seek(0, os.SEEK_END)
    at = size - _MAGIC_LEN - _FOOTER.size
    if at < _MAGIC_LEN:
        return None
    f.seek(at)
    opcode, length, start, _offsets, crc = _FOOTER.unpack(f.read(_FOOTER.size))
    if opcode != 0x02 or length != _FOOTER.size - 9 or not start <= at:
        return None
    return start, crc


def summary_damaged(f: IO[bytes]) -> bool:
    """Whether the log's summary section (its index, and its copies of the
    schemas and channels) has changed since it was written: the footer's
    summary CRC (the MCAP spec: CRC32 of the summary's bytes through the
    footer's summary_offset_start), which mcap's readers do not check; a
    changed byte there would be read as a schema or an offset. False for a log
    without a footer, a summary or its CRC (0)."""
    import zlib

    footer = _footer(f)
    if footer is None or not footer[0] or not footer[1]:
        return False
    start, crc = footer
    size = f.seek(0, os.SEEK_END)
    f.seek(start)
    return zlib.crc32(f.read(size - _MAGIC_LEN - 4 - start)) != crc


def _reader(f: IO[bytes]) -> tuple[Any, str | None]:
    """(reader, None): the indexed (seeking) reader if the file has its summary
    and the summary is sound; else (None, why not: cut short, or its index
    damaged), for reading record by record (see _stream_messages)."""
    from mcap.reader import SeekingReader
    from mcap_protobuf.decoder import DecoderFactory

    damaged = summary_damaged(f)  # (first: a damaged summary can make the reader raise, or mislead it)
    f.seek(0)
    if not damaged:
        try:
            # validate_crcs: a chunk whose bytes changed on the disk is an error, not wrong numbers
            r = SeekingReader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
            if r.get_summary() is not None:
                return r, None
        except Exception:  # mcap raises assorted errors on a truncated footer
            pass
    why = (
        "its index is damaged (the summary section's CRC does not match): reading its records in order"
        if damaged
        else "no index (the run was cut short?): reading up to the last complete chunk"
    )
    f.seek(0)
    return None, why


def _stream_messages(f: IO[bytes], topics: set[str]) -> Iterator[tuple[Any, Any, Any, Any]]:
    """(schema, channel, message, decoded) for ``topics``, record by record
    from the start of the file (what reached the disk before a hard kill)."""
    from mcap.records import Channel, DataEnd, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap_protobuf.decoder import DecoderFactory

    factory = DecoderFactory()
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    decoders: dict[int, Any] = {}
    for rec in StreamReader(f, validate_crcs=True).records:
        if isinstance(rec, DataEnd):  # (the summary after it repeats the schemas and channels: maybe damaged)
            return
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None or ch.topic not in topics:
                continue
            sc = schemas[ch.schema_id]
            if ch.id not in decoders:
                decoders[ch.id] = factory.decoder_for(ch.message_encoding, sc)
            yield sc, ch, rec, decoders[ch.id](rec.data)


def check_log_path(path: str | Path) -> Path:
    """``path`` as a Path, or LogError if it is a directory or no file."""
    path = Path(path)
    if path.is_dir():
        hint = f" (did you mean {path / 'run.mcap'}?)" if (path / "run.mcap").is_file() else ""
        raise LogError(f"{path}: is a directory, not a run log{hint}")
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    return path


def _open(path: str | Path) -> tuple[Path, IO[bytes]]:
    path = check_log_path(path)
    f = open(path, "rb")  # noqa: SIM115  (returned to the caller, who closes it)
    magic = f.read(8)
    if magic[:5] != b"\x89MCAP":
        f.close()
        raise LogError(f"{path}: {'an empty file (0 bytes)' if not magic else 'not an MCAP file'}")
    f.seek(0)
    return path, f


def read_meta(path: str | Path, whole: bool = False) -> tuple[dict[str, dict[str, str]], dict[str, bytes], Any]:
    """(metadata records by name, attachments by name, the first /uavs/links
    message or None) of a log, indexed or cut short. A log without its index
    is read up to its header's records, or with ``whole`` up to the damage
    (where a log that lost only its last bytes still has its end record)."""
    path, f = _open(path)
    meta: dict[str, dict[str, str]] = {}
    att: dict[str, bytes] = {}
    cut: int | None = None  # (the file's size, where its records ended before the header's did)
    with f:
        r, unindexed = _reader(f)
        if unindexed is None:
            try:
                for m in r.iter_metadata():
                    meta[m.name] = dict(m.metadata)
                for a in r.iter_attachments():
                    att[a.name] = bytes(a.data)
                first = next(iter(r.iter_decoded_messages(topics=["/uavs/links"])), None)
            except Exception as e:  # (a changed byte: mcap's CRC check, zstd, protobuf; as iter_messages says it)
                raise LogError(  # (no word of recover: it reads up to the first damage, here before any tick)
                    f"{path}: unreadable at its start: {type(e).__name__}: {e} (damaged before its first tick)"
                ) from None
        else:  # no summary: walk the records from the start, up to the damage
            from mcap.records import Attachment, DataEnd, Metadata
            from mcap.stream_reader import StreamReader

            try:
                for rec in StreamReader(f, skip_magic=False).records:
                    if isinstance(rec, DataEnd):  # (the summary after it: not trusted here, see _reader)
                        break
                    if isinstance(rec, Metadata):
                        meta[rec.name] = dict(rec.metadata)
                    elif isinstance(rec, Attachment):
                        att[rec.name] = bytes(rec.data)
                    if not whole and "mjtrack" in meta and "scenario.toml" in att:
                        break
            except Exception:  # a damaged record, or the end of a file cut short: keep what was read
                cut = f.seek(0, os.SEEK_END)
            f.seek(0)
            try:
                first = next(_stream_messages(f, {"/uavs/links"}), None)
            except Exception:
                first = None
    if "mjtrack" not in meta or "scenario.toml" not in att:
        if cut is not None:  # (the records ended before the header's: a log cut short in its first bytes)
            raise LogError(f"{path}: cut short or damaged at its start ({cut} bytes), before the run's header records")
        raise LogError(f"{path}: not an mjtrack run log (no 'mjtrack' metadata or scenario attachment)")
    return meta, att, first


def read_header(path: str | Path) -> RunHeader:
    """The run's :class:`~mjtrack.sim.records.RunHeader`, from the log's metadata and attachments."""
    meta, att, first = read_meta(path)
    links = first[3] if first is not None else None
    initial = (np.asarray(links.i, np.int64), np.asarray(links.j, np.int64)) if links is not None else None
    try:
        return RunHeader.from_metadata(
            meta["mjtrack"], att["scenario.toml"].decode(), att.get("model.xml", b"").decode(), initial
        )
    except (KeyError, ValueError) as e:
        raise LogError(f"{path}: damaged run metadata ({type(e).__name__}: {e})") from None


def read_end(path: str | Path) -> RunEnd | None:
    """How the run ended (its ``mjtrack.end`` record), or None for a log cut short before it."""
    meta, _, _ = read_meta(path, whole=True)
    return RunEnd.from_metadata(meta["mjtrack.end"]) if "mjtrack.end" in meta else None


def iter_messages(path: str | Path, topics: Iterable[str]) -> Iterator[tuple[str, float, Any]]:
    """(topic, t, decoded message) of mjtrack's numeric ``topics`` in log-time order; a log
    without index is read sequentially, stopping with a warning at the first
    damaged record."""
    path, f = _open(path)
    with f:
        r, unindexed = _reader(f)
        indexed = unindexed is None
        if not indexed:
            warnings.warn(f"{path}: {unindexed}", stacklevel=3)
        t = 0.0
        try:
            it = (
                r.iter_decoded_messages(topics=list(topics), log_time_order=True)
                if indexed
                else _stream_messages(f, set(topics))
            )
            for _schema, channel, _msg, dec in it:
                t = dec.t  # mjtrack messages carry the exact simulation time (log time is rounded to ns)
                yield channel.topic, t, dec
        except Exception as e:  # a truncated stream ends in a decode error
            if indexed:
                raise LogError(
                    f"{path}: unreadable after t = {t:.2f} s: {type(e).__name__}: {e} "
                    f"(mjtrack recover {path} rebuilds what is readable)"
                ) from None
            why = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            if type(e).__name__ == "EndOfFile" or isinstance(e, struct.error):  # (a record's length read past the end)
                why = "the file ends inside a record (cut short)"
            warnings.warn(f"{path}: stopped after t = {t:.2f} s: {why}", stacklevel=3)


# -- decoding by the field table ------------------------------------------------------
_PLANS: dict[tuple[str, tuple[str, ...]], list[tuple[Field, list[str]]]] = {}


def _plan(group: str, msg: Any) -> list[tuple[Field, list[str]]]:
    """Which attributes of this schema's messages hold each field of ``group``
    (today's column names, or their 0.1 aliases); fields the schema lacks are
    left out. Cached per schema."""
    desc = msg.DESCRIPTOR
    names = set(desc.fields_by_name)
    key = (desc.full_name, tuple(sorted(names)))
    plan = _PLANS.get(key)
    if plan is None:
        plan = []
        for f in GROUPS[group] if group != "estimator" else ESTIMATOR_FIELDS:
            alias = f.aliases or (None,) * len(f.cols)
            attrs = [c if c in names else a for c, a in zip(f.cols, alias)]
            if all(a is not None and a in names for a in attrs):
                plan.append((f, [a for a in attrs if a is not None]))
        _PLANS[key] = plan
    return plan


def decode(group: str, msg: Any) -> dict[str, np.ndarray]:
    """One numeric message as {field name: array} (per-UAV (N, *shape),
    per-tick (*shape), per-link (L,))."""
    out: dict[str, np.ndarray] = {}
    size = -1  # entries of the message's first field (UAVs or links)
    for f, attrs in _plan(group, msg):
        cols: list[np.ndarray] = [np.asarray(getattr(msg, a), f.numpy_dtype) for a in attrs]
        if group in ("uav", "link", "estimator"):  # repeated: one entry per UAV or link
            if f.optional and cols[0].size != size * (f.size if f.flattened else 1):
                continue  # a field this run does not have (e.g. the faults of a run without any)
            size = cols[0].size if size < 0 else size
            if f.flattened:
                a = cols[0].reshape(-1, *f.shape)
            elif f.shape:
                a = np.stack(cols, axis=-1).reshape(-1, *f.shape)
            else:
                a = cols[0]
        else:
            a = cols[0].reshape(f.shape) if f.flattened else np.array(cols, f.numpy_dtype).reshape(f.shape)
        out[f.name] = a
    return out


def columns_from(per_tick: list[dict[str, dict[str, np.ndarray]]], topics: Iterable[str]) -> tuple[dict, np.ndarray]:
    """Stack K ticks' decoded messages ({topic: {field: array}}) into batch
    columns (a shadow estimator's named ``METHOD/NAME``); returns (columns, link_offsets)."""
    cols: dict[str, np.ndarray] = {}
    offsets = np.zeros(len(per_tick) + 1, np.intp)
    for topic in topics:
        if not per_tick:
            break
        group = topic_group(topic)
        prefix = topic.removeprefix(_ESTIMATOR_PREFIX) + "/" if group == "estimator" else ""
        for name in per_tick[0][topic]:
            vals = [tk[topic][name] for tk in per_tick]
            cols[prefix + name] = np.concatenate(vals) if group == "link" else np.stack(vals)
        if group == "link":
            first = next(iter(per_tick[0][topic]), None)
            if first is not None:
                np.cumsum([tk[topic][first].size for tk in per_tick], out=offsets[1:])
    return cols, offsets


def iter_batches(path: str | Path, topics: Iterable[str] | None = None, size: int = 50) -> Iterator[TickBatch]:
    """The log's ticks in time order, ``size`` at a time, as
    :class:`~mjtrack.sim.fields.TickBatch` es (a tick needs every topic asked for)."""
    topics = list(topics or log_topics(read_header(path)))
    cur: float | None = None
    parts: dict[str, dict[str, np.ndarray]] = {}
    ts: list[float] = []
    buf: list[dict[str, dict[str, np.ndarray]]] = []
    k0 = 0

    def batch() -> TickBatch:
        cols, off = columns_from(buf, topics)
        return TickBatch(np.arange(k0, k0 + len(buf)), np.asarray(ts), cols, off)

    for topic, t, dec in iter_messages(path, topics):
        if t != cur:
            if len(parts) == len(topics):
                buf.append(parts)
                ts.append(cur)  # type: ignore[arg-type]
                if len(buf) >= size:
                    yield batch()
                    k0 += len(buf)
                    buf, ts = [], []
            cur, parts = t, {}
        parts[topic] = decode(topic_group(topic) or "", dec)
    if len(parts) == len(topics):
        buf.append(parts)
        ts.append(cur)  # type: ignore[arg-type]
    if buf:
        yield batch()


def iter_ticks(path: str | Path) -> Iterator[Any]:
    """Every tick of the log in time order (:class:`~mjtrack.sim.fields.Tick` views)."""
    for b in iter_batches(path):
        yield from b


class Recovered(NamedTuple):
    """What :func:`recover_log` rebuilt: the ticks; the damage found (None: the
    file was only cut short, as a killed run leaves it); and whether ticks
    were lost to it (damage in the data section: what follows it is not read;
    damage in the index alone loses nothing)."""

    ticks: int
    damage: str | None
    lost: bool = False


def recover_log(src: str | Path, dst: str | Path) -> Recovered:
    """Rebuild an indexed MCAP ``dst`` from a log cut short (``run.mcap.partial``):
    every record up to the end that reached the disk, or up to the first
    damaged chunk (its CRC checked: a changed byte is not copied as data),
    the per-tick topics (the shadow estimators' too) trimmed to the ticks every one of them holds, and an
    ``mjtrack.end`` record saying the run did not complete (unless the log
    has one). A complete log whose summary section (its index) is damaged is
    rebuilt from its data section, which holds every record.

    Two passes over ``src``, so that memory does not grow with the log: the
    first reads the header's records and each tick's time, the second copies
    the messages up to the last whole tick.

    ``src`` is left as it is until ``dst`` is complete: ``dst`` is written
    through ``DST.recovering``, not ``DST.partial``, which for the default
    ``dst`` is ``src`` itself (a recovery that failed, on a full disk say,
    would have destroyed the only copy). Then ``src``, if it is ``dst``'s
    ``.partial`` and was only cut short, is removed: ``dst`` supersedes it.
    A damaged ``src`` is kept (it holds the records after the damage)."""
    from mcap.records import Attachment, Channel, DataEnd, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer

    from ..files import RECOVERED_BY, atomic_output, partial_path

    src, dst = Path(src), Path(dst)
    _, f = _open(src)
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    times: dict[int, list[int]] = {}  # channel -> its messages' log times (the per-tick topics)
    meta: list[Any] = []
    atts: list[Any] = []
    with f:
        data_end = False  # (the data section read to its end: every record is there)
        damage = None
        for rec in _data_records(f):
            if isinstance(rec, str):  # (the damage, where the data section is not whole)
                damage = rec
            elif isinstance(rec, DataEnd):
                data_end = True
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
                if topic_group(rec.topic):
                    times.setdefault(rec.id, [])  # (a channel may be recorded again: its count goes on)
            elif isinstance(rec, Message):
                if rec.channel_id in times:
                    times[rec.channel_id].append(rec.log_time)
            elif isinstance(rec, Metadata):
                meta.append(rec)
            elif isinstance(rec, Attachment):
                atts.append(rec)
        if data_end and damage is None and summary_damaged(f):
            damage = "the summary section (the index) is damaged: its CRC does not match"
        if not any(m.name == "mjtrack" for m in meta):
            raise LogError(f"{src}: not an mjtrack run log, or cut before its header was written")
        if data_end and damage is None and _footer(f) is not None and not src.name.endswith(".partial"):
            raise LogError(
                f"{src}: a complete, undamaged log (every chunk's CRC and the index's checked): nothing to recover"
            )
        # the per-tick topics, the shadow estimators' too (a tick is kept only if every one of them holds it)
        main = {channels[cid].topic for cid in times} >= set(NUMERIC_TOPICS)
        ticks = min(len(v) for v in times.values()) if main else 0
        if ticks == 0:
            if damage is not None:  # (the file may be whole: the damage came before its first tick)
                raise LogError(f"{src}: damaged before its first complete tick ({damage}): nothing to recover")
            raise LogError(f"{src}: no complete tick reached the disk: nothing to recover")
        t_last = min(sorted(v)[ticks - 1] for v in times.values())  # the last tick every numeric topic holds
        del times
        with atomic_output(dst, dst.with_name(dst.name + ".recovering")) as tmp, open(tmp, "wb") as out:
            w = Writer(out, compression=CompressionType.ZSTD)
            w.start(profile="", library=RECOVERED_BY)
            sid = {old: w.register_schema(s.name, s.encoding, s.data) for old, s in schemas.items()}
            cid = {
                old: w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0), c.metadata)
                for old, c in channels.items()
            }
            f.seek(0)
            for rec in _data_records(f):  # (the same records again, up to the same damage)
                if isinstance(rec, Message) and rec.log_time <= t_last and rec.channel_id in cid:
                    w.add_message(cid[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
            for a in atts:
                w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            names = {m.name for m in meta}
            for m in meta:
                w.add_metadata(m.name, m.metadata)
            if "mjtrack.end" not in names:
                why = "recovered from a run that was killed" if damage is None else f"recovered up to damage: {damage}"
                w.add_metadata("mjtrack.end", RunEnd(False, ticks, float("nan"), None, why).metadata())
            w.finish()
            out.flush()
            os.fsync(out.fileno())  # (on the disk before the rename and before its source is removed)
    if damage is None and src.resolve() == partial_path(dst).resolve():
        src.unlink()
    return Recovered(ticks, damage, lost=damage is not None and not data_end)


def _data_records(f: IO[bytes]) -> Iterator[Any]:
    """The records of the log's data section in file order, from the start,
    ending with its DataEnd record; where the section is damaged, the records
    before the damage and then one string saying what it is; where the file
    is cut short (a killed run), the records that reached the disk."""
    from mcap.exceptions import EndOfFile
    from mcap.records import DataEnd
    from mcap.stream_reader import StreamReader

    try:
        for rec in StreamReader(f, skip_magic=False, validate_crcs=True).records:
            yield rec
            if isinstance(rec, DataEnd):  # (the summary section after it: checked by its CRC instead)
                return
    except (EndOfFile, struct.error):  # the end a killed run did not write
        return
    except Exception as e:  # damage before the end: a chunk's CRC, its compressed bytes, a record's framing
        yield f"{type(e).__name__}: {e}".rstrip(": ")
