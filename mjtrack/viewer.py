"""``mjtrack view``: a run live in MuJoCo's interactive viewer, or a log replayed in it.

The closed loop runs in this process, tick by tick, as fast as the display
needs it; what the window shows is drawn by the same code as the video
(:mod:`mjtrack.record.frames`): the run's composed model posed from the
ticks in a render-only ``MjData`` (the simulation's state is never
touched), links, trails, estimates, 2-sigma ellipses, UAV numbers, the
target's ring and a scale bar in the viewer's user scene, the status box as
viewer text and the legend as an image. Positions are interpolated between
ticks at the display's rate, paced in real time times ``speed``.

Keys (the viewer's own mouse controls move the camera):

    Space   pause / resume          Right   one tick forward (pauses)
    =  +    twice as fast           -       half as fast
    F       follow the team again (after the camera was moved)

The camera follows the team as the video's does until it is moved; the
terminal shows the run's progress and says what each key did. The window's
view can be logged for tests and scripts: with ``MJTRACK_VIEW_LOG=FILE``,
every pause, step and the end append one JSON line (time, tick, camera,
viewport) to FILE.
"""

from __future__ import annotations

import json
import math
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from .record.frames import (
    CameraRig,
    FrameState,
    Layout,
    View,
    drawing,
    error_text,
    lambda2_text,
    latest_lambda2,
    legend_entries,
    panel_image,
    team_marker_px,
    uavs_text,
)
from .sim.records import RunHeader

__all__ = ["ViewOptions", "ViewerError", "Shown", "check_display", "view_ticks", "live_ticks", "KEYS"]

#: GLFW key codes the viewer answers to.
KEYS = {"pause": (32,), "step": (262,), "faster": (61, 334), "slower": (45, 333), "follow": (70,)}
_FRAME_S = 1 / 60  # display interval, s
SPEEDS = (1 / 64, 64.0)  # slowest and fastest speed factor


class ViewerError(RuntimeError):
    """The viewer cannot run here (no display, no GLFW); the message says why in one line."""


@dataclass(frozen=True)
class ViewOptions:
    """speed: simulated seconds per wall second; camera: ``overview``,
    ``group``, ``topdown`` or ``target`` (:class:`~mjtrack.record.frames.CameraRig`;
    followed until moved by hand); pause_at: pause
    when the run reaches this time, s (None: never); close_at_end: close the
    window when the run ends (otherwise it stays until closed)."""

    speed: float = 1.0
    camera: str = "overview"
    pause_at: float | None = None
    close_at_end: bool = False


