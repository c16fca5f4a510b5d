"""Drawing a run: offscreen MuJoCo frames for the video, and the overlays the live viewer shares.

The composed model is rendered through ``mujoco.Renderer`` (``MUJOCO_GL=egl``:
Mesa's llvmpipe on a CPU, the NVIDIA driver on a GPU). UAV and target poses
come from the ticks (interpolated between sensor ticks to the video's frame
times) and are written into a render-only ``MjData``; the simulation's own
state is never touched. :class:`Overlays` adds to the scene each frame (the
same drawing goes into the live viewer's scene, :mod:`mjtrack.viewer`):

* communication links: initial links (G_0) thick white, later ones thin grey
  (achromatic, so never a UAV's colour); with network faults, a link that lost
  a packet this tick dashed orange, and a failed UAV crossed out in grey;
* trails of every UAV (its colour) and the target's true path (red);
* each UAV's estimate of the target (a small sphere in its colour) and its
  2-sigma ellipse (a flat translucent disc in its colour);
* each UAV's number beside its airframe; the target ringed in red, with a
  line up to the team's altitude and its name;
* a scale bar in the team's plane (its altitude), labelled in metres.

The video adds two text boxes in a column on the left (time, mean error,
lambda_2 and links; a legend whose swatches are drawn as the scene draws
them); the camera keeps the team and the target in the rest of the image
(:class:`CameraRig`), so the boxes never cover them. Markers are scaled with
the view so a 3 m airframe stays visible on a kilometre-wide scene. Cameras:
``overview`` (oblique, fitted to the team and target), ``group`` (chase view
behind the team's mean heading) and ``topdown`` keep every UAV and the
target in frame; ``target`` looks straight down on the target and every
UAV's estimate of it with its 2-sigma ellipse, through a narrow lens from
high above (so the team's plane, which it may show only in part, is drawn at
nearly the ground's scale). All follow smoothly.

The process pipeline that runs this beside the simulation and encodes
the frames is :mod:`.video`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import mujoco
import numpy as np

from ..sim.fields import Tick
from ..sim.plants.scene import TARGET_PREFIX, UAV_MARKERS, UAV_PREFIX, G, build_scene, resolve_index
from ..sim.records import RunHeader
from ..style import (
    ESTIMATE_ALPHA,
    FAILED_UAV_RGBA,
    INITIAL_LINK_RGBA,
    LOST_LINK_RGBA,
    OTHER_LINK_RGBA,
    PANEL_RGBA,
    SAFETY_UNRESOLVED_RGBA,
    TARGET_RGBA,
    uav_colours,
)
from .ellipse import cov_ellipses
from .video import VideoOptions

__all__ = [
    "FrameRenderer",
    "FrameState",
    "frame_states",
    "View",
    "CameraRig",
    "Overlays",
    "Layout",
    "render_model",
    "drawing",
    "legend_entries",
    "status_lines",
    "uavs_text",
    "panel_image",
]

MARKER_PX = 16.0  # on-screen length of a UAV marker, pixels (a large team's are shorter: team_marker_px)
MIN_MARKER_PX = 4.0  # ... but at least this long
_TRAIL_POINTS = 40  # trail knots kept per UAV (each is one line geom to draw)
_RING_SEGMENTS = 24  # segments of the target's ring
_HALO_SEGMENTS = 12  # segments of the ring around a UAV whose safety layer gave up
_DASH_PX = 7.0  # on-screen length of a dash of a lost link, pixels
_LABEL_CHAR_PX = 12.0  # width of a character of MuJoCo's label font, about, px
_SCALE_LABEL_PX = 45.0  # the scale bar's label and its offset above the bar, px
SCALE_BAR_AT = 0.94  # the scale bar's row, as a fraction of the frame's height
#: The camera frames at least twice this across, m (a chase view comes closer).
_MIN_HALF_EXTENT_M = {"overview": 150.0, "topdown": 150.0, "group": 80.0, "target": 15.0}
LABELS_MIN_WIDTH = 320  # frames narrower than this, px, get no text labels in the scene
#: Teams larger than this get no UAV numbers in the scene: at 1024 UAVs they were a solid block of text
#: over the team, its links and the target.
NUMBERS_MAX_N = 64

_ZERO3, _EYE9 = np.zeros(3), np.eye(3).ravel()  # placeholders mjv_connector overwrites


@dataclass(frozen=True)
class FrameState:
    """What one video frame shows (positions interpolated to its time t)."""

    t: float
    q: np.ndarray  # (N, 2) m
    heading: np.ndarray  # (N,) rad
    target: np.ndarray  # (4,)
    tick: Tick  # the latest tick at or before t: estimates, links, metrics
    # (value, time s) of the latest lambda_2 sample at or before that tick (large teams sample it every
    # few ticks: the status shows it held, with its time, not "n/a" between samples)
    lambda2: tuple[float, float] = (math.nan, math.nan)


def render_model(h: RunHeader) -> mujoco.MjModel:
    """The run's composed model for drawing: from its description, or composed
    again from its scenario (a kinematic run has no MuJoCo model of its own),
    with the markers in today's UAV colours (a log may hold older ones) and
    clip planes for close framing."""
    m = mujoco.MjModel.from_xml_string(h.model_xml) if h.model_xml else build_scene(h.scenario()).model
    colours = uav_colours(h.n)
    for i in range(h.n):
        for g in UAV_MARKERS:
            m.geom_rgba[m.geom(UAV_PREFIX.format(i=i) + g).id] = colours[i]
    # Clip planes at 5 m and 50 km (the model's are relative to its extent, and a
    # camera framing the team closely would clip the ground at 0.5 extent).
    m.vis.map.znear, m.vis.map.zfar = 5.0 / m.stat.extent, 50_000.0 / m.stat.extent
    return m


# -- camera geometry ---------------------------------------------------------------
@dataclass
class View:
    """A free camera (MuJoCo's ``mjCAMERA_FREE``) and the image it makes.

    lookat: (3,) point looked at, m; distance: from the eye to it, m;
    elevation, azimuth: degrees, as ``MjvCamera``; fovy: vertical field of
    view, degrees; width, height: image size, px.
    """

    lookat: np.ndarray
    distance: float
    elevation: float
    azimuth: float
    fovy: float
    width: int
    height: int

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(forward, up, right) unit vectors, (3,) each, as MuJoCo's free camera has them."""
        ca, sa = math.cos(math.radians(self.azimuth)), math.sin(math.radians(self.azimuth))
        ce, se = math.cos(math.radians(self.elevation)), math.sin(math.radians(self.elevation))
        fwd = np.array([ce * ca, ce * sa, se])
        up = np.array([-se * ca, -se * sa, ce])
        return fwd, up, np.cross(fwd, up)

    def eye(self) -> np.ndarray:
        return np.asarray(self.lookat, float) - self.distance * self.axes()[0]

    def _tan(self) -> float:
        return math.tan(math.radians(self.fovy) / 2)

    def px_per_m(self) -> float:
        """Pixels per metre at the look-at point's depth."""
        return self.height / (2 * self.distance * self._tan())

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """World points (P, 3), m -> pixels (col, row) (P, 2); NaN behind the camera."""
        fwd, up, right = self.axes()
        rel = np.atleast_2d(np.asarray(xyz, float)) - self.eye()
        z = rel @ fwd
        z = np.where(z > 1e-6, z, np.nan)
        t = self._tan()
        x = (rel @ right) / z / (t * self.width / self.height)
        y = (rel @ up) / z / t
        return np.stack([(1 + x) / 2 * self.width, (1 - y) / 2 * self.height], axis=1)

    def ground_point(self, u: float, v: float, z: float = 0.0) -> np.ndarray | None:
        """Where the ray through pixel (u, v) meets the plane at height z, (3,) m (None if it does not)."""
        fwd, up, right = self.axes()
        t = self._tan()
        x, y = (2 * u / self.width - 1) * t * self.width / self.height, (1 - 2 * v / self.height) * t
        d = fwd + x * right + y * up
        eye = self.eye()
        if abs(d[2]) < 1e-9 or (z - eye[2]) / d[2] <= 0:
            return None
        return eye + (z - eye[2]) / d[2] * d

    def apply(self, cam: Any) -> None:
        """Set an ``MjvCamera`` to this view (a free camera)."""
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self.lookat
        cam.distance, cam.elevation, cam.azimuth = self.distance, self.elevation, self.azimuth

    @classmethod
    def of(cls, cam: Any, fovy: float, width: int, height: int) -> View:
        """The view of a free ``MjvCamera`` (e.g. the live viewer's)."""
        return cls(
            np.array(cam.lookat, float),
            float(cam.distance),
            float(cam.elevation),
            float(cam.azimuth),
            fovy,
            width,
            height,
        )


class CameraRig:
    """Aims a camera so the team (and the target) stay inside ``rect`` of the image.

    Args:
        mode: ``overview`` (oblique from the south, team and target),
            ``group`` (chase view behind the team's mean heading) or
            ``topdown`` (north up), each keeping the team and the target in
            view; or ``target`` (north up, down on the target and the team's
            estimates of it, their 2-sigma ellipses whole).
        fps: frames per second (the smoothing is about 1 s).
        fovy: vertical field of view, deg; width, height: image size, px.
        altitude: the team's altitude, m.
        rect: (u0, v0, u1, v1) pixels the points must stay in.

    Each frame the camera that fits the points into ``rect`` is found by a few
    fixed-point steps (shift the look-at point to centre their bounding box,
    scale the distance to fit it) and followed with first-order smoothing;
    when the smoothed camera would let a point out of ``rect``, it jumps to
    the fitted one.
    """

    ELEVATION: ClassVar[dict[str, float]] = {"overview": -55.0, "group": -30.0, "topdown": -89.9, "target": -89.9}
    #: Vertical fields of view, deg, of the cameras that have their own (the others: the model's, 45).
    #: ``target`` frames tens of metres of ground from over the team's plane: from at least
    #: TARGET_HEIGHTS altitudes up, through a lens this narrow, the plane is drawn within 25 % of the
    #: ground's scale (from just above it, the links crossed the frame as bars).
    FOVY: ClassVar[dict[str, float]] = {"target": 4.0}
    TARGET_HEIGHTS = 5.0
    #: ``target`` frames at most this far round the target, m (600 m across: a view of the target still).
    TARGET_MAX_HALF_EXTENT_M = 300.0

    @classmethod
    def fovy_of(cls, mode: str, default: float) -> float:
        """The vertical field of view camera ``mode`` is drawn with, deg (``default``: the model's)."""
        return cls.FOVY.get(mode, default)

    def __init__(self, mode: str, fps: float, fovy: float, width: int, height: int, altitude: float, rect):
        self.mode, self.fps, self.fovy, self.w, self.h, self.alt = mode, fps, fovy, width, height, altitude
        self.rect = np.asarray(rect, float)
        self.state: np.ndarray | None = None  # (x, y, distance, azimuth)

    def points(self, f: FrameState) -> np.ndarray:
        """(P, 3) the points to keep in view: UAVs at altitude and the target on
        the ground; for ``target``, the target and the corners of the box round
        each live UAV's estimate's 2-sigma ellipse (+-2 sqrt(M_xx), +-2
        sqrt(M_yy): the ellipse's own bounding box), on the ground, for the
        boxes within TARGET_MAX_HALF_EXTENT_M of the target (a failed UAV's
        stale, growing estimate, or a diverged one km away, would take the
        camera out to a view of nothing: those are left out of frame)."""
        target = np.array([[f.target[0], f.target[1], 0.0]])
        if self.mode == "target":
            tk = f.tick
            xy, M = tk.x_hat[:, :2], tk.M[:, :2, :2]
            half = 2.0 * np.sqrt(np.abs(np.stack([M[:, 0, 0], M[:, 1, 1]], axis=1)))
            reach = np.abs(xy - f.target[:2]) + half  # (N, 2) how far each box reaches from the target, m
            ok = np.isfinite(reach).all(axis=1) & (reach <= self.TARGET_MAX_HALF_EXTENT_M).all(axis=1)
            if tk.has("alive"):
                ok &= tk.alive
            corners = np.vstack([xy[ok] - half[ok], xy[ok] + half[ok]])
            return np.vstack([target, np.column_stack([corners, np.zeros(len(corners))])])
        uavs = np.column_stack([f.q, np.full(len(f.q), self.alt)])
        return np.vstack([uavs, target])

    def _view(self, s: np.ndarray) -> View:
        z = self.alt if self.mode == "group" else 0.0
        return View(
            np.array([s[0], s[1], z]), float(s[2]), self.ELEVATION[self.mode], float(s[3]), self.fovy, self.w, self.h
        )

    def _azimuth(self, f: FrameState) -> float:
        if self.mode != "group":
            return 90.0  # looking north
        v = np.mean(np.column_stack([np.cos(f.heading), np.sin(f.heading)]), axis=0)
        return math.degrees(math.atan2(v[1], v[0])) if np.hypot(*v) > 1e-6 else 90.0

    def fit(self, pts: np.ndarray, azimuth: float, start: np.ndarray | None = None) -> np.ndarray:
        """The camera state (x, y, distance, azimuth) that fits ``pts`` into the rectangle."""
        u0, v0, u1, v1 = self.rect
        rw, rh = max(u1 - u0, 8.0), max(v1 - v0, 8.0)
        lo, hi = pts[:, :2].min(axis=0), pts[:, :2].max(axis=0)
        least = _MIN_HALF_EXTENT_M[self.mode]
        half = max(float(np.max(hi - lo)) / 2, least)
        tan = math.tan(math.radians(self.fovy) / 2)
        d_min = least / tan * self.h / min(rw, rh)  # at least 2 * least across the rectangle
        if self.mode == "target":  # (high above the team's plane: see FOVY)
            d_min = max(d_min, self.TARGET_HEIGHTS * self.alt)
        if start is None:
            s = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, half / tan * self.h / rh + 100.0, azimuth])
        else:
            s = np.array([start[0], start[1], start[2], azimuth])
        for _ in range(8):
            v = self._view(s)
            uv = v.project(pts)
            if not np.isfinite(uv).all():  # a point behind the camera: back off
                s[2] *= 2
                continue
            a, b = uv.min(axis=0), uv.max(axis=0)
            scale = max((b[0] - a[0]) / rw, (b[1] - a[1]) / rh, 1e-3)
            fwd, up, right = v.axes()
            ppm = v.px_per_m()
            du, dv = (a[0] + b[0]) / 2 - (u0 + u1) / 2, (v0 + v1) / 2 - (a[1] + b[1]) / 2
            fwd_h = fwd[:2] / max(np.linalg.norm(fwd[:2]), 1e-9)
            if np.linalg.norm(fwd[:2]) < 1e-6:  # straight down: image up is the camera's up
                fwd_h = up[:2] / np.linalg.norm(up[:2])
            sin_el = max(math.sin(math.radians(-v.elevation)), 0.2)  # image up, on the ground: fwd_h sin|el|
            s[:2] += right[:2] * du / ppm + fwd_h * (dv / ppm) / sin_el
            s[2] = max(s[2] * scale, d_min)
            if abs(scale - 1) < 0.01 and abs(du) < 1 and abs(dv) < 1:
                break
        return s

    def inside(self, s: np.ndarray, pts: np.ndarray) -> bool:
        uv = self._view(s).project(pts)
        u0, v0, u1, v1 = self.rect
        return bool(
            np.isfinite(uv).all()
            and (uv[:, 0] >= u0).all()
            and (uv[:, 0] <= u1).all()
            and (uv[:, 1] >= v0).all()
            and (uv[:, 1] <= v1).all()
        )

    def aim(self, f: FrameState) -> View:
        """The view for frame ``f`` (advances the smoothing)."""
        pts = self.points(f)
        target = self.fit(pts, self._azimuth(f), self.state)
        if self.state is None:
            self.state = target
        else:  # first-order smoothing (about 1 s) so zoom and pan do not jitter
            k = min(1.0, 1.5 / self.fps)
            d = target - self.state
            d[3] = (d[3] + 180.0) % 360.0 - 180.0
            smooth = self.state + k * d
            self.state = smooth if self.inside(smooth, pts) else target
        return self._view(self.state)


