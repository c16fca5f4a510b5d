"""``run.mp4``: offscreen MuJoCo rendering of a run, encoded with PyAV while it renders.

The composed model is rendered through ``mujoco.Renderer`` (``MUJOCO_GL=egl``:
Mesa's llvmpipe on a CPU, the NVIDIA driver on a GPU). UAV and target poses
come from the ticks (interpolated between sensor ticks to the video's frame
times) and are written into a render-only ``MjData``; the simulation's own
state is never touched. Overlays are added to the scene each frame:

* communication links: initial links thick blue, later ones thin grey;
* trails of every UAV (its colour) and the target's true path (red);
* each UAV's estimate of the target (a small sphere in its colour) and its
  2-sigma ellipse (a flat translucent disc);
* a text box with time, mean estimation error, lambda_2 and the link count.

Markers are scaled with the view so a 3 m airframe stays visible on a
kilometre-wide scene. Cameras: ``overview`` (oblique, fitted to the team
and target), ``group`` (chase view behind the team's mean velocity) and
``topdown``; all follow smoothly.

:class:`VideoRecorder` (a simulation consumer) feeds ticks to
:class:`VideoPipeline`: render worker subprocesses (one more than the cores,
llvmpipe single-threaded in each) draw alternate frames, and an encoder
thread streams them in order to PyAV, so simulation, rendering and encoding
overlap on every core with no whole-run frame buffer.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
from multiprocessing.connection import Connection
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .ellipse import cov_ellipses
from .style import ESTIMATE_ALPHA, INITIAL_LINK_RGBA, OTHER_LINK_RGBA, TARGET_RGBA
from .tick import RunHeader, Tick, TickConsumer

__all__ = ["VideoOptions", "VideoRecorder", "VideoPipeline", "FrameRenderer", "render_ticks", "frame_states", "CAMERAS",
           "VideoError"]

CAMERAS = ("overview", "group", "topdown")
_MARKER_PX = 16.0      # on-screen length of a UAV marker, pixels
_TRAIL_POINTS = 40     # trail knots kept per UAV (each is one line geom to draw)


_ZERO3, _EYE9 = np.zeros(3), np.eye(3).ravel()  # placeholders mjv_connector overwrites


class VideoError(RuntimeError):
    pass


@dataclass(frozen=True)
class VideoOptions:
    """width, height: pixels (even, within the model's offscreen buffer);
    fps: frames per second of simulated time; camera: one of CAMERAS;
    trail_s: trail length, s; crf/preset: x264 quality and speed."""

    width: int = 640
    height: int = 480
    fps: int = 30
    camera: str = "overview"
    trail_s: float = 20.0
    crf: int = 23
    preset: str = "veryfast"

    def check(self) -> None:
        if self.camera not in CAMERAS:
            raise ValueError(f"camera: unknown camera {self.camera!r}, choose one of: {', '.join(CAMERAS)}")
        if self.width < 16 or self.height < 16 or self.width % 2 or self.height % 2:
            raise ValueError(f"resolution: {self.width}x{self.height}: width and height must be even and >= 16")
        if self.width > 1920 or self.height > 1080:
            raise ValueError(f"resolution: {self.width}x{self.height} exceeds the offscreen buffer 1920x1080")
        if not 1 <= self.fps <= 240:
            raise ValueError(f"fps: {self.fps} must be within 1..240")


@dataclass(frozen=True)
class FrameState:
    """What one video frame shows (positions interpolated to its time t)."""

    t: float
    q: np.ndarray          # (N, 2) m
    heading: np.ndarray    # (N,) rad
    target: np.ndarray     # (4,)
    tick: Tick             # the latest tick at or before t: estimates, links, metrics


def _model_from_header(h: RunHeader):
    import mujoco

    if h.model_xml:
        return mujoco.MjModel.from_xml_string(h.model_xml)
    import tomllib

    from ..config import parse_scenario
    from ..scene import build_scene

    return build_scene(parse_scenario(tomllib.loads(h.scenario_toml), "<run log>")).model


class FrameRenderer:
    """Renders frames of a run from :class:`FrameState` s. Not thread-safe."""

    def __init__(self, header: RunHeader, opts: VideoOptions):
        import mujoco

        from ..scene import TARGET_PREFIX, UAV_MARKERS, UAV_PREFIX, resolve_index, uav_colours

        self.mj = mujoco
        self.h, self.o = header, opts
        self.model = m = _model_from_header(header)
        self.data = mujoco.MjData(m)
        if m.nkey:
            mujoco.mj_resetDataKeyframe(m, self.data, 0)
        self.idx = resolve_index(m, header.n)
        n = header.n
        self.colours = uav_colours(n)
        self.marker_ids = np.array([m.geom(UAV_PREFIX.format(i=i) + g).id for i in range(n) for g in UAV_MARKERS])
        self.target_marker = m.geom(TARGET_PREFIX + "marker").id
        self.marker_size0 = m.geom_size[self.marker_ids].copy()
        self.target_size0 = m.geom_size[self.target_marker].copy()
        self._marker_len = float(2 * m.geom_size[self.marker_ids[0], 0])  # body marker length, m
        max_geom = 2000 + n * (_TRAIL_POINTS + 8) + 4 * n * n
        self.renderer = mujoco.Renderer(m, opts.height, opts.width, max_geom=min(max_geom, 200_000))
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.fovy = float(m.vis.global_.fovy)
        self.opt = mujoco.MjvOption()
        self._cam_state = None
        self._trail: list[np.ndarray] = []
        self._trail_t: list[float] = []
        self._path: list[np.ndarray] = []
        self._font = None

    # -- camera ---------------------------------------------------------------
    def _aim(self, f: FrameState) -> None:
        pts = np.vstack([f.q, f.target[None, :2]])
        mode = self.o.camera
        if mode == "group":
            pts = f.q
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = (lo + hi) / 2
        half = max(float(np.max(hi - lo)) / 2, 150.0) * 1.35
        aspect = self.o.width / self.o.height
        tan = math.tan(math.radians(self.fovy) / 2)
        dist = half / tan / min(1.0, aspect) + 100.0
        if mode == "topdown":
            elev, azim = -89.9, 90.0
        elif mode == "overview":
            elev, azim, dist = -55.0, 90.0, dist * 1.05
        else:
            v = np.mean(np.column_stack([np.cos(f.heading), np.sin(f.heading)]), axis=0)
            elev, azim, dist = -30.0, math.degrees(math.atan2(v[1], v[0])), dist * 0.9
        target = np.array([centre[0], centre[1], dist, azim])
        if self._cam_state is None:
            self._cam_state = target
        else:  # first-order smoothing (about 1 s) so zoom and pan do not jitter
            k = min(1.0, 1.5 / self.o.fps)
            d = target - self._cam_state
            d[3] = (d[3] + 180.0) % 360.0 - 180.0
            self._cam_state = self._cam_state + k * d
        cx, cy, dist, azim = self._cam_state
        self.cam.lookat[:] = [cx, cy, 0.0 if mode != "group" else self.h.altitude_m]
        self.cam.distance, self.cam.elevation, self.cam.azimuth = dist, elev, azim

    def px_per_m(self) -> float:
        return self.o.height / (2 * self.cam.distance * math.tan(math.radians(self.fovy) / 2))

    # -- state -> render data ---------------------------------------------------
    def _pose(self, f: FrameState) -> None:
        m, d, ix = self.model, self.data, self.idx
        d.qpos[ix.uav_qpos[:, 0]] = f.q[:, 0] - ix.uav_origin[:, 0]
        d.qpos[ix.uav_qpos[:, 1]] = f.q[:, 1] - ix.uav_origin[:, 1]
        d.qpos[ix.uav_qpos[:, 2]] = f.heading
        d.qpos[ix.target_qpos[0]] = f.target[0] - ix.target_origin[0]
        d.qpos[ix.target_qpos[1]] = f.target[1] - ix.target_origin[1]
        if f.target[2] or f.target[3]:
            d.qpos[ix.target_qpos[2]] = math.atan2(f.target[3], f.target[2])
        s = max(1.0, _MARKER_PX / (self.px_per_m() * self._marker_len))
        m.geom_size[self.marker_ids] = self.marker_size0 * s
        m.geom_size[self.target_marker] = self.target_size0 * [s, 1.0, 1.0]
        self.mj.mj_kinematics(m, d)
        self._marker_scale = s

    def _remember(self, f: FrameState) -> None:
        step = self.o.trail_s / _TRAIL_POINTS
        if not self._trail_t or f.t - self._trail_t[-1] >= step - 1e-9:
            self._trail.append(f.q.copy())
            self._trail_t.append(f.t)
            self._path.append(f.target[:2].copy())
            if len(self._trail) > _TRAIL_POINTS:
                self._trail.pop(0)
                self._trail_t.pop(0)
            if len(self._path) > 2 * _TRAIL_POINTS:  # the target's path: keep every other knot
                self._path = self._path[::2]

    # -- overlays ----------------------------------------------------------------
    def _line(self, scn, a, b, rgba, width) -> None:
        if scn.ngeom >= scn.maxgeom:
            return
        g = scn.geoms[scn.ngeom]
        mj = self.mj
        mj.mjv_initGeom(g, mj.mjtGeom.mjGEOM_LINE, _ZERO3, _ZERO3, _EYE9, np.asarray(rgba, np.float32))
        mj.mjv_connector(g, mj.mjtGeom.mjGEOM_LINE, width, a, b)
        g.category = mj.mjtCatBit.mjCAT_DECOR
        scn.ngeom += 1

    def _geom(self, scn, gtype, size, pos, mat, rgba) -> None:
        if scn.ngeom >= scn.maxgeom:
            return
        g = scn.geoms[scn.ngeom]
        self.mj.mjv_initGeom(g, gtype, np.asarray(size, float), np.asarray(pos, float), np.asarray(mat, float).ravel(),
                             np.asarray(rgba, np.float32))
        g.category = self.mj.mjtCatBit.mjCAT_DECOR
        scn.ngeom += 1

    def _overlays(self, f: FrameState) -> None:
        scn, mj = self.renderer.scene, self.mj
        z = self.h.altitude_m
        tk = f.tick
        # Links at UAV altitude.
        for a, b, ini in zip(tk.link_i, tk.link_j, tk.link_initial):
            pa, pb = np.array([*f.q[a], z]), np.array([*f.q[b], z])
            if ini:
                self._line(scn, pa, pb, INITIAL_LINK_RGBA, 3.0)
            else:
                self._line(scn, pa, pb, OTHER_LINK_RGBA, 1.5)
        # Trails (plus the segment to the current position).
        if self._trail:
            tr = np.stack(self._trail + [f.q], axis=0)  # (K, N, 2)
            for i in range(tr.shape[1]):
                rgba = (*self.colours[i, :3], 0.8)
                for k in range(tr.shape[0] - 1):
                    self._line(scn, np.array([*tr[k, i], z]), np.array([*tr[k + 1, i], z]), rgba, 1.5)
            path = np.vstack(self._path + [f.target[None, :2]])
            for k in range(path.shape[0] - 1):
                self._line(scn, np.array([*path[k], 0.5]), np.array([*path[k + 1], 0.5]), TARGET_RGBA, 2.0)
        # Estimates and 2-sigma ellipses on the ground.
        ax, ay, ang = cov_ellipses(tk.M[:, :2, :2], 2.0)
        r_dot = 2.5 * self._marker_scale
        for i in range(self.h.n):
            x, y = tk.x_hat[i, :2]
            c, s = math.cos(ang[i]), math.sin(ang[i])
            rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
            self._geom(scn, mj.mjtGeom.mjGEOM_ELLIPSOID, [max(ax[i], 0.5), max(ay[i], 0.5), 0.2], [x, y, 1.0], rot,
                       (*self.colours[i, :3], ESTIMATE_ALPHA + 0.1))
            self._geom(scn, mj.mjtGeom.mjGEOM_SPHERE, [r_dot, r_dot, r_dot], [x, y, 2.0], np.eye(3),
                       (*self.colours[i, :3], 1.0))

    def _panel(self, lines: list[tuple[str, tuple | None]], width_em: float):
        """RGBA patch (h, w, 4) with white text on a translucent black box;
        an entry's colour, if given, draws a legend swatch before its text."""
        from PIL import Image, ImageDraw, ImageFont

        if self._font is None:
            self._font = ImageFont.load_default(size=max(11, self.o.height // 32))
        size = self._font.size
        w, h = int(size * width_em), int(size * 1.25 * len(lines) + size * 0.6)
        im = Image.new("RGBA", (w, h), (0, 0, 0, 140))
        dr = ImageDraw.Draw(im)
        for k, (text, rgba) in enumerate(lines):
            y = 3 + int(k * size * 1.25)
            x = 6
            if rgba is not None:
                col = tuple(int(255 * c) for c in rgba[:3]) + (255,)
                dr.line([x, y + size // 2 + 1, x + size, y + size // 2 + 1], fill=col, width=3)
                x += size + 6
            dr.text((x, y), text, fill=(255, 255, 255, 255), font=self._font)
        return np.asarray(im)

    @staticmethod
    def _blend(img: np.ndarray, patch: np.ndarray, x: int, y: int) -> None:
        h, w = patch.shape[:2]
        region = img[y:y + h, x:x + w]
        a = patch[: region.shape[0], : region.shape[1], 3:4].astype(np.float32) / 255.0
        region[...] = (patch[: region.shape[0], : region.shape[1], :3] * a + region * (1 - a)).astype(np.uint8)

    def _text(self, img: np.ndarray, f: FrameState) -> np.ndarray:
        """Status box top left (time, mean error, lambda_2, links) and legend
        bottom left, drawn on small patches and blended in (the legend once)."""
        tk = f.tick.team
        lam = "n/a" if math.isnan(tk.lambda2) else f"{tk.lambda2:.3f}"
        lines = (f"t = {f.t:6.1f} s", f"mean error {tk.mean_error:6.2f} m", f"lambda_2 {lam}",
                 f"links {tk.n_links}   UAVs {self.h.n}")
        if getattr(self, "_status_key", None) != lines:  # text changes every few frames only
            self._status_key = lines
            self._status = self._panel([(x, None) for x in lines], 11.5)
        status = self._status
        if getattr(self, "_legend", None) is None:
            self._legend = self._panel([("initial link", INITIAL_LINK_RGBA), ("later link", OTHER_LINK_RGBA),
                                        ("target, true path", TARGET_RGBA),
                                        ("estimate, 2-sigma", (0.85, 0.85, 0.85, 1.0))], 11.0)
        img = np.array(img)  # the renderer reuses its buffer
        self._blend(img, status, 6, 6)
        self._blend(img, self._legend, 6, self.o.height - self._legend.shape[0] - 6)
        return img

    # -- public ---------------------------------------------------------------------
    def frame(self, f: FrameState, text: bool = True) -> np.ndarray:
        """(H, W, 3) uint8 image of ``f``."""
        self._remember(f)
        self._aim(f)
        self._pose(f)
        self.renderer.update_scene(self.data, self.cam)
        self._overlays(f)
        img = self.renderer.render()
        return self._text(img, f) if text else img

    def advance(self, f: FrameState) -> None:
        """Take in a frame without drawing it (trails and camera move on)."""
        self._remember(f)
        self._aim(f)

    def bare_frame(self, f: FrameState) -> np.ndarray:
        """The same view with no overlays, text or trails: the renderer's own cost."""
        self._aim(f)
        self._pose(f)
        self.renderer.update_scene(self.data, self.cam)
        return self.renderer.render()

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """World points (P, 3) -> pixel (col, row) (P, 2) of the last rendered frame."""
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


def frame_states(ticks, fps: int):
    """Frames at t = f / fps from a stream of ticks: positions interpolated
    linearly between ticks (heading along the shorter arc), everything else
    from the latest tick. Yields FrameState."""
    prev = None
    f = 0
    for tk in ticks:
        if prev is None:
            prev = tk
            continue
        t0, t1 = prev.t, tk.t
        while f / fps < t1 - 1e-9:
            tf = f / fps
            if tf >= t0 - 1e-9:
                a = (tf - t0) / (t1 - t0)
                dth = (tk.heading - prev.heading + np.pi) % (2 * np.pi) - np.pi
                yield FrameState(tf, prev.q + a * (tk.q - prev.q), prev.heading + a * dth,
                                 prev.target + a * (tk.target - prev.target), prev)
            f += 1
        prev = tk
    if prev is not None and abs(f / fps - prev.t) < 1e-9:
        yield FrameState(prev.t, prev.q, prev.heading, prev.target, prev)


def _render_worker(rank: int, workers: int, tick_conn, frame_conn, header, opts) -> None:
    """Render every ``workers``-th frame (those with f % workers == rank).

    Every worker sees every frame state (trails and camera smoothing stay
    identical) but draws only its share; llvmpipe gets one thread per worker,
    which scales better than one renderer spreading a frame over both cores.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    try:
        fr = FrameRenderer(header, opts)
        for f, st in enumerate(frame_states(_iter_conn(tick_conn), opts.fps)):
            if f % workers == rank:
                frame_conn.send_bytes(fr.frame(st).tobytes())
            else:
                fr.advance(st)
        frame_conn.send_bytes(b"")
    except Exception as e:
        hint = ""
        if "GL" in f"{type(e).__name__}{e}":
            hint = f" (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}; offscreen rendering needs MUJOCO_GL=egl set " \
                   "before mujoco is first imported)"
        try:
            frame_conn.send_bytes(f"ERROR {type(e).__name__}: {e}{hint}".encode())
        except OSError:
            pass


class VideoPipeline:
    """Ticks in, ``run.mp4`` out: K render workers (forked) and an encoder thread.

    ``feed(ticks)`` any number of times, then ``close()``. The encoder thread
    takes frames in order, round-robin from the workers, and streams them to
    PyAV; ``close`` writes the still image and renames the finished files.
    """

    def __init__(self, header: RunHeader, opts: VideoOptions, path: Path, still: Path | None = None,
                 workers: int | None = None):
        opts.check()
        self.opts, self.path, self.still = opts, Path(path), (Path(still) if still else None)
        self.tmp = self.path.with_name(self.path.name + ".partial")
        # One more worker than cores keeps both cores busy while one worker
        # waits for the encoder to take its frame (2 cores: 3 workers measured
        # 25.1 ms/frame against 26.6 with 2).
        self.k = workers or min(4, (os.cpu_count() or 1) + 1)
        self.tick_conns, self.frame_conns, self.procs = [], [], []
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        env.setdefault("PYOPENGL_PLATFORM", env["MUJOCO_GL"])
        if self.k > 1:
            # llvmpipe: rasterise in the worker's own thread (0 = no helper threads;
            # measured 35.6 ms/frame against 45.4 with 1 helper), the workers share the cores.
            env["LP_NUM_THREADS"] = "0"
        for rank in range(self.k):
            # A fresh interpreter per worker (not a fork: a parent that has a GL
            # context, or threads, must not be forked), talking over socket pairs.
            t_parent, t_child = socket.socketpair()
            f_parent, f_child = socket.socketpair()
            # Room for a few frames in flight, so a worker that is ahead does not
            # wait for the encoder to take its previous frame.
            frame_bytes = opts.width * opts.height * 3
            for sock in (f_parent, f_child):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 * frame_bytes)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * frame_bytes)
            fds = [t_child.fileno(), f_child.fileno()]
            p = subprocess.Popen([sys.executable, "-m", "mjtrack.record.render_worker", str(fds[0]), str(fds[1])],
                                 pass_fds=fds, env=env, stdin=subprocess.DEVNULL,
                                 start_new_session=True)  # Ctrl-C goes to the parent only
            t_child.close()
            f_child.close()
            tc = Connection(t_parent.detach())
            tc.send((rank, self.k, header, opts))
            self.tick_conns.append(tc)
            self.frame_conns.append(Connection(f_parent.detach()))
            self.procs.append(p)
        self.frames = 0
        self.error: str | None = None
        self.last: np.ndarray | None = None
        self.enc_thread: threading.Thread | None = None

    def _encode_loop(self) -> None:
        import av

        o = self.opts
        try:
            c = av.open(str(self.tmp), mode="w", format="mp4")
            # One x264 thread: the cores are busy rendering, and frame threads cost
            # CPU (5.6 against 3.6 ms a frame measured here).
            s = c.add_stream("libx264", rate=o.fps, options={"crf": str(o.crf), "preset": o.preset,
                                                             "threads": "1"})
            s.width, s.height, s.pix_fmt = o.width, o.height, "yuv420p"
            f = 0
            while True:
                buf = self.frame_conns[f % self.k].recv_bytes()
                if not buf:
                    break
                if buf.startswith(b"ERROR "):
                    self.error = buf[6:].decode()
                    break
                img = np.frombuffer(buf, np.uint8).reshape(o.height, o.width, 3)
                for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                    c.mux(pkt)
                self.last = img
                f += 1
            for pkt in s.encode():
                c.mux(pkt)
            c.close()
            self.frames = f
        except (EOFError, OSError) as e:
            self.error = self.error or f"a render worker stopped ({type(e).__name__})"
        except Exception as e:
            self.error = f"{type(e).__name__}: {e}"

    def feed(self, ticks: list) -> None:
        if self.enc_thread is None:  # started late, so no other fork happens while it runs
            self.enc_thread = threading.Thread(target=self._encode_loop, daemon=True, name="mjtrack-encode")
            self.enc_thread.start()
        for c in self.tick_conns:
            try:
                c.send(("ticks", ticks))
            except (BrokenPipeError, OSError):
                pass  # the worker's own message says why

    def close(self) -> int:
        """Finish the video; raises VideoError naming what went wrong."""
        if self.enc_thread is None:
            self.feed([])
        for c in self.tick_conns:
            try:
                c.send(("end", None))
            except (BrokenPipeError, OSError):
                pass
        self.enc_thread.join()
        for p in self.procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
        for c in self.tick_conns + self.frame_conns:
            c.close()
        if self.error is not None:
            raise VideoError(self.error)
        os.replace(self.tmp, self.path)
        if self.still is not None and self.last is not None:
            from PIL import Image

            stmp = self.still.with_name(self.still.name + ".partial")
            Image.fromarray(self.last).save(stmp, format="PNG")
            os.replace(stmp, self.still)
        return self.frames


def render_ticks(ticks, header: RunHeader, opts: VideoOptions, path: Path, still: Path | None = None,
                 workers: int | None = None, batch: int = 10) -> int:
    """Render and encode a video from an iterable of ticks (e.g. read from a
    log). Returns the number of frames written."""
    pipe = VideoPipeline(header, opts, path, still, workers)
    buf = []
    for tk in ticks:
        buf.append(tk)
        if len(buf) >= batch:
            pipe.feed(buf)
            buf = []
    pipe.feed(buf)
    return pipe.close()


def _iter_conn(conn):
    while True:
        kind, payload = conn.recv()
        if kind == "ticks":
            yield from payload
        else:
            return


class VideoRecorder(TickConsumer):
    """Simulation consumer writing ``path`` (MP4) and ``still`` (PNG of the last frame).

    Rendering runs in worker processes (see :class:`VideoPipeline`), fed
    batches of ticks. MuJoCo picks its GL backend at ``import mujoco``;
    ``import mjtrack`` sets ``MUJOCO_GL=egl`` on Linux unless it is already
    set, and the workers get MUJOCO_GL=egl unless it is set otherwise.
    """

    def __init__(self, path: str | Path, opts: VideoOptions = VideoOptions(), still: str | Path | None = None,
                 batch: int = 10, workers: int | None = None):
        opts.check()
        self.path, self.opts = Path(path), opts
        self.still = Path(still) if still is not None else None
        self.batch, self.workers = batch, workers
        self.frames = 0

    @property
    def files(self) -> list[Path]:
        return [self.path] + ([self.still] if self.still else [])

    def open(self, header: RunHeader) -> None:
        self._pipe = VideoPipeline(header, self.opts, self.path, self.still, self.workers)

    def ship(self, ticks) -> None:
        self._pipe.feed(ticks)

    def close(self, end: dict) -> None:
        try:
            self.frames = self._pipe.close()
        except VideoError as e:
            from .writer import RecorderError

            part = self._pipe.tmp
            raise RecorderError(f"video failed: {e}", [part] if part.exists() else []) from None


def worker_main(argv: list[str]) -> None:
    """Entry point of a render worker (``python -m mjtrack.record.render_worker TICK_FD FRAME_FD``)."""
    tick_conn, frame_conn = Connection(int(argv[0])), Connection(int(argv[1]))
    rank, workers, header, opts = tick_conn.recv()
    _render_worker(rank, workers, tick_conn, frame_conn, header, opts)