def check_display() -> None:
    """Raise :class:`ViewerError` unless a window can be opened here."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewerError(
            "no display: DISPLAY is not set; run it on a desktop, over ssh -X, or under xvfb-run "
            "(mjtrack run --video renders a video without one)"
        )
    try:
        import glfw
    except ImportError as e:
        raise ViewerError(f"the viewer needs GLFW ({e}); pip install 'mujoco>=4.2.0,<4.3'") from None
    old = glfw.ERROR_REPORTING
    glfw.ERROR_REPORTING = "raise"
    try:
        if not glfw.init():
            raise ViewerError(f"cannot open the display {os.environ.get('DISPLAY', '')!r}")
    except glfw.GLFWError as e:
        raise ViewerError(f"cannot open the display {os.environ.get('DISPLAY', '')!r}: {e}") from None
    finally:
        glfw.ERROR_REPORTING = old


def live_ticks(sim: Any, parts: Any = None) -> Iterator[Any]:
    """The ticks of a live run of ``sim`` (a :class:`~mjtrack.sim.loop.Simulation`),
    one :class:`~mjtrack.sim.fields.Tick` per loop step, as a log would hold them."""
    from .core.network import LinkSet
    from .sim.fields import TickBatch

    parts = parts or sim.build()
    h = parts.header
    initial, prev = LinkSet(h.n, h.initial_i, h.initial_j), None
    for rec in sim.steps(parts):
        b = TickBatch.from_records([rec], initial, prev, h.T)
        prev = (b.speed[-1], b.heading[-1])
        yield b[0]


def _lerp(a: Any, b: Any, t: float, held: tuple[float, float] = (math.nan, math.nan)) -> FrameState:
    """The state at time t from tick a towards tick b (None: a itself):
    positions interpolated, estimates, links and metrics from a; ``held`` the
    latest lambda_2 sample (value, time) up to a."""
    if b is None or b.t <= a.t:
        return FrameState(a.t, a.q, a.heading, a.target, a, held)
    x = min(max((t - a.t) / (b.t - a.t), 0.0), 1.0)
    dth = (b.heading - a.heading + np.pi) % (2 * np.pi) - np.pi
    return FrameState(
        a.t + x * (b.t - a.t), a.q + x * (b.q - a.q), a.heading + x * dth, a.target + x * (b.target - a.target), a, held
    )


class _Player:
    """The run's clock: the display time ``t``, s, between the ticks ``prev``
    and ``cur`` (None after the last), which are pulled from ``ticks`` (a live
    run steps its loop here) as the display time passes them."""

    def __init__(self, ticks: Iterator[Any]):
        self.ticks = ticks
        first = next(ticks, None)
        if first is None:
            raise ViewerError("no tick to show")
        self.prev: Any = first
        self.cur: Any = next(ticks, None)
        self.t = self.prev.t
        self.held = latest_lambda2((math.nan, math.nan), first)  # (value, time) up to prev

    @property
    def ended(self) -> bool:
        return self.cur is None

    def advance_to(self, t: float) -> None:
        """Move the display time to t, pulling the ticks it passes (it stops at the last)."""
        while self.cur is not None and self.cur.t <= t + 1e-9:
            self.prev, self.cur = self.cur, next(self.ticks, None)
            self.held = latest_lambda2(self.held, self.prev)
        self.t = self.prev.t if self.cur is None else max(t, self.prev.t)

    def next_tick_time(self) -> float:
        """The time of the next tick after the display time (the last tick's, at the end)."""
        return self.prev.t if self.cur is None else self.cur.t

    def state(self) -> FrameState:
        return _lerp(self.prev, self.cur, self.t, self.held)


class _Window:
    """The passive viewer window and what is drawn into it each frame."""

    def __init__(self, header: RunHeader, opts: ViewOptions, keys: queue.Queue):
        import mujoco
        import mujoco.viewer

        self.mj = mujoco
        self.h, self.o = header, opts
        self.model, self.data, self.poser, self.overlays = drawing(header, opts.camera)
        m = self.model
        self.idx = self.poser.idx
        self.fovy = float(m.vis.global_.fovy)
        # The viewer's C++ side installs its own SIGINT and SIGTERM handlers (they close the
        # window quietly); Python's are put back, so Ctrl-C and SIGTERM stop a view as they
        # stop a run (one line, exit 130 / 143) and the window is closed on the way out.
        handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
        self.handle = mujoco.viewer.launch_passive(
            m, self.data, key_callback=keys.put, show_left_ui=False, show_right_ui=False
        )
        if threading.current_thread() is threading.main_thread():
            for sig, h in handlers.items():
                if h is not None:
                    signal.signal(sig, h)
        self.rig: CameraRig | None = None
        self.size = (0, 0)
        self.follow = True
        self._set: tuple | None = None  # the camera as last set here (to notice a hand-moved one)
        self._legend: tuple[Any, np.ndarray] | None = None
        self.on_free: Callable[[], None] = lambda: None  # the camera was moved by hand

    def running(self) -> bool:
        return self.handle.is_running()

    def _viewport(self) -> tuple[int, int]:
        vp = self.handle.viewport
        return (int(vp.width), int(vp.height)) if vp is not None and vp.width > 0 else (640, 480)

    def view(self) -> View:
        w, h = self._viewport()
        return View.of(self.handle.cam, self.fovy, w, h)

    def _camera(self, f: FrameState) -> View:
        w, h = self._viewport()
        cam = self.handle.cam
        if self._set is not None and self.follow:
            now = (*np.round(cam.lookat, 3), round(cam.distance, 3), round(cam.azimuth, 3), round(cam.elevation, 3))
            if now != self._set:  # moved by hand: leave it be
                self.follow = False
                self.on_free()
        if self.follow:
            if self.rig is None or self.size != (w, h):
                self.size = (w, h)
                self._legend = None
                self.rig = CameraRig(self.o.camera, 1 / _FRAME_S, self.fovy, w, h, self.h.altitude_m, self._rect(w, h))
            v = self.rig.aim(f)
            v.apply(cam)
            self._set = (
                *np.round(cam.lookat, 3), round(cam.distance, 3), round(cam.azimuth, 3), round(cam.elevation, 3),
            )  # fmt: skip
            return v
        self._set = None
        return View.of(cam, self.fovy, w, h)

    def _rect(self, w: int, h: int) -> tuple[float, float, float, float]:
        lay = Layout.of(w, h, self._legend_image(w, h).shape[1] if w >= 400 else None)
        return lay.rect

    def _legend_image(self, w: int, h: int) -> np.ndarray:
        from PIL import ImageFont

        if self._legend is None or self._legend[0] != (w, h):
            font = ImageFont.load_default(size=max(12, h // 40))
            rgba = panel_image(
                list(legend_entries(self.h.n, self.h.scenario().network_faulty, self.h.safety != "none")), font
            ).astype(np.float32)
            a = rgba[..., 3:4] / 255.0
            rgb = (rgba[..., :3] * a + 40 * (1 - a)).astype(np.uint8)  # on the viewer's dark grey
            self._legend = ((w, h), rgb)
        return self._legend[1]

    def draw(self, f: FrameState, status: list[tuple[str, str]], keys_help: str) -> None:
        """Pose the model at ``f``, draw the overlays, the status box ((label,
        value) rows), the legend and the key help, and hand it to the window."""
        mj = self.mj
        with self.handle.lock():
            view = self._camera(f)
            s = self.poser(self.data, f, view.px_per_m(), team_marker_px(self.h.n, view.width, view.height))
            scn = self.handle.user_scn
            scn.ngeom = 0
            self.overlays.remember(f)
            self.overlays.draw(scn, f, view, s)
        label, value = zip(*status)
        w, h = self._viewport()
        wide = w >= 400  # (a narrower window has room for the status box alone: no key help, no legend)
        texts = [(None, mj.mjtGridPos.mjGRID_TOPLEFT, "\n".join(label), "\n".join(value))]
        if wide:
            texts.append((mj.mjtFontScale.mjFONTSCALE_100, mj.mjtGridPos.mjGRID_TOPRIGHT, keys_help, ""))
        self.handle.set_texts(texts)
        if wide:
            img = self._legend_image(w, h)
            rect = mj.MjrRect(6, 6, img.shape[1], img.shape[0])
            self.handle.set_images((rect, img))
        else:  # (one drawn while the window was wider stays up unless cleared)
            self.handle.clear_images()
        self.handle.sync()

    def close(self) -> None:
        self.handle.close()
        for t in threading.enumerate():  # the viewer's thread must be gone before the interpreter is
            if t is not threading.current_thread() and "_launch_internal" in t.name:
                t.join(timeout=5)


def view_ticks(
    header: RunHeader,
    ticks: Iterator[Any],
    opts: ViewOptions,
    say: Callable[[str], None] = print,
    on_time: Callable[[float, str], None] | None = None,
) -> Shown:
    """Show ``ticks`` (a live run or a log) in the viewer until its window is
    closed (or the run ends, with ``close_at_end``). ``say(line)`` tells what
    the keys did; ``on_time(t, note)`` gets the display time, s, and a note
    (paused, speed) at every frame (progress). Returns how far it showed (:class:`Shown`)."""
    keys: queue.Queue = queue.Queue()
    win = _Window(header, opts, keys)
    win.on_free = lambda: say("camera: moved by hand; F follows the team again")
    log_path = os.environ.get("MJTRACK_VIEW_LOG")
    try:
        player = _Player(ticks)
        speed, paused, told_end = opts.speed, False, False
        pause_due = opts.pause_at is not None  # (once: at t = 0 too, which a "passed it" test never meets)
        last = time.perf_counter()

        def log(event: str) -> None:
            if not log_path:
                return
            v = win.view()
            rec = {
                "event": event,
                "t": player.t,
                "k": int(player.prev.k),
                "tick_t": player.prev.t,
                "lookat": list(map(float, v.lookat)),
                "distance": v.distance,
                "azimuth": v.azimuth,
                "elevation": v.elevation,
                "fovy": v.fovy,
                "width": v.width,
                "height": v.height,
            }
            with open(log_path, "a") as fh:
                fh.write(json.dumps(rec) + "\n")

        def frame(note: str) -> None:
            f = player.state()
            tk = f.tick
            lam = lambda2_text(tk, f.lambda2)
            state = "paused" if paused else "ended" if player.ended else f"{_speed(speed)} real time"
            status = [
                ("t", f"{f.t:.1f} s of {(header.n_ticks - 1) * header.T:.1f} s"),  # (the last tick's time)
                ("mean error", f"{error_text(tk.mean_error)} m"),
                ("lambda_2", lam),
                ("links", f"{tk.n_links}, {uavs_text(tk, header.n)}"),
                ("speed", state),
            ]
            win.draw(f, status, "Space pause   Right step   - = speed   F follow")
            if on_time is not None:
                on_time(f.t, note)

        frame("")
        while win.running():
            t0 = time.perf_counter()
            while True:
                try:
                    key = keys.get_nowait()
                except queue.Empty:
                    break
                if key in KEYS["pause"]:
                    paused = not paused
                    say(f"{'paused' if paused else 'resumed'} at t = {_time(player.t)} s")
                    if paused:
                        frame("paused")
                        log("pause")
                elif key in KEYS["step"]:
                    paused = True
                    player.advance_to(player.next_tick_time())
                    if pause_due and opts.pause_at is not None and player.t >= opts.pause_at - 1e-9:
                        pause_due = False  # (stepped up to or past it: Space resumes, it does not pause again)
                    say(f"step to t = {_time(player.t)} s (tick {player.prev.k})")
                    frame("paused")
                    log("step")
                elif key in KEYS["faster"] or key in KEYS["slower"]:
                    speed = min(max(speed * (2 if key in KEYS["faster"] else 0.5), SPEEDS[0]), SPEEDS[1])
                    say(f"speed {_speed(speed)} real time")
                elif key in KEYS["follow"] and not win.follow:
                    win.follow = True
                    say("camera: following the team")
            now = time.perf_counter()
            if not paused and not player.ended:
                t_new = player.t + (now - last) * speed
                if pause_due and opts.pause_at is not None and opts.pause_at - 1e-9 <= t_new:
                    pause_due = False
                    player.advance_to(opts.pause_at)
                    paused = True
                    frame("paused")
                    say(f"paused at t = {_time(player.t)} s (tick {player.prev.k}); Space resumes, Right steps")
                    log("pause")
                else:
                    player.advance_to(t_new)
            last = now
            if player.ended and not told_end and not paused:  # (paused on the last tick: it ends when resumed)
                told_end = True
                frame("ended")
                log("end")
                if opts.close_at_end:
                    break
                say(f"the run ended at t = {_time(player.t)} s; close the window to quit")
            frame("paused" if paused else "ended" if player.ended else "")
            time.sleep(max(0.0, _FRAME_S - (time.perf_counter() - t0)))
        return Shown(player.t, player.ended)
    finally:
        win.close()


class Shown(NamedTuple):
    """What a view showed: up to the display time ``t``, s; ``ended``: it got to
    the last tick (of a live run, or the last one a log holds)."""

    t: float
    ended: bool


def _time(t: float) -> str:
    """A display time as the keys' messages give it: to the millisecond, no
    trailing zeros (0.45, not 0.5 beside "tick 4"; 4.9; 5.0)."""
    text = f"{t:.3f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def _speed(x: float) -> str:
    return f"{x:g}x" if x >= 1 else f"1/{1 / x:g}x"
