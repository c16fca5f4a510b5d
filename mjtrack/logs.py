"""Reading runs back from their ``run.mcap`` (the log is the source of truth).

:func:`read_header` gives what produced the run; :func:`iter_ticks` yields
the run's :class:`~mjtrack.record.tick.Tick` s in time order, decoded with
the protobuf schemas embedded in the file (no mjtrack schema code needed).
A log cut short by a hard kill has no index: it is then read sequentially
up to the last complete chunk, with a warning.
"""

from __future__ import annotations

import json
import tomllib
import warnings
from pathlib import Path
from typing import Iterator

import numpy as np

from .record.tick import RunHeader, Tick
from .sim import TeamMetrics

__all__ = ["LogError", "read_header", "iter_ticks", "iter_messages", "DECODERS", "NUMERIC_TOPICS"]

NUMERIC_TOPICS = ("/uavs/state", "/uavs/links", "/target/state", "/team/metrics")


class LogError(Exception):
    """A log that cannot be read (one line: file and reason)."""


def _reader(f):
    """(reader, indexed): the indexed (seeking) reader if the file has its
    summary, else None (a log cut short has no footer: see _stream_messages)."""
    from mcap.reader import SeekingReader
    from mcap_protobuf.decoder import DecoderFactory

    try:
        r = SeekingReader(f, decoder_factories=[DecoderFactory()])
        if r.get_summary() is not None:
            return r, True
    except Exception:  # mcap raises assorted errors on a truncated footer
        pass
    f.seek(0)
    return None, False


