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
    /uavs/state    mjtrack.UavStates         per-UAV arrays (see mjtrack.record.schemas)
    /uavs/links    mjtrack.Links             the graph G(q): links, lengths, initial or not
    /target/state  mjtrack.TargetState       true target state and acceleration
    /team/metrics  mjtrack.TeamMetrics       mean error, min pair distance, lambda_2, ...

Metadata record ``mjtrack`` holds the seed, plant, scenario name and file,
versions and git revision; ``mjtrack.end`` is written on close (``completed``
true or false, ``ticks``, ``wall_time_s``, ``mujoco_warnings``). Attachments: ``scenario.toml`` (the exact
scenario) and, on the MuJoCo plant, ``model.xml`` (the composed MJCF).
Chunks are zstd-compressed and flushed as they fill (256 KiB uncompressed by default, about 2 s of Example 1), so
a hard kill loses at most the open chunk: ``mjtrack recover`` (or the Go
``mcap recover``) rebuilds a readable file from what reached the disk.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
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
from mcap_protobuf.writer import Writer

from ..scene import uav_colours
from .ellipse import cov_ellipses
from .events import EventDetector
from .schemas import UAV_FIELDS, Links, TargetState, TeamMetrics, UavStates
from .style import ESTIMATE_ALPHA, INITIAL_LINK_RGBA, OTHER_LINK_RGBA, TARGET_RGBA
from .tick import RunHeader, Tick, TickBatch

__all__ = ["McapSink", "TOPICS"]

TOPICS = {
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",
    "/events": "foxglove.Log",
    "/uavs/state": "mjtrack.UavStates",
    "/uavs/links": "mjtrack.Links",
    "/target/state": "mjtrack.TargetState",
    "/team/metrics": "mjtrack.TeamMetrics",
}

TRAIL_S = 30.0  # seconds of trail kept in the 3D view
_GLYPH_M = 25.0  # airframe glyph length in the 3D view (the real airframe is 1.6 m)


