"""``run.mcap``: the run as an MCAP log that Foxglove opens with no set-up.

Topics (log time = simulation time, ns from 0; one message per tick each):

    /tf            foxglove.FrameTransforms  world -> uav{i}, world -> target
    /scene         foxglove.SceneUpdate      (every ceil(N/64) ticks) airframe and target glyphs, links (initial
                                             links thick blue, later ones thin grey), each
                                             UAV's estimate with its 2-sigma ellipse, and one
                                             trail segment per tick that expires after 30 s
    /events        foxglove.Log              link formed / lost, pair within r_a or r,
                                             saturation start (ticks with events; one line
                                             per kind and tick)
    /uavs/state    mjtrack.UavStates         per-UAV arrays        } the columns of
    /uavs/links    mjtrack.Links             the graph G(q)        } mjtrack.sim.fields.FIELDS
    /target/state  mjtrack.TargetState       true target state     } (see mjtrack.record.schemas)
    /team/metrics  mjtrack.TeamMetrics       team metrics          }

Metadata record ``mjtrack`` is the run's header (:meth:`RunHeader.metadata`:
seed, plant, scenario name and file, ranges, G_0, versions and git
revision); ``mjtrack.end`` is written on close (:meth:`RunEnd.metadata`:
``completed`` true or false, ``ticks``, ``wall_time_s``, plant warnings). Attachments: ``scenario.toml`` (the exact
scenario) and, on the MuJoCo plant, ``model.xml`` (the composed MJCF).
Chunks are zstd-compressed (level 1), and closed and handed to the OS with every batch of
ticks (25 by default) or when they reach 4 MiB, so a hard kill of the run loses
only the ticks that had not yet reached the worker (the batch being filled, and one
in flight). The cut-short ``run.mcap.partial`` has no index: ``mjtrack recover``
rebuilds an indexed ``run.mcap`` from it (stock readers need that; mjtrack's own
reader also reads the partial file record by record). A chunk a batch (not
many small ones) keeps the writer's index, held until the file is closed,
small: about 1 kB a chunk.

The numeric topics and /tf are encoded from the batch's arrays straight to
protobuf's wire format (:mod:`.wire`: no message object, no Python number
per value; at N = 1024 the worker went from 22 to 6 ms a tick); the scene
and the events, written less often, are filled in as protobuf objects. The
file is written by the ``mcap`` package's writer (about 10 us a message);
foxglove-sdk's Rust writer was measured against ``mcap``'s
(``python -m mjtrack.bench --only 12``): building the messages, not writing
them, was the bulk of the cost.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.duration_pb2 import Duration
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import build_file_descriptor_set

from ..sim.fields import ESTIMATOR_FIELDS, ESTIMATOR_TOPIC, GROUPS, TickBatch
from ..sim.fields import TOPICS as FIELD_TOPICS
from ..sim.records import RunEnd, RunHeader
from ..style import ESTIMATE_ALPHA, INITIAL_LINK_RGBA, OTHER_LINK_RGBA, TARGET_RGBA, uav_colours
from .ellipse import cov_ellipses
from .events import EventDetector
from .schemas import SCHEMAS
from .wire import DoubleSlots, FrameTransformsEncoder, MessageEncoder, length_delimited, point3s, varint

__all__ = ["McapSink", "TOPICS"]

_NUMERIC = tuple((topic, SCHEMAS[group]) for group, (topic, _name) in FIELD_TOPICS.items())

#: topic -> schema name.
TOPICS = {
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",
    "/events": "foxglove.Log",
    **{topic: f"mjtrack.{name}" for topic, name in FIELD_TOPICS.values()},
}

TRAIL_S = 30.0  # seconds of trail kept in the 3D view
#: Field numbers of the links entity written as bytes: SceneUpdate.entities,
#: SceneEntity.lines, LinePrimitive.points.
_ENTITIES = SceneUpdate.DESCRIPTOR.fields_by_name["entities"].number
_LINES = SceneEntity.DESCRIPTOR.fields_by_name["lines"].number
_POINTS = LinePrimitive.DESCRIPTOR.fields_by_name["points"].number
_TIMESTAMP = SceneEntity.DESCRIPTOR.fields_by_name["timestamp"].number
_ID = SceneEntity.DESCRIPTOR.fields_by_name["id"].number
_GLYPH_M = 25.0  # airframe glyph length in the 3D view (the real airframe is 1.6 m)


def _colour(rgba) -> Color:
    return Color(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


class McapSink:
    """Writes ``run.mcap`` from a header and ticks (see the module doc).

    The file is complete (summary and footer written) after :meth:`close`,
    whether or not the run completed; ``mjtrack.end`` says which.
    """

    def __init__(self, path: str | Path, header: RunHeader, chunk_size: int = 1 << 22):
        self.path = Path(path)
        self.h = header
        self.n = n = header.n
        self.z_uav = header.altitude_m
        self._f = open(self.path, "wb")  # noqa: SIM115  (closed in close())
        self.w = McapWriter(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.w.start(profile="", library="mjtrack (mcap, protobuf)")
        self._channels: dict[str, int] = {}  # topic -> channel id
        self.w.add_metadata("mjtrack", header.metadata())
        self.w.add_attachment(0, 0, "scenario.toml", "application/toml", header.scenario_toml.encode())
        if header.model_xml:
            self.w.add_attachment(0, 0, "model.xml", "application/xml", header.model_xml.encode())
        s = header.scenario()
        failures = tuple((lf.a, lf.b, lf.t_s, lf.t_s + lf.duration_s) for lf in s.faults.link_failures)
        outage = max(10, round(2 * s.comms.mean_burst_ticks))  # (twice a mean burst: a long one)
        self.events = EventDetector(
            n, header.r_a, header.r, header.initial_i, header.initial_j, failures, outage_ticks=outage
        )
        self._encoders: dict[Any, MessageEncoder] = {}  # message class -> its wire encoder
        self._tf_encoder = FrameTransformsEncoder([f"uav{k}" for k in range(n)] + ["target"])
        self.colours = [_colour(c) for c in uav_colours(n)]
        self._templates()
        # The 3D scene is the bulk of a log (links grow as N^2 in dense teams);
        # beyond 64 UAVs it is written every ceil(N / 64) ticks so that a log stays
        # quick to read (all topics share chunks). /tf and the numbers stay per tick.
        self.scene_every = max(1, -(-n // 64))
        self._prev: tuple | None = None  # (poses, target) of the last tick written to /scene
        self.ticks = 0

    def write(self, ticks: TickBatch) -> None:
        """Write a :class:`~mjtrack.sim.fields.TickBatch`. Everything numeric is
        computed for the whole batch at once and turned into Python lists, so
        per tick only the protobuf messages are filled in."""
        if len(ticks):
            pre = _Prepared(ticks, self._encoder, self.scene_every, self.z_uav)
            t_ns = [round(t * 1e9) for t in ticks.t.tolist()]
            pre.tf = self._tf_encoder.encode_ticks(t_ns, *pre.all_frames())  # (every tick's /tf at once)
            pre.scene_bodies = [slots.fill(v) for slots, v in zip(self._slots, pre.scene_values)]
            self._scene_geometry(pre)
            events = self.events.batch(ticks)  # (None: the batch needs the detector tick by tick)
            for k, tick_k in enumerate(ticks.k.tolist()):
                ev = events[k] if events is not None else self.events(ticks[k])
                self._write_tick(tick_k, ev, pre, k, t_ns[k])
            # Close the chunk and hand it to the OS with every batch, so a hard
            # kill of the run loses only what had not reached this worker.
            self.w.flush()

    def _encoder(self, cls: Any) -> MessageEncoder:
        if cls not in self._encoders:
            self._encoders[cls] = MessageEncoder(cls.DESCRIPTOR)
        return self._encoders[cls]

    def _write(self, topic: str, cls: Any, data: bytes, t_ns: int) -> None:
        """One message of type ``cls`` (its serialised bytes) on ``topic``;
        the topic's channel and protobuf schema are registered on first use."""
        ch = self._channels.get(topic)
        if ch is None:
            schema = build_file_descriptor_set(cls).SerializeToString()  # (what mcap_protobuf registers)
            ch = self.w.register_channel(
                topic, "protobuf", self.w.register_schema(cls.DESCRIPTOR.full_name, "protobuf", schema)
            )
            self._channels[topic] = ch
        self.w.add_message(ch, log_time=t_ns, data=data, publish_time=t_ns)

    def _write_tick(self, tick_k: int, ev: list, pre: _Prepared, k: int, t_ns: int) -> None:
        """Batch row k: tick number tick_k, its events ev."""
        self._write_numeric(pre, k, t_ns)
        self._write_tf(pre, k, t_ns)
        if tick_k % self.scene_every == 0:
            self._write_scene(pre, k, t_ns)
        if ev:
            # One Log line per kind and tick: a large team changes dozens of links a
            # tick, and one record each would dominate the log's read time.
            sec, ns = divmod(t_ns, 1_000_000_000)
            kinds: dict[str, list] = {}
            for e in ev:
                kinds.setdefault(e.kind, []).append(e)
            for kind, es in kinds.items():
                text = es[0].message if len(es) == 1 else f"{len(es)} x {kind}: " + "; ".join(e.message for e in es)
                msg = Log(level=max(e.level for e in es), message=text, name=kind)
                msg.timestamp.seconds, msg.timestamp.nanos = sec, ns
                self._write("/events", Log, msg.SerializeToString(), t_ns)
        self.ticks += 1

    def close(self, end: RunEnd) -> None:
        """Write ``end`` as the ``mjtrack.end`` metadata (with the ticks this file holds) and the summary."""
        self.w.add_metadata("mjtrack.end", end.metadata() | {"ticks": str(self.ticks)})
        self.w.finish()
        self._f.close()

    # -- topics ---------------------------------------------------------------
    def _write_numeric(self, pre: _Prepared, k: int, t_ns: int) -> None:
        for topic, cls, messages in pre.numeric:
            self._write(topic, cls, messages[k], t_ns)

    def _write_tf(self, pre: _Prepared, k: int, t_ns: int) -> None:
        self._write("/tf", FrameTransforms, pre.tf[k], t_ns)

    def _templates(self) -> None:
        """The scene's entities as bytes (protobuf's per-field cost was most of
        an MCAP writer's time): each entity serialised once, its changing
        numbers left as slots (:class:`~.wire.DoubleSlots`) that each batch
        fills from its arrays; the timestamp goes in front per update (a
        message's fields may come in any order)."""
        n, z = self.n, self.z_uav
        g = _GLYPH_M
        S = DoubleSlots.sentinels
        u = S(4 * n).reshape(n, 4)  # per UAV: x, y, qz, qw
        uavs = SceneEntity(
            frame_id="world",
            id="uavs",
            arrows=[
                ArrowPrimitive(
                    pose=Pose(
                        position=Vector3(x=u[k, 0], y=u[k, 1], z=z), orientation=Quaternion(z=u[k, 2], w=u[k, 3])
                    ),
                    shaft_length=0.6 * g,
                    shaft_diameter=0.25 * g,
                    head_length=0.4 * g,
                    head_diameter=0.6 * g,
                    color=self.colours[k],
                )
                for k in range(n)
            ],
        )
        c = S(4)  # the target's x, y, qz, qw
        target = SceneEntity(
            frame_id="world",
            id="target",
            cubes=[
                CubePrimitive(
                    pose=Pose(position=Vector3(x=c[0], y=c[1], z=2.0), orientation=Quaternion(z=c[2], w=c[3])),
                    size=Vector3(x=20.0, y=10.0, z=4.0),
                    color=_colour(TARGET_RGBA),
                )
            ],
        )
        e = S(8 * n).reshape(n, 8)  # per UAV: the dot's x, y; the ellipse's x, y, qz, qw, size x, size y
        est = SceneEntity(
            frame_id="world",
            id="estimates",
            spheres=[
                sp
                for k in range(n)
                for sp in (
                    SpherePrimitive(
                        pose=Pose(position=Vector3(x=e[k, 0], y=e[k, 1], z=1.0), orientation=Quaternion(w=1.0)),
                        size=Vector3(x=6.0, y=6.0, z=6.0),
                        color=self.colours[k],
                    ),
                    SpherePrimitive(
                        pose=Pose(
                            position=Vector3(x=e[k, 2], y=e[k, 3], z=0.5), orientation=Quaternion(z=e[k, 4], w=e[k, 5])
                        ),
                        size=Vector3(x=e[k, 6], y=e[k, 7], z=0.2),
                        color=Color(r=self.colours[k].r, g=self.colours[k].g, b=self.colours[k].b, a=ESTIMATE_ALPHA),
                    ),
                )
            ],
        )
        self._slots = [
            DoubleSlots(uavs.SerializeToString(), u.ravel()),
            DoubleSlots(target.SerializeToString(), c),
            DoubleSlots(est.SerializeToString(), e.ravel()),
        ]
        # The links (the bulk of a large team's scene: 2 points a link): each line's
        # fixed fields once, its points from the segment arrays (wire.point3s).
        self._links_head = SceneEntity(frame_id="world", id="links").SerializeToString()
        self._link_lines = [
            LinePrimitive(
                type=LinePrimitive.LINE_LIST, thickness=3.0, scale_invariant=True, color=_colour(INITIAL_LINK_RGBA)
            ).SerializeToString(),
            LinePrimitive(
                type=LinePrimitive.LINE_LIST, thickness=1.5, scale_invariant=True, color=_colour(OTHER_LINK_RGBA)
            ).SerializeToString(),
        ]
        # One trail segment an update (id trail/<tick>), expiring after TRAIL_S.
        self._trail_head = SceneEntity(frame_id="world", lifetime=Duration(seconds=int(TRAIL_S))).SerializeToString()
        self._trail_lines = [
            LinePrimitive(
                type=LinePrimitive.LINE_LIST,
                thickness=1.5,
                scale_invariant=True,
                colors=[c for c in self.colours for _ in (0, 1)],
            ).SerializeToString(),
            LinePrimitive(
                type=LinePrimitive.LINE_LIST, thickness=2.0, scale_invariant=True, color=_colour(TARGET_RGBA)
            ).SerializeToString(),
        ]

    def _scene_geometry(self, pre: _Prepared) -> None:
        """The point runs of every scene tick of the batch at once (a few numpy
        calls a batch, not a few a tick: at N = 4 the per-call overhead was
        most of /scene's cost): ``pre.trails[r]``, scene row r's trail
        segments as (UAVs' run, target's run) bytes (None for the run's first
        update: no segment yet), and ``pre.links[r]``, its (initial links',
        other links') runs; a run is :func:`~.wire.point3s` bytes."""
        b, n, z, rows = pre._b, self.n, self.z_uav, pre.scene
        R = rows.size
        poses = pre.poses[rows]  # (R, N + 1, 4)
        tg = pre.target[rows, :2]  # (R, 2)
        # Trails: from the previous scene update (the last batch's, or the row before) to this one.
        if self._prev is not None:
            p_prev = np.concatenate([self._prev[0][None, :n, :2], poses[:-1, :n, :2]])
            t_prev = np.concatenate([self._prev[1][None, :2], tg[:-1]])
            first = 0
        else:
            p_prev, t_prev = poses[:-1, :n, :2], tg[:-1]
            first = 1
        m = R - first  # rows with a segment
        seg = np.empty((m, n, 2, 3))
        seg[:, :, 0, :2], seg[:, :, 1, :2], seg[..., 2] = p_prev, poses[first:, :n, :2], z
        tgt = np.empty((m, 2, 3))
        tgt[:, 0, :2], tgt[:, 1, :2], tgt[..., 2] = t_prev, tg[first:], 0.5
        uav_runs, tgt_runs = point3s(_POINTS, seg), point3s(_POINTS, tgt)
        wu, wt = len(uav_runs) // max(m, 1), len(tgt_runs) // max(m, 1)
        pre.trails = [None] * first + [
            (uav_runs[r * wu : (r + 1) * wu], tgt_runs[r * wt : (r + 1) * wt]) for r in range(m)
        ]
        if R:
            self._prev = (poses[-1], pre.target[rows[-1]])
        # Links: every scene tick's links, grouped by tick, the initial ones first, as point pairs.
        off = b.link_offsets
        counts = off[rows + 1] - off[rows]
        sel = np.concatenate([np.arange(off[k], off[k + 1]) for k in rows]) if R else np.empty(0, np.intp)
        tick = np.repeat(np.arange(R), counts)
        init = b.link_initial[sel]
        order = np.argsort(2 * tick + ~init, kind="stable")
        sel, tick, init = sel[order], tick[order], init[order]
        kk = rows[tick]
        pts = np.empty((sel.size, 2, 3))
        pts[:, 0, :2], pts[:, 1, :2], pts[..., 2] = b.q[kk, b.link_i[sel]], b.q[kk, b.link_j[sel]], z
        runs = point3s(_POINTS, pts)
        w = len(runs) // max(2 * sel.size, 1) * 2  # bytes a link (two points)
        start = np.concatenate([[0], np.cumsum(counts)])
        n_init = np.bincount(tick[init], minlength=R) if R else np.zeros(0, np.intp)
        pre.links = [
            (runs[w * a : w * (a + i)], runs[w * (a + i) : w * e])
            for a, i, e in zip(start[:-1].tolist(), n_init.tolist(), start[1:].tolist())
        ]

    def _write_scene(self, pre: _Prepared, k: int, t_ns: int) -> None:
        sec, ns = divmod(t_ns, 1_000_000_000)
        ts = length_delimited(_TIMESTAMP, b"\x08" + varint(sec) + b"\x10" + varint(ns))
        row = pre.scene_row[k]
        ents = [ts + bodies[row] for bodies in pre.scene_bodies]  # the UAVs, the target, the estimates
        trail = pre.trails[row]
        if trail is not None:  # one trail segment per scene update, expiring after TRAIL_S
            ents.append(
                ts
                + self._trail_head
                + length_delimited(_ID, f"trail/{self.ticks}".encode())
                + length_delimited(_LINES, self._trail_lines[0] + trail[0])
                + length_delimited(_LINES, self._trail_lines[1] + trail[1])
            )
        ents.append(
            ts
            + self._links_head
            + b"".join(length_delimited(_LINES, fixed + pts) for fixed, pts in zip(self._link_lines, pre.links[row]))
        )
        self._write("/scene", SceneUpdate, b"".join(length_delimited(_ENTITIES, x) for x in ents), t_ns)