def _stream_messages(f, topics):
    """(schema, channel, message, decoded) for ``topics``, record by record
    from the start of the file (what reached the disk before a hard kill)."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap_protobuf.decoder import DecoderFactory

    factory = DecoderFactory()
    schemas, channels, decoders = {}, {}, {}
    for rec in StreamReader(f).records:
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


def _open(path) -> tuple:
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    f = open(path, "rb")
    magic = f.read(8)
    if magic[:5] != b"\x89MCAP":
        f.close()
        raise LogError(f"{path}: not an MCAP file")
    f.seek(0)
    return path, f


def read_header(path) -> RunHeader:
    """The run's header from the log's metadata, attachments and first tick."""
    path, f = _open(path)
    with f:
        r, indexed = _reader(f)
        meta, att = {}, {}
        if indexed:
            for m in r.iter_metadata():
                meta[m.name] = dict(m.metadata)
            for a in r.iter_attachments():
                att[a.name] = bytes(a.data)
            first = next(iter(r.iter_decoded_messages(topics=["/uavs/links"])), None)
        else:  # no summary: walk the records from the start, up to the damage
            from mcap.records import Attachment, Metadata
            from mcap.stream_reader import StreamReader

            try:
                for rec in StreamReader(f, skip_magic=False).records:
                    if isinstance(rec, Metadata):
                        meta[rec.name] = dict(rec.metadata)
                    elif isinstance(rec, Attachment):
                        att[rec.name] = bytes(rec.data)
                    if "mjtrack" in meta and "scenario.toml" in att:
                        break
            except Exception:  # a damaged record: keep what was read
                pass
            f.seek(0)
            try:
                first = next(_stream_messages(f, {"/uavs/links"}), None)
            except Exception:
                first = None
    if "mjtrack" not in meta or "scenario.toml" not in att:
        raise LogError(f"{path}: not an mjtrack run log (no 'mjtrack' metadata or scenario attachment)")
    md = meta["mjtrack"]
    text = att["scenario.toml"].decode()
    raw = tomllib.loads(text)
    net = raw.get("network", {})
    links = first[3] if first is not None else None
    ii = np.asarray(links.i, np.int64) if links is not None else np.empty(0, np.int64)
    jj = np.asarray(links.j, np.int64) if links is not None else np.empty(0, np.int64)
    return RunHeader(
        metadata=md | {"end": json.dumps(meta.get("mjtrack.end", {}))}, scenario_toml=text,
        model_xml=att.get("model.xml", b"").decode(), n=int(md["n_uav"]), T=float(md["sensor_period_s"]),
        n_ticks=int(md["n_ticks"]), altitude_m=float(raw.get("mujoco", {}).get("altitude_m", 100.0)),
        R=float(net["comm_range_m"]), r=float(net["safety_distance_m"]),
        r_a=float(net["repulsion_distance_m"]), initial_i=ii, initial_j=jj)


def _uavs(s) -> dict:
    """/uavs/state message -> per-UAV arrays (Tick field names)."""
    a = lambda v, dt=float: np.asarray(v, dt)  # noqa: E731
    n = len(s.x)
    return dict(q=np.column_stack([a(s.x), a(s.y)]), p=np.column_stack([a(s.vx), a(s.vy)]), speed=a(s.speed),
                heading=a(s.heading), z=np.column_stack([a(s.z_x), a(s.z_y)]), rho=a(s.r),
                x_hat=np.column_stack([a(s.est_x), a(s.est_y), a(s.est_vx), a(s.est_vy)]),
                M=a(s.cov).reshape(n, 4, 4), a_cmd=a(s.a_cmd), w_cmd=a(s.w_cmd), a=a(s.a), w=a(s.w),
                u=np.column_stack([a(s.ux), a(s.uy)]), saturated=a(s.saturated, bool),
                degree=a(s.degree, np.int64), error=a(s.error))


def _links(lk) -> dict:
    return dict(link_i=np.asarray(lk.i, np.int64), link_j=np.asarray(lk.j, np.int64),
                link_dist=np.asarray(lk.distance, float), link_initial=np.asarray(lk.initial, bool))


def _target(tg) -> dict:
    return dict(target=np.array([tg.x, tg.y, tg.vx, tg.vy]), target_accel=np.array([tg.ax, tg.ay]))


def _team(tm) -> dict:
    return dict(mean_error=tm.mean_error, min_pair_distance=tm.min_pair_distance,
                min_pair=(tm.min_pair_i, tm.min_pair_j), max_initial_link_distance=tm.max_initial_link_distance,
                lambda2=tm.lambda2, n_links=tm.n_links, centre_target_distance=tm.centre_target_distance,
                saturated_count=tm.saturated_count)


#: topic -> decoder of one message into named values.
DECODERS = {"/uavs/state": _uavs, "/uavs/links": _links, "/target/state": _target, "/team/metrics": _team}


def _tick(k: int, s, lk, tg, tm) -> Tick:
    u, team = _uavs(s), _team(tm)
    team.pop("saturated_count")
    err = u.pop("error")
    return Tick(k=k, t=s.t, **u, **_links(lk), **_target(tg), team=TeamMetrics(error=err, **team))


def iter_messages(path, topics) -> Iterator[tuple[str, float, object]]:
    """(topic, t, decoded message) of mjtrack's numeric ``topics`` in log-time order; a log
    without index is read sequentially, stopping with a warning at the first
    damaged record."""
    path, f = _open(path)
    with f:
        r, indexed = _reader(f)
        if not indexed:
            warnings.warn(f"{path}: no index (the run was cut short?): reading up to the last complete chunk",
                          stacklevel=3)
        t = 0.0
        try:
            it = r.iter_decoded_messages(topics=list(topics), log_time_order=True) if indexed else \
                _stream_messages(f, set(topics))
            for _schema, channel, msg, dec in it:
                t = dec.t  # mjtrack messages carry the exact simulation time (log time is rounded to ns)
                yield channel.topic, t, dec
        except Exception as e:  # a truncated stream ends in a decode error
            if indexed:
                raise LogError(f"{path}: unreadable after t = {t:.2f} s: {type(e).__name__}: {e}") from None
            warnings.warn(f"{path}: stopped after t = {t:.2f} s: {type(e).__name__}", stacklevel=3)


def iter_ticks(path) -> Iterator[Tick]:
    """Every tick of the log in time order (a tick needs all four numeric topics)."""
    cur, parts, k = None, {}, 0
    for topic, t, dec in iter_messages(path, NUMERIC_TOPICS):
        if t != cur:
            if len(parts) == 4:
                yield _tick(k, *(parts[x] for x in NUMERIC_TOPICS))
                k += 1
            cur, parts = t, {}
        parts[topic] = dec
    if len(parts) == 4:
        yield _tick(k, *(parts[x] for x in NUMERIC_TOPICS))
