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
import math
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
from mcap.writer import CompressionType
from mcap_protobuf.writer import Writer

from ..scene import uav_colours
from .ellipse import cov_ellipses
from .events import EventDetector
from .schemas import Links, TargetState, TeamMetrics, UavStates
from .style import ESTIMATE_ALPHA, INITIAL_LINK_RGBA, OTHER_LINK_RGBA, TARGET_RGBA
from .tick import RunHeader, Tick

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
        self._prev: Tick | None = None  # the last tick written to /scene
        self.ticks = 0

    def write(self, tick: Tick) -> None:
        t_ns = int(round(tick.t * 1e9))
        self._write_numeric(tick, t_ns)
        self._write_tf(tick, t_ns)
        if tick.k % self.scene_every == 0:
            self._write_scene(tick, t_ns)
            self._prev = tick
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
    def _write_numeric(self, k: Tick, t_ns: int) -> None:
        m = UavStates(t=k.t)
        x, M = k.x_hat, k.M
        cols = {
            "x": k.q[:, 0], "y": k.q[:, 1], "vx": k.p[:, 0], "vy": k.p[:, 1], "speed": k.speed,
            "heading": k.heading, "a_cmd": k.a_cmd, "w_cmd": k.w_cmd, "a": k.a, "w": k.w,
            "ux": k.u[:, 0], "uy": k.u[:, 1], "est_x": x[:, 0], "est_y": x[:, 1], "est_vx": x[:, 2],
            "est_vy": x[:, 3], "cov": M.reshape(-1), "cov_trace": np.trace(M, axis1=1, axis2=2),
            "z_x": k.z[:, 0], "z_y": k.z[:, 1], "r": k.rho, "error": k.team.error,
            "degree": k.degree, "saturated": k.saturated,
        }
        for name, v in cols.items():
            getattr(m, name).extend(v.tolist())
        w = self.w.write_message
        w("/uavs/state", m, log_time=t_ns, publish_time=t_ns)
        lk = Links(t=k.t)
        lk.i.extend(k.link_i.tolist())
        lk.j.extend(k.link_j.tolist())
        lk.distance.extend(k.link_dist.tolist())
        lk.initial.extend(k.link_initial.tolist())
        w("/uavs/links", lk, log_time=t_ns, publish_time=t_ns)
        tg, wa = k.target.tolist(), k.target_accel.tolist()
        w("/target/state", TargetState(t=k.t, x=tg[0], y=tg[1], vx=tg[2], vy=tg[3], ax=wa[0], ay=wa[1]),
          log_time=t_ns, publish_time=t_ns)
        tm = k.team
        w("/team/metrics", TeamMetrics(
            t=k.t, mean_error=tm.mean_error, min_pair_distance=tm.min_pair_distance, min_pair_i=tm.min_pair[0],
            min_pair_j=tm.min_pair[1], max_initial_link_distance=tm.max_initial_link_distance, lambda2=tm.lambda2,
            n_links=tm.n_links, centre_target_distance=tm.centre_target_distance,
            saturated_count=int(np.count_nonzero(k.saturated))), log_time=t_ns, publish_time=t_ns)

    def _write_tf(self, st: Tick, t_ns: int) -> None:
        msg = self._tf
        qz, qw = np.sin(st.heading / 2), np.cos(st.heading / 2)
        vt = st.target[2:]
        th_t = math.atan2(vt[1], vt[0])
        rows = np.column_stack([np.append(st.q[:, 0], st.target[0]), np.append(st.q[:, 1], st.target[1]),
                                np.append(qz, math.sin(th_t / 2)), np.append(qw, math.cos(th_t / 2))])
        sec, ns = divmod(t_ns, 1_000_000_000)
        for tf, (x, y, z, w) in zip(msg.transforms, rows.tolist()):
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
        self._trail_colours = [c for c in self.colours for _ in (0, 1)]

    def _write_scene(self, st: Tick, t_ns: int) -> None:
        sec, ns = divmod(t_ns, 1_000_000_000)
        z = self.z_uav
        i, j, initial = st.link_i, st.link_j, st.link_initial
        ents = [self._uavs, self._target, self._links, self._est]
        for e in ents:
            e.timestamp.seconds, e.timestamp.nanos = sec, ns
        qz, qw = np.sin(st.heading / 2), np.cos(st.heading / 2)
        for arrow, (x, y, sz, cw) in zip(self._uavs.arrows, np.column_stack([st.q, qz, qw]).tolist()):
            p, o = arrow.pose.position, arrow.pose.orientation
            p.x, p.y, o.z, o.w = x, y, sz, cw
        tg = st.target
        th = math.atan2(tg[3], tg[2])
        cube = self._target.cubes[0].pose
        cube.position.x, cube.position.y = float(tg[0]), float(tg[1])
        cube.orientation.z, cube.orientation.w = math.sin(th / 2), math.cos(th / 2)
        q = st.q
        for line, sel in zip(self._links.lines, (initial, ~initial)):
            a, b = i[sel], j[sel]
            pts = np.empty((2 * a.size, 2))
            pts[0::2], pts[1::2] = q[a], q[b]
            del line.points[:]
            for x, y in pts.tolist():
                line.points.add(x=x, y=y, z=z)
        ax, ay, ang = cov_ellipses(st.M[:, :2, :2], 2.0)
        rows = np.column_stack([st.x_hat[:, :2], 2 * ax, 2 * ay, np.sin(ang / 2), np.cos(ang / 2)]).tolist()
        sp = self._est.spheres
        for k, (x, y, sx, sy, oz, ow) in enumerate(rows):
            dot, ell = sp[2 * k], sp[2 * k + 1]
            dot.pose.position.x, dot.pose.position.y = x, y
            ell.pose.position.x, ell.pose.position.y = x, y
            ell.pose.orientation.z, ell.pose.orientation.w = oz, ow
            ell.size.x, ell.size.y = sx, sy
        upd = SceneUpdate(entities=ents)
        if self._prev is not None:  # one trail segment per scene update, expiring after TRAIL_S
            p0 = self._prev
            ends = np.stack([p0.q, q], axis=1).reshape(-1, 2).tolist()  # (2N, 2): start, end per UAV
            trail = upd.entities.add(frame_id="world", id=f"trail/{self.ticks}")
            trail.timestamp.seconds, trail.timestamp.nanos = sec, ns
            trail.lifetime.seconds = int(TRAIL_S)
            lu = trail.lines.add(type=LinePrimitive.LINE_LIST, thickness=1.5, scale_invariant=True,
                                 colors=self._trail_colours)
            for x, y in ends:
                lu.points.add(x=x, y=y, z=z)
            lt = trail.lines.add(type=LinePrimitive.LINE_LIST, thickness=2.0, scale_invariant=True,
                                 color=_colour(TARGET_RGBA))
            lt.points.add(x=float(p0.target[0]), y=float(p0.target[1]), z=0.5)
            lt.points.add(x=float(tg[0]), y=float(tg[1]), z=0.5)
        self.w.write_message("/scene", upd, log_time=t_ns, publish_time=t_ns)