def _columns(fields: Any, get: Any, group: str, K: int, n: int, present: Any = None) -> dict[str, np.ndarray]:
    """The protobuf columns of ``fields`` for K ticks, as arrays: (K, ...) per
    tick, or for links the concatenated links of all ticks (``get(name)``
    gives a field's batch array)."""
    cols: dict[str, np.ndarray] = {}
    for f in fields:
        if present is not None and not present(f.name):
            continue
        a = get(f.name)
        if group == "link":
            cols[f.cols[0]] = a
            continue
        flat = a.reshape(K, n, f.size) if group == "uav" else a.reshape(K, f.size)
        if f.flattened:
            cols[f.cols[0]] = flat.reshape(K, -1)
        else:
            for c, name in enumerate(f.cols):
                cols[name] = flat[..., c]
    return cols


class _Prepared:
    """One batch's messages and numbers, indexed by the tick within the batch:
    the numeric topics' messages already encoded (every tick), the frames
    for /tf, and the scene's numbers as Python lists for the ticks that
    write /scene (every ``scene_every``-th)."""

    def __init__(self, b: TickBatch, encoder: Any, scene_every: int, z_uav: float):
        K, n = b.q.shape[:2]
        x, M = b.x_hat, b.M
        self.z_uav = z_uav
        self.tf: list[bytes] = []  # every tick's /tf message (McapSink.write fills it)
        # The numeric topics: (topic, message class, [bytes per tick]), one per
        # group of FIELDS, then one per shadow estimator.
        off = b.link_offsets
        self.numeric: list[tuple[str, Any, list[bytes]]] = []
        for (topic, cls), group in zip(_NUMERIC, FIELD_TOPICS):
            cols = _columns(GROUPS[group], b.column, group, K, n, present=b.fields.__contains__)
            # (an optional field absent from the run is left empty)
            self.numeric.append((topic, cls, encoder(cls).encode_ticks(b.t, cols, off if group == "link" else None)))
        for m in b.methods:
            cls = SCHEMAS["estimator"]
            cols = _columns(
                ESTIMATOR_FIELDS,
                lambda name, m=m: b.column(f"{m}/{name}"),
                "uav",
                K,
                n,
                present=lambda name, m=m: f"{m}/{name}" in b.__dict__,
            )
            self.numeric.append((ESTIMATOR_TOPIC.format(method=m), cls, encoder(cls).encode_ticks(b.t, cols, None)))
        # Poses for /tf and the glyphs: (K, N + 1, 4) x, y, qz, qw; the target faces its velocity.
        th = np.arctan2(b.target[:, 3], b.target[:, 2])
        uav = np.concatenate([b.q, np.sin(b.heading / 2)[..., None], np.cos(b.heading / 2)[..., None]], axis=2)
        tgt = np.stack([b.target[:, 0], b.target[:, 1], np.sin(th / 2), np.cos(th / 2)], axis=1)[:, None]
        self.poses = np.concatenate([uav, tgt], axis=1)
        self.target = b.target
        scene = np.flatnonzero(b.k % scene_every == 0)
        self.scene = scene  # (R,) the batch rows that write /scene
        self.scene_row = {int(k): r for r, k in enumerate(scene)}
        self.trails: list[tuple[bytes, bytes] | None] = []  # per scene row (McapSink._scene_geometry fills them)
        self.links: list[tuple[bytes, bytes]] = []
        # Estimates with their 2-sigma ellipses (scene ticks): x, y, diameters, orientation (qz, qw).
        ax, ay, ang = cov_ellipses(M[scene, :, :2, :2].reshape(-1, 2, 2), 2.0)
        xs = x[scene]
        est = np.stack(
            [xs[..., 0].ravel(), xs[..., 1].ravel(), 2 * ax, 2 * ay, np.sin(ang / 2), np.cos(ang / 2)], axis=1
        )
        est = est.reshape(scene.size, n, 6)
        # The scene's slot values (McapSink._templates' order) for the scene ticks, filled by McapSink.write.
        dots = np.concatenate([est[..., :2], est[..., :2], est[..., 4:6], est[..., 2:4]], axis=2)  # (R, N, 8)
        self.scene_values = [self.poses[scene, :n].reshape(scene.size, 4 * n), self.poses[scene, n], dots]
        self.scene_bodies: list[list[bytes]] = []
        self._b = b

    def all_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Translations (K, N + 1, 3) and rotations (K, N + 1, 4) x, y, z, w of every tick's /tf."""
        p = self.poses  # (K, N + 1, 4): x, y, qz, qw
        z = np.full(p.shape[:2], self.z_uav)
        z[:, -1] = 0.0  # (the target is on the ground)
        zero = np.zeros(p.shape[:2])
        return np.stack([p[..., 0], p[..., 1], z], axis=2), np.stack([zero, zero, p[..., 2], p[..., 3]], axis=2)