# -- overlays ------------------------------------------------------------------------
def _nice(x: float) -> float:
    """The largest of 1, 2, 5 x 10^k at most x (a scale bar's length)."""
    if x <= 0 or not math.isfinite(x):
        return 0.0
    e = 10 ** math.floor(math.log10(x))
    return max(m * e for m in (1, 2, 5) if m * e <= x)


class Overlays:
    """The drawing added to a MuJoCo scene each frame (video and live viewer).

    Keeps the trails (:meth:`remember` every frame) and draws, with
    :meth:`draw`, links, trails, estimates and ellipses, UAV numbers, the
    target's ring and the scale bar into an ``MjvScene`` whose geoms the
    renderer (or the viewer) has already filled.
    """

    def __init__(self, header: RunHeader, trail_s: float = 20.0, close: bool = False):
        """``close``: the drawing of the ``target`` camera, tens of metres of
        ground: its scale bar measures on the ground, and the estimates' dots and
        the target's ring are sized in pixels alone (their floors in metres, made
        to show at a kilometre's scale, hid the ellipses)."""
        self.h, self.trail_s, self.close = header, trail_s, close
        self.scale_z = 0.0 if close else header.altitude_m
        self.colours = uav_colours(header.n)
        self._trail: list[np.ndarray] = []
        self._trail_t: list[float] = []
        self._path: list[np.ndarray] = []

    def reset(self) -> None:
        self._trail, self._trail_t, self._path = [], [], []

    def remember(self, f: FrameState) -> None:
        step = self.trail_s / _TRAIL_POINTS
        if self._trail_t and f.t < self._trail_t[-1] - 1e-9:  # time went back (a replay restarted)
            self.reset()
        if not self._trail_t or f.t - self._trail_t[-1] >= step - 1e-9:
            self._trail.append(f.q.copy())
            self._trail_t.append(f.t)
            self._path.append(f.target[:2].copy())
            if len(self._trail) > _TRAIL_POINTS:
                self._trail.pop(0)
                self._trail_t.pop(0)
            if len(self._path) > 2 * _TRAIL_POINTS:  # the target's path: keep every other knot
                self._path = self._path[::2]

    # -- primitives -----------------------------------------------------------
    @staticmethod
    def _free(scn: Any) -> Any:
        if scn.ngeom >= scn.maxgeom:
            return None
        g = scn.geoms[scn.ngeom]
        scn.ngeom += 1
        return g

    def _line(self, scn: Any, a: np.ndarray, b: np.ndarray, rgba: Any, width: float) -> None:
        g = self._free(scn)
        if g is None:
            return
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, _ZERO3, _ZERO3, _EYE9, np.asarray(rgba, np.float32))
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width, np.asarray(a, float), np.asarray(b, float))
        g.category = mujoco.mjtCatBit.mjCAT_DECOR

    def _dashed(self, scn: Any, a: np.ndarray, b: np.ndarray, rgba: Any, width: float, ppm: float) -> None:
        """A dashed line from a to b: dashes of about _DASH_PX on screen, 2 to 24 of them."""
        n = int(min(max(float(np.linalg.norm(b - a)) * ppm / (2 * _DASH_PX), 2.0), 24.0))
        knots = a + np.linspace(0.0, 1.0, 2 * n)[:, None] * (b - a)
        for k in range(0, 2 * n, 2):
            self._line(scn, knots[k], knots[k + 1], rgba, width)

    def _geom(self, scn: Any, gtype: Any, size: Any, pos: Any, mat: Any, rgba: Any, label: str = "") -> None:
        g = self._free(scn)
        if g is None:
            return
        mujoco.mjv_initGeom(
            g,
            gtype,
            np.asarray(size, float),
            np.asarray(pos, float),
            np.asarray(mat, float).ravel(),
            np.asarray(rgba, np.float32),
        )
        g.category = mujoco.mjtCatBit.mjCAT_DECOR
        if label:
            g.label = label

    def _label(self, scn: Any, pos: np.ndarray, text: str) -> None:
        self._geom(scn, mujoco.mjtGeom.mjGEOM_LABEL, [1.0, 1.0, 1.0], pos, np.eye(3), (1, 1, 1, 1), text)

    # -- the drawing ---------------------------------------------------------------
    def draw(
        self,
        scn: Any,
        f: FrameState,
        view: View,
        marker_scale: float = 1.0,
        scale_bar: bool = True,
        labels: bool = True,
    ) -> None:
        """Add the overlays of frame ``f`` seen through ``view`` to ``scn``
        (``labels``: the UAV numbers and the target's name)."""
        z = self.h.altitude_m
        tk = f.tick
        ppm = view.px_per_m()
        # A large team's lines are thinner, as its markers are shorter (team_marker_px): 3 px links
        # 9 px apart (1024 UAVs at 640x480) drew a white slab. At least 1 px.
        mpx = team_marker_px(self.h.n, view.width, view.height)

        def px(width: float) -> float:
            return max(1.0, width * mpx / MARKER_PX)

        # Links at UAV altitude; with faults, a link that lost a packet this tick (either way) is
        # dashed orange, and a failed UAV gets a grey cross over its airframe.
        delivered = tk.link_delivered if tk.has("link_delivered") else None  # (L,) directions through, 0-2
        lost = delivered < 2 if delivered is not None else np.zeros(tk.link_i.size, bool)
        for a, b, ini, gone in zip(tk.link_i, tk.link_j, tk.link_initial, lost):
            pa, pb = np.array([*f.q[a], z]), np.array([*f.q[b], z])
            if gone:
                self._dashed(scn, pa, pb, LOST_LINK_RGBA, px(3.0 if ini else 2.0), ppm)
            elif ini:
                self._line(scn, pa, pb, INITIAL_LINK_RGBA, px(3.0))
            else:
                self._line(scn, pa, pb, OTHER_LINK_RGBA, px(1.5))
        alive = tk.alive if tk.has("alive") else None
        if alive is not None and not alive.all():
            arm = 1.2 * mpx / ppm
            for i in (~alive).nonzero()[0]:
                centre = np.array([*f.q[i], z + 1.0])
                for d in (np.array([arm, arm, 0.0]), np.array([arm, -arm, 0.0])):
                    self._line(scn, centre - d, centre + d, FAILED_UAV_RGBA, px(4.0))
        # A yellow ring round a UAV whose safety layer found no command that keeps every barrier.
        stuck = tk.safety_unresolved if tk.has("safety_unresolved") else None
        if stuck is not None and stuck.any():
            halo = 1.0 * mpx / ppm
            phi = np.linspace(0.0, 2.0 * np.pi, _HALO_SEGMENTS + 1)
            for i in stuck.nonzero()[0]:
                ring = np.column_stack(
                    [f.q[i, 0] + halo * np.cos(phi), f.q[i, 1] + halo * np.sin(phi), np.full(phi.size, z + 1.0)]
                )
                for k in range(_HALO_SEGMENTS):
                    self._line(scn, ring[k], ring[k + 1], SAFETY_UNRESOLVED_RGBA, px(2.5))
        # Estimates and 2-sigma ellipses on the ground.
        ax, ay, ang = cov_ellipses(tk.M[:, :2, :2], 2.0)
        r_dot = 3.0 / ppm if self.close else 2.5 * marker_scale
        for i in range(self.h.n):
            x, y = tk.x_hat[i, :2]
            c, s = math.cos(ang[i]), math.sin(ang[i])
            rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
            col = self.colours[i, :3]
            self._geom(
                scn, mujoco.mjtGeom.mjGEOM_ELLIPSOID, [max(ax[i], 0.5), max(ay[i], 0.5), 0.2], [x, y, 1.0], rot,
                (*col, ESTIMATE_ALPHA + 0.1),
            )  # fmt: skip
            self._geom(scn, mujoco.mjtGeom.mjGEOM_SPHERE, [r_dot] * 3, [x, y, 2.0], np.eye(3), (*col, 1.0))
        # The target: a ring on the ground, a line up to the team's altitude, its name.
        tx, ty = f.target[:2]
        # (close: at least round the vehicle, 4.5 m long; otherwise at least 12 m, seen from a kilometre)
        ring_r = max(1.1 * MARKER_PX / ppm, 3.0 if self.close else 12.0)
        phi = np.linspace(0, 2 * np.pi, _RING_SEGMENTS + 1)
        ring = np.column_stack([tx + ring_r * np.cos(phi), ty + ring_r * np.sin(phi), np.full(phi.size, 1.5)])
        for k in range(_RING_SEGMENTS):
            self._line(scn, ring[k], ring[k + 1], TARGET_RGBA, 3.0)
        self._line(scn, np.array([tx, ty, 0.5]), np.array([tx, ty, z]), TARGET_RGBA, 1.5)
        _, up, right = view.axes()
        if labels:
            off = (right * 1.2 + up * 0.6) * (MARKER_PX / ppm)
            ground = np.array([tx, ty, 1.5])
            side = 1.0  # the name on the side of the ring that faces the middle of the image
            if view.project(ground[None])[0, 0] > 0.6 * view.width:
                side = -1.0 - _LABEL_CHAR_PX * 6 / (ring_r * ppm)
            self._label(scn, ground + right * ring_r * 1.1 * side, "target")
            for i in range(self.h.n if self.h.n <= NUMBERS_MAX_N else 0):  # UAV numbers beside the airframes
                self._label(scn, np.array([*f.q[i], z]) + off, str(i))
        if scale_bar:
            self._scale_bar(scn, view)
        # Trails (plus the segment to the current position) and the target's path, drawn last: a scene
        # with no room for every segment (4096 UAVs' 40 knots and their links fill the renderer's 200 000
        # geoms) keeps every other knot, or fewer, instead of dropping the target and the scale bar.
        if self._trail:
            path = np.vstack(self._path + [f.target[None, :2]])
            for k in range(path.shape[0] - 1):
                self._line(scn, np.array([*path[k], 0.5]), np.array([*path[k + 1], 0.5]), TARGET_RGBA, 2.0)
            tr = np.stack(self._trail + [f.q], axis=0)  # (K, N, 2)
            room = max(scn.maxgeom - scn.ngeom, 0)
            step = max(1, math.ceil((tr.shape[0] - 1) * tr.shape[1] / max(room, 1)))
            tr = tr[::-step][::-1]  # (every step-th back from the newest: the trail still reaches the UAV)
            for i in range(tr.shape[1]):
                rgba = (*self.colours[i, :3], 0.8)
                for k in range(tr.shape[0] - 1):
                    self._line(scn, np.array([*tr[k, i], z]), np.array([*tr[k + 1, i], z]), rgba, px(1.5))

    def _scale_bar(self, scn: Any, view: View) -> None:
        """A bar near the image's bottom right, 1, 2 or 5 x 10^k m long, labelled, in the plane
        at ``scale_z``: by default the team's (its altitude: on the ground, 100 m further from a
        top-down camera, it read the distances between UAVs 17-21 % short)."""
        pad = 0.04 * view.width
        end = view.ground_point(view.width - pad, SCALE_BAR_AT * view.height, self.scale_z)
        if end is None:
            return
        _, _, right = view.axes()
        rh = np.array([right[0], right[1], 0.0])
        if np.linalg.norm(rh) < 1e-6:
            return
        rh /= np.linalg.norm(rh)
        uv = view.project(np.vstack([end, end - rh]))
        ppm = float(np.linalg.norm(uv[0] - uv[1]))
        if not math.isfinite(ppm) or ppm <= 0:
            return
        length = _nice(0.2 * view.width / ppm)
        if length <= 0:
            return
        label = f"{length / 1000:g} km" if length >= 1000 else f"{length:g} m"
        room = _LABEL_CHAR_PX * len(label) - length * ppm  # the label starts at the bar's left end
        if room > 0:
            end = end - rh * room / ppm
        start = end - rh * length
        e, s = end + [0, 0, 0.8], start + [0, 0, 0.8]
        tick = np.array([0.0, 0.0, 0.0])
        fwd_h = np.array([-rh[1], rh[0], 0.0]) * (6.0 / ppm)  # tick marks: 6 px across the bar
        self._line(scn, s, e, (0.05, 0.05, 0.05, 1.0), 7.0)
        self._line(scn, s + [0, 0, 0.2], e + [0, 0, 0.2], (1, 1, 1, 1), 3.0)
        for p in (s, e):
            self._line(scn, p - fwd_h + tick, p + fwd_h + tick + [0, 0, 0.2], (1, 1, 1, 1), 3.0)
        self._label(scn, s + fwd_h * 2.5 + [0, 0, 1.0], label)