def _colour(rgba) -> Color:
    return Color(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


class McapSink:
    """Writes ``run.mcap`` from a header and ticks (see the module doc).

    The file is complete (summary and footer written) after :meth:`close`,
    whether or not the run completed; ``mjtrack.end`` says which.
    """

    def __init__(self, path: str | Path, header: RunHeader, chunk_size: int = 1 << 18):
        self.path = Path(path)
        self.h = header
        self.n = n = header.n
        self.z_uav = header.altitude_m
        self._f = open(self.path, "wb")
        self.w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.w.add_metadata("mjtrack", header.metadata)
        self.w.add_attachment(0, 0, "scenario.toml", "application/toml", header.scenario_toml.encode())
        if header.model_xml:
            self.w.add_attachment(0, 0, "model.xml", "application/xml", header.model_xml.encode())
        self.events = EventDetector(n, header.r_a, header.r, header.initial_i, header.initial_j)
        self.colours = [_colour(c) for c in uav_colours(n)]
        self._templates()
        # The 3D scene is the bulk of a log (links grow as N^2 in dense teams);
        # beyond 64 UAVs it is written every ceil(N / 64) ticks so that a log stays
        # quick to read (all topics share chunks). /tf and the numbers stay per tick.
        self.scene_every = max(1, -(-n // 64))
        self._prev: tuple | None = None  # (poses, target) of the last tick written to /scene
        self.ticks = 0

    def write(self, ticks) -> None:
        """Write a batch of ticks (a :class:`~mjtrack.record.tick.TickBatch`, or a
        list of :class:`~mjtrack.record.tick.Tick`). Everything numeric is
        computed for the whole batch at once and turned into Python lists, so
        per tick only the protobuf messages are filled in."""
        b = TickBatch.of(ticks)
        if b is not None:
            pre = _Prepared(b)
            for k, tick in enumerate(b):
                self._write_tick(tick, pre, k)

    def _write_tick(self, tick: Tick, pre: "_Prepared", k: int) -> None:
        t_ns = int(round(tick.t * 1e9))
        self._write_numeric(pre, k, t_ns)
        self._write_tf(pre, k, t_ns)
        if tick.k % self.scene_every == 0:
            self._write_scene(pre, k, t_ns)
        ev = self.events(tick)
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
                self.w.write_message("/events", msg, log_time=t_ns, publish_time=t_ns)
        self.ticks += 1

    def close(self, end: dict) -> None:
        """``end``: :func:`~mjtrack.record.tick.end_info`, written as the ``mjtrack.end`` metadata."""
        self.w.add_metadata("mjtrack.end", {"completed": "true" if end["completed"] else "false",
                                            "ticks": str(self.ticks), "wall_time_s": repr(end["wall_time_s"]),
                                            "mujoco_warnings": json.dumps(end["mujoco_warnings"])})
        self.w.finish()
        self._f.close()

    # -- topics ---------------------------------------------------------------
    def _write_numeric(self, pre: "_Prepared", k: int, t_ns: int) -> None:
        m = UavStates(t=pre.t[k])
        for name, rows in pre.uav_cols.items():
            getattr(m, name).extend(rows[k])
        w = self.w.write_message
        w("/uavs/state", m, log_time=t_ns, publish_time=t_ns)
        lo, hi = pre.link_lo[k], pre.link_hi[k]
        lk = Links(t=pre.t[k], i=pre.link_i[lo:hi], j=pre.link_j[lo:hi], distance=pre.link_dist[lo:hi],
                   initial=pre.link_initial[lo:hi])
        w("/uavs/links", lk, log_time=t_ns, publish_time=t_ns)
        (x, y, vx, vy), (ax, ay) = pre.target[k], pre.target_accel[k]
        w("/target/state", TargetState(t=pre.t[k], x=x, y=y, vx=vx, vy=vy, ax=ax, ay=ay),
          log_time=t_ns, publish_time=t_ns)
        w("/team/metrics", TeamMetrics(t=pre.t[k], **{f: v[k] for f, v in pre.team.items()}),
          log_time=t_ns, publish_time=t_ns)

    def _write_tf(self, pre: "_Prepared", k: int, t_ns: int) -> None:
        msg = self._tf
        sec, ns = divmod(t_ns, 1_000_000_000)
        for tf, (x, y, z, w) in zip(msg.transforms, pre.poses[k]):
            tf.timestamp.seconds, tf.timestamp.nanos = sec, ns
            tf.translation.x, tf.translation.y = x, y
            tf.rotation.z, tf.rotation.w = z, w
        self.w.write_message("/tf", msg, log_time=t_ns, publish_time=t_ns)

    def _templates(self) -> None:
        """Messages reused every tick: only their numbers change (building
        protobuf objects is most of an MCAP writer's cost)."""
        n, z = self.n, self.z_uav
        self._tf = FrameTransforms(transforms=[
            FrameTransform(parent_frame_id="world", child_frame_id=f"uav{k}", translation=Vector3(z=z),
                           rotation=Quaternion(w=1.0)) for k in range(n)]
            + [FrameTransform(parent_frame_id="world", child_frame_id="target", translation=Vector3(z=0.0),
                              rotation=Quaternion(w=1.0))])
        g = _GLYPH_M
        self._uavs = SceneEntity(frame_id="world", id="uavs", arrows=[
            ArrowPrimitive(pose=Pose(position=Vector3(z=z), orientation=Quaternion(w=1.0)),
                           shaft_length=0.6 * g, shaft_diameter=0.25 * g, head_length=0.4 * g,
                           head_diameter=0.6 * g, color=self.colours[k]) for k in range(n)])
        self._target = SceneEntity(frame_id="world", id="target", cubes=[CubePrimitive(
            pose=Pose(position=Vector3(z=2.0), orientation=Quaternion(w=1.0)),
            size=Vector3(x=20.0, y=10.0, z=4.0), color=_colour(TARGET_RGBA))])
        self._links = SceneEntity(frame_id="world", id="links", lines=[
            LinePrimitive(type=LinePrimitive.LINE_LIST, thickness=3.0, scale_invariant=True,
                          color=_colour(INITIAL_LINK_RGBA)),
            LinePrimitive(type=LinePrimitive.LINE_LIST, thickness=1.5, scale_invariant=True,
                          color=_colour(OTHER_LINK_RGBA))])
        self._est = SceneEntity(frame_id="world", id="estimates", spheres=[
            sp for k in range(n) for sp in (
                SpherePrimitive(pose=Pose(position=Vector3(z=1.0), orientation=Quaternion(w=1.0)),
                                size=Vector3(x=6.0, y=6.0, z=6.0), color=self.colours[k]),
                SpherePrimitive(pose=Pose(position=Vector3(z=0.5), orientation=Quaternion(w=1.0)),
                                size=Vector3(z=0.2), color=Color(r=self.colours[k].r, g=self.colours[k].g,
                                                                 b=self.colours[k].b, a=ESTIMATE_ALPHA)))])
        self._trail = SceneEntity(frame_id="world", lifetime=Duration(seconds=int(TRAIL_S)), lines=[
            LinePrimitive(type=LinePrimitive.LINE_LIST, thickness=1.5, scale_invariant=True,
                          colors=[c for c in self.colours for _ in (0, 1)]),
            LinePrimitive(type=LinePrimitive.LINE_LIST, thickness=2.0, scale_invariant=True,
                          color=_colour(TARGET_RGBA))])
        # One SceneUpdate, mutated in place each time (constructing one copies every entity).
        self._upd = SceneUpdate(entities=[self._uavs, self._target, self._links, self._est])
        self._uavs, self._target, self._links, self._est = self._upd.entities

    def _write_scene(self, pre: "_Prepared", k: int, t_ns: int) -> None:
        sec, ns = divmod(t_ns, 1_000_000_000)
        z = self.z_uav
        upd = self._upd
        del upd.entities[4:]  # the last update's trail segment
        for e in upd.entities:
            e.timestamp.seconds, e.timestamp.nanos = sec, ns
        poses = pre.poses[k]  # N UAV rows, then the target's: x, y, qz, qw
        for arrow, (x, y, qz, qw) in zip(self._uavs.arrows, poses):
            p, o = arrow.pose.position, arrow.pose.orientation
            p.x, p.y, o.z, o.w = x, y, qz, qw
        cube = self._target.cubes[0].pose
        cube.position.x, cube.position.y, cube.orientation.z, cube.orientation.w = poses[-1]
        for line, segs in zip(self._links.lines, (pre.initial_segs[k], pre.other_segs[k])):
            del line.points[:]
            add = line.points.add
            for x0, y0, x1, y1 in segs:
                add(x=x0, y=y0, z=z)
                add(x=x1, y=y1, z=z)
        sp = self._est.spheres
        for i, (x, y, sx, sy, oz, ow) in enumerate(pre.estimates[k]):
            dot, ell = sp[2 * i], sp[2 * i + 1]
            dot.pose.position.x, dot.pose.position.y = x, y
            ell.pose.position.x, ell.pose.position.y = x, y
            ell.pose.orientation.z, ell.pose.orientation.w = oz, ow
            ell.size.x, ell.size.y = sx, sy
        cur = (poses, pre.target[k])
        if self._prev is not None:  # one trail segment per scene update, expiring after TRAIL_S
            (p0, tg0), tg = self._prev, pre.target[k]
            trail = upd.entities.add()
            trail.CopyFrom(self._trail)
            trail.id = f"trail/{self.ticks}"
            trail.timestamp.seconds, trail.timestamp.nanos = sec, ns
            add = trail.lines[0].points.add
            for (x0, y0, _, _), (x1, y1, _, _) in zip(p0[:-1], poses[:-1]):  # (the last rows are the target's)
                add(x=x0, y=y0, z=z)
                add(x=x1, y=y1, z=z)
            lt = trail.lines[1].points
            lt.add(x=tg0[0], y=tg0[1], z=0.5)
            lt.add(x=tg[0], y=tg[1], z=0.5)
        self._prev = cur
        self.w.write_message("/scene", upd, log_time=t_ns, publish_time=t_ns)


class _Prepared:
    """One batch's numbers as Python lists, indexed by the tick within the batch."""

    def __init__(self, b: TickBatch):
        K, n = b.q.shape[:2]
        x, M = b.x_hat, b.M
        cols = {"x": b.q[..., 0], "y": b.q[..., 1], "vx": b.p[..., 0], "vy": b.p[..., 1], "speed": b.speed,
                "heading": b.heading, "a_cmd": b.a_cmd, "w_cmd": b.w_cmd, "a": b.a, "w": b.w, "ux": b.u[..., 0],
                "uy": b.u[..., 1], "est_x": x[..., 0], "est_y": x[..., 1], "est_vx": x[..., 2], "est_vy": x[..., 3],
                "cov": M.reshape(K, -1), "cov_trace": np.trace(M, axis1=2, axis2=3), "z_x": b.z[..., 0],
                "z_y": b.z[..., 1], "r": b.rho, "error": b.team.error, "degree": b.degree, "saturated": b.saturated}
        self.uav_cols = {f: cols[f].tolist() for f in UAV_FIELDS}  # every field of the schema, or a KeyError
        self.t = b.t.tolist()
        # Poses for /tf and the glyphs: (K, N + 1, 4) x, y, qz, qw; the target faces its velocity.
        th = np.arctan2(b.target[:, 3], b.target[:, 2])
        uav = np.concatenate([b.q, np.sin(b.heading / 2)[..., None], np.cos(b.heading / 2)[..., None]], axis=2)
        tgt = np.stack([b.target[:, 0], b.target[:, 1], np.sin(th / 2), np.cos(th / 2)], axis=1)[:, None]
        self.poses = np.concatenate([uav, tgt], axis=1).tolist()
        self.target, self.target_accel = b.target.tolist(), b.target_accel.tolist()
        # Estimates with their 2-sigma ellipses: x, y, diameters, orientation (qz, qw).
        ax, ay, ang = cov_ellipses(M[:, :, :2, :2].reshape(-1, 2, 2), 2.0)
        est = np.stack([x[..., 0].ravel(), x[..., 1].ravel(), 2 * ax, 2 * ay, np.sin(ang / 2), np.cos(ang / 2)],
                       axis=1)
        self.estimates = est.reshape(K, n, 6).tolist()
        # Link segments x0, y0, x1, y1, per tick, split initial / later.
        off = b.link_offsets
        self.link_lo, self.link_hi = off[:-1].tolist(), off[1:].tolist()
        self.link_i, self.link_j = b.link_i.tolist(), b.link_j.tolist()
        self.link_dist, self.link_initial = b.link_dist.tolist(), b.link_initial.tolist()
        kk = np.repeat(np.arange(K), np.diff(off))
        segs = np.concatenate([b.q[kk, b.link_i], b.q[kk, b.link_j]], axis=1)  # (L, 4)
        for name, sel in (("initial_segs", b.link_initial), ("other_segs", ~b.link_initial)):
            cut = np.cumsum(np.bincount(kk[sel], minlength=K))[:-1]
            setattr(self, name, [s.tolist() for s in np.split(segs[sel], cut)])
        tm = b.team
        self.team = {"mean_error": tm.mean_error.tolist(), "min_pair_distance": tm.min_pair_distance.tolist(),
                     "min_pair_i": tm.min_pair[:, 0].tolist(), "min_pair_j": tm.min_pair[:, 1].tolist(),
                     "max_initial_link_distance": tm.max_initial_link_distance.tolist(),
                     "lambda2": tm.lambda2.tolist(), "n_links": tm.n_links.tolist(),
                     "centre_target_distance": tm.centre_target_distance.tolist(),
                     "saturated_count": np.count_nonzero(b.saturated, axis=1).tolist()}