# -- text boxes ----------------------------------------------------------------------
def lambda2_text(tk: Tick, held: tuple[float, float] = (math.nan, math.nan)) -> str:
    """lambda_2 of the tick, or the latest sample (``held``: value, time) with its time
    where the tick has none (sampled every few ticks), or "n/a"."""
    if not math.isnan(tk.lambda2):
        return f"{tk.lambda2:.3f}"
    return "n/a" if math.isnan(held[0]) else f"{held[0]:.3f} (at {held[1]:.1f} s)"


def latest_lambda2(held: tuple[float, float], tk: Tick) -> tuple[float, float]:
    """The latest lambda_2 sample (value, time s) once tick ``tk`` is seen: its own
    if it has one, else ``held`` (large teams sample it every few ticks)."""
    return held if math.isnan(tk.lambda2) else (float(tk.lambda2), float(tk.t))


def error_text(metres: float, digits: int = 2) -> str:
    """An estimation error for the status: fixed-point, or to 3 significant
    digits from 10 km, 1.00e+04 (a diverged filter's 1e168 m ran off the frame as digits)."""
    return f"{metres:.{digits}f}" if abs(metres) < 1e4 or not math.isfinite(metres) else f"{metres:.2e}"


def status_lines(t: float, tk: Tick, n: int, held: tuple[float, float] = (math.nan, math.nan)) -> list[str]:
    """The status box: time, mean estimation error, lambda_2 (or its latest
    sample, ``held``), links and UAVs (alive of all, once one has failed)."""
    lam = lambda2_text(tk, held)
    return [
        f"t = {t:6.1f} s",
        f"mean error {error_text(tk.mean_error):>6} m",
        f"lambda_2 {lam}",
        f"links {tk.n_links}   {uavs_text(tk, n)}",
    ]


def uavs_text(tk: Tick, n: int) -> str:
    """ "UAVs n", and how many are alive once one has failed (the video's and the viewer's status)."""
    live = int(tk.alive.sum()) if tk.has("alive") else n
    return f"UAVs {n}" + ("" if live == n else f" ({live} alive)")


def legend_entries(n: int, faults: bool = False, safety: bool = False) -> list[tuple[str, str, Any]]:
    """(text, swatch kind, colours) of the legend, each swatch drawn as the scene draws it (at a
    small team's widths: a large team's lines are thinner, see :func:`team_marker_px`);
    ``faults``: a run with network or UAV faults (lost links, failed UAVs); ``safety``: a run
    with a safety layer (the ring round a UAV for which it found no command keeping every barrier)."""
    cols = uav_colours(n)[: min(n, 5)]
    out = [
        ("initial link (G_0)", "line3", [INITIAL_LINK_RGBA]),
        ("later link", "line1", [OTHER_LINK_RGBA]),
        ("target: ring, true path", "ring", [TARGET_RGBA]),
        ("UAV, its number and trail" if n <= NUMBERS_MAX_N else "UAV and its trail", "dots", list(cols)),
        ("its estimate, 2-sigma", "ellipses", list(cols)),
    ]
    if faults:
        out += [("link lost this tick", "dashed", [LOST_LINK_RGBA]), ("failed UAV", "cross", [FAILED_UAV_RGBA])]
    if safety:
        out.append(("no command keeps r and R", "ring", [SAFETY_UNRESOLVED_RGBA]))
    return out


def panel_image(lines: list[tuple[str, str | None, Any]], font: Any) -> np.ndarray:
    """RGBA patch (h, w, 4): white text on a translucent dark box; an entry
    with a swatch kind (``line3``, ``line1``, ``dashed``, ``cross``, ``ring``, ``dots``, ``ellipses``)
    draws it in its colours before the text."""
    from PIL import Image, ImageDraw

    size = font.size
    sw = int(size * 2.2) if any(k for _, k, _ in lines) else 0
    width = max(int(font.getlength(text)) for text, _, _ in lines) + sw + 16
    row = int(size * 1.3)
    im = Image.new("RGBA", (width, row * len(lines) + 8), tuple(int(255 * c) for c in PANEL_RGBA))
    dr = ImageDraw.Draw(im)

    def c255(rgba: Any, alpha: float = 1.0) -> tuple[int, int, int, int]:
        r, g, b = (int(255 * x) for x in rgba[:3])
        return (r, g, b, int(255 * alpha))

    for k, (text, kind, cols) in enumerate(lines):
        y = 4 + k * row
        cy = y + row // 2
        x0, x1 = 6, 6 + sw - 6
        if kind == "line3":
            dr.line([x0, cy, x1, cy], fill=c255(cols[0]), width=4)
        elif kind == "line1":
            dr.line([x0, cy, x1, cy], fill=c255(cols[0]), width=2)
        elif kind == "dashed":
            for xa in range(x0, x1, 8):
                dr.line([xa, cy, min(xa + 4, x1), cy], fill=c255(cols[0]), width=3)
        elif kind == "cross":
            arm, mid = size // 3, (x0 + x1) // 2
            dr.line([mid - arm, cy - arm, mid + arm, cy + arm], fill=c255(cols[0]), width=3)
            dr.line([mid - arm, cy + arm, mid + arm, cy - arm], fill=c255(cols[0]), width=3)
        elif kind == "ring":
            dr.line([x0, cy + 3, x1 - 8, cy + 3], fill=c255(cols[0]), width=2)
            dr.ellipse([x1 - 10, cy - 5, x1, cy + 5], outline=c255(cols[0]), width=2)
        elif kind in ("dots", "ellipses"):
            step = (x1 - x0) / max(len(cols), 1)
            for j, c in enumerate(cols):
                cx = x0 + step * (j + 0.5)
                r = max(2.0, min(step / 2 - 0.5, size / 4))
                if kind == "dots":
                    dr.ellipse([cx - r, cy - r, cx + r, cy + r], fill=c255(c))
                else:
                    dr.ellipse([cx - r * 1.3, cy - r, cx + r * 1.3, cy + r], fill=c255(c, 0.45))
                    dr.ellipse([cx - 1.5, cy - 1.5, cx + 1.5, cy + 1.5], fill=c255(c))
        dr.text((6 + sw, y + 1), text, fill=(255, 255, 255, 255), font=font)
    return np.asarray(im)


@dataclass(frozen=True)
class Layout:
    """Where the text boxes go in a W x H frame and where the scene must stay.

    column: the text boxes' column on the left, px wide (0: one status line
    on top, for frames under 400 px wide); rect: (u0, v0, u1, v1) the part of
    the image the team and target are kept in; font: px.
    """

    width: int
    height: int
    font: int
    column: int
    rect: tuple[float, float, float, float]

    @classmethod
    def of(cls, width: int, height: int, column: int | None = None) -> Layout:
        font = max(11, height // 32)
        margin = max(MARKER_PX, 0.03 * width)  # a marker and its number stay in
        right, top = margin + 2 * _LABEL_CHAR_PX, margin + _LABEL_CHAR_PX  # the numbers are up and right
        # The scale bar's strip: the bar at 94 % of the height, its label above it.
        bottom = (1 - SCALE_BAR_AT) * height + (_SCALE_LABEL_PX if width >= LABELS_MIN_WIDTH else 10) + margin / 2
        if width >= 400:
            col = column if column is not None else int(font * 12.5)
            return cls(width, height, font, col, (col + 12 + margin, top, width - right, height - bottom))
        return cls(width, height, font, 0, (margin, font * 1.6 + margin, width - margin, height - bottom))


def team_marker_px(n: int, width: int, height: int) -> float:
    """On-screen length of the UAV markers of a team of ``n`` in a frame of
    ``width`` x ``height`` px: MARKER_PX, or shorter in a large team, so that
    neighbours' markers stay apart: 0.6 of the spacing the team has spread over
    0.8 of the frame's shorter side, at least MIN_MARKER_PX (at 640x480: 16 px up
    to 207 UAVs, 7.2 at 1024, 4 from 3300; 16 px markers made 1024 UAVs one slab)."""
    return float(min(MARKER_PX, max(MIN_MARKER_PX, 0.48 * min(width, height) / math.sqrt(max(n, 1)))))


def drawing(header: RunHeader, camera: str, trail_s: float = 20.0) -> tuple[Any, Any, Poser, Overlays]:
    """What the video and the live viewer draw a run with, for ``camera``: the
    drawing model (:func:`render_model`, its field of view the camera's:
    :meth:`CameraRig.fovy_of`) and its data at the keyframe, the :class:`Poser`
    and the :class:`Overlays` (the ``target`` camera's close drawing)."""
    m = render_model(header)
    m.vis.global_.fovy = CameraRig.fovy_of(camera, float(m.vis.global_.fovy))
    d = mujoco.MjData(m)
    if m.nkey:
        mujoco.mj_resetDataKeyframe(m, d, 0)
    close = camera == "target"
    return m, d, Poser(m, header, close=close), Overlays(header, trail_s, close=close)


class Poser:
    """Puts a run's state into its drawing model (``render_model``): UAV and
    target poses from a :class:`FrameState`, the markers scaled to stay
    MARKER_PX long on screen, the airframes banked (:class:`Banking`), then
    the kinematics. Shared by the video frames and the live viewer."""

    def __init__(self, m: mujoco.MjModel, header: RunHeader, close: bool = False):
        """``close``: for the ``target`` camera, whose view of tens of metres the
        target's marker (a 10 m disc, to show it at a kilometre's scale) would cover: it is hidden."""
        n = header.n
        self.model, self.idx = m, resolve_index(m, n)
        self.marker_ids = np.array([m.geom(UAV_PREFIX.format(i=i) + g).id for i in range(n) for g in UAV_MARKERS])
        self.target_marker = m.geom(TARGET_PREFIX + "marker").id
        if close:
            m.geom_rgba[self.target_marker, 3] = 0.0
        self.marker_size0 = m.geom_size[self.marker_ids].copy()
        self.target_size0 = m.geom_size[self.target_marker].copy()
        self.marker_len = float(2 * m.geom_size[self.marker_ids[0], 0])  # body marker length, m
        self.bank = Banking(m, self.idx, header)  # (bank-to-turn runs: the airframes bank)

    def __call__(self, d: mujoco.MjData, f: FrameState, px_per_m: float, marker_px: float = MARKER_PX) -> float:
        """Pose ``d`` at ``f`` for a view of ``px_per_m``, the UAV markers at least
        ``marker_px`` long on screen (:func:`team_marker_px`); returns their scale."""
        m, ix = self.model, self.idx
        d.qpos[ix.uav_qpos[:, 0]] = f.q[:, 0] - ix.uav_origin[:, 0]
        d.qpos[ix.uav_qpos[:, 1]] = f.q[:, 1] - ix.uav_origin[:, 1]
        d.qpos[ix.uav_qpos[:, 2]] = f.heading
        d.qpos[ix.target_qpos[0]] = f.target[0] - ix.target_origin[0]
        d.qpos[ix.target_qpos[1]] = f.target[1] - ix.target_origin[1]
        if f.target[2] or f.target[3]:
            d.qpos[ix.target_qpos[2]] = math.atan2(f.target[3], f.target[2])
        s = max(1.0, marker_px / (px_per_m * self.marker_len))
        m.geom_size[self.marker_ids] = self.marker_size0 * s
        s_target = max(1.0, MARKER_PX / (px_per_m * self.marker_len))  # (one target: never crowded, never smaller)
        m.geom_size[self.target_marker] = self.target_size0 * [s_target, 1.0, 1.0]
        self.bank(m, f.tick)
        mujoco.mj_kinematics(m, d)
        return s


class Banking:
    """Banks the airframes of a bank-to-turn run (MuJoCo plant) in the drawing.

    The roll is not a joint of the simulated model (see
    :mod:`mjtrack.sim.plants.mujoco_plant`), so each UAV's geoms are turned
    about its body x axis here, in the drawing model: by the bank angle of
    the coordinated turn, phi = atan(w V / g), from the tick's realised turn
    rate w and airspeed V (the mean bank over the tick). The inner wing goes
    down: a left (counter-clockwise, w > 0) turn rolls the body by -phi about x.
    """

    def __init__(self, m: mujoco.MjModel, idx, header: RunHeader):
        mj = header.scenario().mujoco
        self.on = header.plant == "mujoco" and mj.airframe == "bank_to_turn"
        if not self.on:
            return
        self.limit = mj.bank_limit_rad
        body = np.asarray(idx.uav_body)
        per = [np.flatnonzero(m.geom_bodyid == b) for b in body]  # every UAV has the same geoms
        self.ids = np.array(per)  # (N, G)
        self.pos0, self.quat0 = m.geom_pos[self.ids].copy(), m.geom_quat[self.ids].copy()  # (N, G, 3), (N, G, 4)
        m.geom_sameframe[self.ids] = 0  # (else MuJoCo copies the body's frame and ignores geom_quat)

    def __call__(self, m: mujoco.MjModel, tick: Tick) -> None:
        if not self.on:
            return
        phi = np.clip(np.arctan(np.asarray(tick.w_real) * np.asarray(tick.speed) / G), -self.limit, self.limit)
        c, s = np.cos(-0.5 * phi)[:, None], np.sin(-0.5 * phi)[:, None]  # the roll quaternion (c, s, 0, 0)
        q = self.quat0
        m.geom_quat[self.ids] = np.stack(  # (c, s, 0, 0) * q
            [
                c * q[..., 0] - s * q[..., 1],
                c * q[..., 1] + s * q[..., 0],
                c * q[..., 2] - s * q[..., 3],
                c * q[..., 3] + s * q[..., 2],
            ],
            axis=-1,
        )
        p, cr, sr = self.pos0, np.cos(-phi)[:, None], np.sin(-phi)[:, None]
        m.geom_pos[self.ids] = np.stack(
            [p[..., 0], cr * p[..., 1] - sr * p[..., 2], sr * p[..., 1] + cr * p[..., 2]], axis=-1
        )


class FrameRenderer:
    """Renders frames of a run from :class:`FrameState` s. Not thread-safe."""

    def __init__(self, header: RunHeader, opts: VideoOptions):
        self.h, self.o = header, opts
        self.model, self.data, self.poser, self.overlays = drawing(header, opts.camera, opts.trail_s)
        m = self.model
        self.idx = self.poser.idx
        n = header.n
        self.colours = uav_colours(n)
        max_geom = 2000 + n * (_TRAIL_POINTS + 10) + 4 * n * n
        self.renderer = mujoco.Renderer(m, opts.height, opts.width, max_geom=min(max_geom, 200_000))
        self.cam = mujoco.MjvCamera()
        self.fovy = float(m.vis.global_.fovy)
        self._font: Any = None
        self._status_key: tuple | None = None
        self._status: np.ndarray | None = None
        self._legend: np.ndarray | None = None
        self.layout = self._layout()
        self.rig = CameraRig(
            opts.camera, opts.fps, self.fovy, opts.width, opts.height, header.altitude_m, self.layout.rect
        )
        self.view: View | None = None
        self._marker_scale = 1.0
        self._marker_px = team_marker_px(n, opts.width, opts.height)
        self.labels = opts.width >= LABELS_MIN_WIDTH  # UAV numbers and the target's name

    def _layout(self) -> Layout:
        from PIL import ImageFont

        base = Layout.of(self.o.width, self.o.height)
        self._font = ImageFont.load_default(size=base.font)
        if base.column:
            faults = self.h.scenario().network_faulty
            entries = legend_entries(self.h.n, faults, self.h.safety != "none")
            self._legend = panel_image([(t, k, c) for t, k, c in entries], self._font)
            sparse = self.h.lambda2_every > 1  # (lambda_2 sampled every few ticks: the widest shows a held sample)
            widest = status_lines(1e4, _Widest(self.h.n, faults, sparse), self.h.n, (9999.999, 1e4))  # type: ignore[arg-type]
            status_w = panel_image([(x, None, None) for x in widest], self._font).shape[1]
            return Layout.of(self.o.width, self.o.height, max(self._legend.shape[1], status_w))
        return base

    @property
    def _trail(self) -> list[np.ndarray]:
        return self.overlays._trail

    def px_per_m(self) -> float:
        return self.view.px_per_m() if self.view is not None else 1.0

    # -- state -> render data ---------------------------------------------------
    def _pose(self, f: FrameState) -> None:
        self._marker_scale = self.poser(self.data, f, self.px_per_m(), self._marker_px)

    def _aim(self, f: FrameState) -> None:
        self.view = self.rig.aim(f)
        self.view.apply(self.cam)

    # -- text boxes ---------------------------------------------------------------
    @staticmethod
    def _blend(img: np.ndarray, patch: np.ndarray, x: int, y: int) -> None:
        h, w = patch.shape[:2]
        region = img[y : y + h, x : x + w]
        a = patch[: region.shape[0], : region.shape[1], 3:4].astype(np.float32) / 255.0
        region[...] = (patch[: region.shape[0], : region.shape[1], :3] * a + region * (1 - a)).astype(np.uint8)

    def _text(self, img: np.ndarray, f: FrameState) -> np.ndarray:
        """Status box top left and legend bottom left (a column the camera
        keeps the team out of); frames under 400 px wide get one status line."""
        tk = f.tick
        if self.layout.column:
            lines = tuple(status_lines(f.t, tk, self.h.n, f.lambda2))
        else:
            lines = (f"t = {f.t:5.1f} s  err {error_text(tk.mean_error, 1)} m",)
        if self._status_key != lines:  # text changes every few frames only
            self._status_key = lines
            self._status = panel_image([(x, None, None) for x in lines], self._font)
        assert self._status is not None
        img = np.array(img)  # the renderer reuses its buffer
        self._blend(img, self._status, 6, 6)
        if self._legend is not None:
            self._blend(img, self._legend, 6, self.o.height - self._legend.shape[0] - 6)
        return img

    # -- public ---------------------------------------------------------------------
    def frame(self, f: FrameState, text: bool = True) -> np.ndarray:
        """(H, W, 3) uint8 image of ``f``."""
        self.overlays.remember(f)
        self._aim(f)
        self._pose(f)
        self.renderer.update_scene(self.data, self.cam)
        assert self.view is not None
        self.overlays.draw(self.renderer.scene, f, self.view, self._marker_scale, labels=self.labels)
        img = self.renderer.render()
        return self._text(img, f) if text else img

    def advance(self, f: FrameState) -> None:
        """Take in a frame without drawing it (trails and camera move on)."""
        self.overlays.remember(f)
        self._aim(f)

    def bare_frame(self, f: FrameState) -> np.ndarray:
        """The same view with no overlays, text or trails: the renderer's own cost."""
        self._aim(f)
        self._pose(f)
        self.renderer.update_scene(self.data, self.cam)
        return self.renderer.render()

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """World points (P, 3) -> pixel (col, row) (P, 2) of the last rendered
        frame, from the camera MuJoCo rendered it with."""
        cam = self.renderer.scene.camera[0]
        pos, fwd, up = np.array(cam.pos), np.array(cam.forward), np.array(cam.up)
        right = np.cross(fwd, up)
        rel = np.atleast_2d(xyz) - pos
        xc, yc, zc = rel @ right, rel @ up, rel @ fwd
        near, top, bottom = cam.frustum_near, cam.frustum_top, cam.frustum_bottom
        half_w = cam.frustum_width or 0.5 * (top - bottom) * self.o.width / self.o.height
        u = (xc * near / zc - (cam.frustum_center - half_w)) / (2 * half_w) * self.o.width
        v = (top - yc * near / zc) / (top - bottom) * self.o.height
        return np.stack([u, v], axis=1)


class _Widest:
    """Stand-in tick with the widest values a status box shows (to size the column);
    ``faults``: a run with faults, whose last line counts the UAVs alive; ``held``: a
    team whose lambda_2 is sampled every few ticks (shown held between samples)."""

    mean_error = 1.11e111  # (error_text: the widest a diverged filter shows)
    n_links = 99999

    def __init__(self, n: int = 1, faults: bool = False, held: bool = False):
        self.lambda2 = math.nan if held else 9999.999  # (held: between samples, the latest one and its time)
        self.faults = faults
        self.alive = np.arange(n) > 0  # (n - 1 alive: the widest count there is)

    def has(self, name: str) -> bool:
        return self.faults and name == "alive"


def frame_states(ticks, fps: int):
    """Frames at t = f / fps from a stream of ticks: positions interpolated
    linearly between ticks (heading along the shorter arc), everything else
    from the latest tick. Yields FrameState."""
    prev = None
    f = 0
    held = (math.nan, math.nan)  # the latest lambda_2 sample (value, time) up to prev
    for tk in ticks:
        if prev is None:
            prev = tk
            held = latest_lambda2(held, tk)
            continue
        t0, t1 = prev.t, tk.t
        while f / fps < t1 - 1e-9:
            tf = f / fps
            if tf >= t0 - 1e-9:
                a = (tf - t0) / (t1 - t0)
                dth = (tk.heading - prev.heading + np.pi) % (2 * np.pi) - np.pi
                yield FrameState(
                    tf,
                    prev.q + a * (tk.q - prev.q),
                    prev.heading + a * dth,
                    prev.target + a * (tk.target - prev.target),
                    prev,
                    held,
                )
            f += 1
        prev = tk
        held = latest_lambda2(held, tk)
    if prev is not None and abs(f / fps - prev.t) < 1e-9:
        yield FrameState(prev.t, prev.q, prev.heading, prev.target, prev, held)
