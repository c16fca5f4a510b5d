"""``run.mp4``: a run's video, rendered in worker processes and encoded with PyAV while it renders.

:class:`VideoRecorder` (a simulation consumer) feeds batches of ticks to
:class:`VideoPipeline`: render worker subprocesses (one more than the
cores, llvmpipe single-threaded in each) draw alternate frames with
:class:`~.frames.FrameRenderer`, and an encoder thread streams them in order
to PyAV, so simulation, rendering and encoding overlap on every core with
no whole-run frame buffer. :func:`render_ticks` does the same from ticks
read back from a log (``mjtrack render``).
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.reduction import ForkingPickler
from pathlib import Path

import numpy as np

from .. import RENDER_GL
from ..files import atomic_output, partial_path
from ..sim.batching import TickConsumer
from ..sim.fields import TickBatch
from ..sim.loop import STOP_SIGNALS, ignore_stop_signals
from ..sim.records import RunEnd, RunHeader

__all__ = ["VideoOptions", "VideoRecorder", "VideoPipeline", "render_ticks", "CAMERAS", "VideoError"]


CAMERAS = ("overview", "group", "topdown", "target")
#: The smallest frame: the status line alone is about 30 px high, and the scene needs room beside it.
MIN_WIDTH, MIN_HEIGHT = 160, 120


@dataclass(frozen=True)
class VideoOptions:
    """width, height: pixels (even, within the model's offscreen buffer);
    fps: frames per second of simulated time; camera: one of CAMERAS;
    trail_s: trail length, s; crf/preset: x264 quality and speed; start_s,
    end_s: the simulated time the video shows, s (its frames at t = f / fps
    within [start_s, end_s]; the frames before start_s are not drawn, but the
    trails and the camera move on through them, so the first frame is the one a
    video from t = 0 has at start_s)."""

    width: int = 640
    height: int = 480
    fps: int = 30
    camera: str = "overview"
    trail_s: float = 20.0
    crf: int = 23
    preset: str = "veryfast"
    start_s: float = 0.0
    end_s: float = math.inf

    def check(self) -> None:
        if self.camera not in CAMERAS:
            raise ValueError(f"camera: unknown camera {self.camera!r}, choose one of: {', '.join(CAMERAS)}")
        if self.width < MIN_WIDTH or self.height < MIN_HEIGHT or self.width % 2 or self.height % 2:
            raise ValueError(
                f"resolution: {self.width}x{self.height}: width and height must be even and at least "
                f"{MIN_WIDTH}x{MIN_HEIGHT} (the text boxes need room; at 400x16 they filled the frame)"
            )
        if self.width > 1920 or self.height > 1080:
            raise ValueError(f"resolution: {self.width}x{self.height} exceeds the offscreen buffer 1920x1080")
        if not 1 <= self.fps <= 240:
            raise ValueError(f"fps: {self.fps} must be within 1..240")
        if not 0.0 <= self.start_s < math.inf:  # (NaN fails too: start_s and end_s are render's --from and --to)
            raise ValueError(f"from: {self.start_s:g} s is not a time of the run (t >= 0 s)")
        if not self.end_s >= self.start_s:  # (equal: the one frame at that time, if it is on the frames' grid)
            raise ValueError(f"to: {self.end_s:g} s is before the video's start ({self.start_s:g} s)")

    def in_window(self, t: float) -> bool:
        """Whether the frame at t (s) is one the video shows."""
        return self.start_s - 1e-9 <= t <= self.end_s + 1e-9


class VideoError(RuntimeError):
    """Rendering or encoding failed (the message says which worker and why)."""


def _render_worker(rank: int, workers: int, tick_conn, frame_conn, header, opts) -> None:
    """Render every ``workers``-th frame (those with f % workers == rank).

    Every worker sees every frame state (trails and camera smoothing stay
    identical) but draws only its share; llvmpipe gets one thread per worker,
    which scales better than one renderer spreading a frame over both cores.
    """
    ignore_stop_signals()  # the parent decides when to stop
    try:
        from .frames import FrameRenderer, frame_states  # (imports mujoco: a bad MUJOCO_GL fails here, said below)

        fr = FrameRenderer(header, opts)
        shown = 0  # frames of the video so far (those in its window)
        for st in frame_states(_iter_conn(tick_conn), opts.fps):
            if not opts.in_window(st.t):  # (before the window: trails and camera move on; after: nothing to do)
                fr.advance(st)
                continue
            if shown % workers == rank:
                frame_conn.send_bytes(fr.frame(st).tobytes())
            else:
                fr.advance(st)
            shown += 1
        frame_conn.send_bytes(b"")
    except Exception as e:
        hint = ""
        if "GL" in f"{type(e).__name__}{e}":
            hint = (
                f" (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}; offscreen rendering needs MUJOCO_GL=egl set "
                "before mujoco is first imported)"
            )
        with contextlib.suppress(OSError):
            frame_conn.send_bytes(f"ERROR {type(e).__name__}: {e}{hint}".encode())


class VideoPipeline:
    """Ticks in, ``run.mp4`` out: K render workers (forked) and an encoder thread.

    ``feed(ticks)`` any number of times, then ``close()``. The encoder thread
    takes frames in order, round-robin from the workers, and streams them to
    PyAV; ``close`` writes the still image and renames the finished files.
    ``on_frame(n)``, if given, is called from the encoder thread after each
    frame with the number of frames encoded so far (progress).
    """

    def __init__(
        self,
        header: RunHeader,
        opts: VideoOptions,
        path: Path,
        still: Path | None = None,
        workers: int | None = None,
        on_frame: Callable[[int], None] | None = None,
    ):
        opts.check()
        self.on_frame = on_frame
        # What made the video, as its own tags say it (the MP4's title and comment, the still's text chunk):
        # the run's metadata without the large parts (initial links) and with the scenario text that ran.
        md = {k: v for k, v in header.metadata().items() if k != "initial_links"}
        self.made = json.dumps({**md, "versions": header.versions, "scenario_toml": header.scenario_toml})
        self.title = f"{header.scenario_name} / {header.plant} / seed {header.seed}"
        self.opts, self.path, self.still = opts, Path(path), (Path(still) if still else None)
        self.tmp = partial_path(self.path)
        # The file first: one that cannot be made (no such directory, no permission, a directory in the
        # way) fails here with its name and reason, not as an encoder that stops once the workers render.
        with open(self.tmp, "wb"):
            pass
        # One more worker than cores keeps both cores busy while one worker
        # waits for the encoder to take its frame (2 cores: 3 workers measured
        # 25.1 ms/frame against 26.6 with 2).
        self.k = workers or min(4, (os.cpu_count() or 1) + 1)
        self.tick_conns, self.frame_conns, self.procs = [], [], []
        # The backend chosen at ``import mjtrack`` (this process may have turned its own GL off).
        env = dict(os.environ, MUJOCO_GL=RENDER_GL or "egl")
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
            p = subprocess.Popen(
                [sys.executable, "-m", "mjtrack.record.render_worker", str(fds[0]), str(fds[1])],
                pass_fds=fds,
                env=env,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )  # Ctrl-C goes to the parent only
            t_child.close()
            f_child.close()
            tc = Connection(t_parent.detach())
            tc.send((rank, self.k, header, opts))
            self.tick_conns.append(tc)
            self.frame_conns.append(Connection(f_parent.detach()))
            self.procs.append(p)
        self.frames = 0
        self._last_t = math.nan  # (the last tick's time fed, s)
        self.aborted = False
        self.error: str | None = None
        self.last: np.ndarray | None = None
        self.enc_thread: threading.Thread | None = None

    def _encode_loop(self) -> None:
        import av

        if hasattr(signal, "pthread_sigmask"):  # Ctrl-C and SIGTERM go to the main thread, which handles them
            signal.pthread_sigmask(signal.SIG_BLOCK, set(STOP_SIGNALS))  # (one here would not wake it from a wait)
        o = self.opts
        try:
            c = av.open(str(self.tmp), mode="w", format="mp4")
            c.metadata["title"], c.metadata["comment"] = self.title, self.made
            # One x264 thread: the cores are busy rendering, and frame threads cost
            # CPU (5.6 against 3.6 ms a frame measured here).
            s = c.add_stream("libx264", rate=o.fps, options={"crf": str(o.crf), "preset": o.preset, "threads": "1"})
            s.width, s.height, s.pix_fmt = o.width, o.height, "yuv420p"
            f = 0
            while True:
                try:
                    buf = self.frame_conns[f % self.k].recv_bytes()
                except (EOFError, OSError) as e:  # (the worker's end of the pipe closed: it died)
                    self.error = self.error or f"a render worker stopped ({type(e).__name__})"
                    return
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
                if self.on_frame is not None:
                    self.on_frame(f)
            for pkt in s.encode():
                c.mux(pkt)
            c.close()
            self.frames = f
        except OSError as e:  # writing the video: a full disk, a vanished directory (PyAV's errors are OSErrors)
            self.error = self.error or f"{self.tmp}: {e.strerror or e}"
        except Exception as e:
            self.error = f"{type(e).__name__}: {e}"
        finally:
            if self.error is not None:  # nobody takes the workers' frames now: they would block handing them over,
                for p in self.procs:  # and feed() behind them, for ever; their pipes fail at once instead
                    p.kill()

    def feed(self, ticks: TickBatch | None) -> None:
        if self.enc_thread is None:  # started late, so no other fork happens while it runs
            self.enc_thread = threading.Thread(target=self._encode_loop, daemon=True, name="mjtrack-encode")
            self.enc_thread.start()
        if ticks is None or not len(ticks) or self.error is not None:  # (the encoder stopped: close() says why)
            return
        self._last_t = float(ticks.t[-1])
        data = ForkingPickler.dumps(("ticks", ticks))  # pickled once for every worker
        for c in self.tick_conns:
            try:
                c.send_bytes(data)  # (blocks while a worker is behind: the simulation waits for the video)
            except (BrokenPipeError, OSError):
                pass  # the worker's own message says why
            except BaseException:  # a signal halfway through a message (a second Ctrl-C): that worker would
                self.abort()  # wait for the rest of it for ever, so the video stops here, left .partial
                raise

    def close(self) -> int:
        """Finish the video; raises VideoError naming what went wrong."""
        if self.aborted:
            raise VideoError("stopped before the video was complete")
        if self.enc_thread is None:
            self.feed(None)
        for c in self.tick_conns:
            with contextlib.suppress(BrokenPipeError, OSError):
                c.send(("end", None))
        assert self.enc_thread is not None  # (feed starts it)
        try:
            while self.enc_thread.is_alive():  # (in steps: a signal is handled between them, as soon as it comes)
                self.enc_thread.join(timeout=0.2)
        except BaseException:  # interrupted while the last frames render (a second Ctrl-C): stop now
            self.abort()
            raise
        for p in self.procs:
            if self.error is not None:  # the encoder stopped: the workers would wait to hand it frames
                p.kill()
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
        for c in self.tick_conns + self.frame_conns:
            c.close()
        if self.error is not None:
            raise VideoError(self.error)
        if not self.frames:  # (ticks that all end before the window: an empty file is not a video, nor replaces one)
            self.tmp.unlink(missing_ok=True)
            raise VideoError(
                f"no frame to write: the ticks end at t = {self._last_t:g} s, before t = {self.opts.start_s:g} s, "
                "where the video starts"
            )
        try:
            os.replace(self.tmp, self.path)
        except OSError as e:  # (a directory in the way since the run started: the video is whole, under .partial)
            raise VideoError(f"{self.path}: {e.strerror or e} (the finished video is left as {self.tmp})") from None
        if self.still is not None and self.last is not None:
            from PIL import Image, PngImagePlugin

            info = PngImagePlugin.PngInfo()
            info.add_text("Title", self.title)
            info.add_itxt("mjtrack", self.made)
            try:
                with atomic_output(self.still) as stmp:
                    Image.fromarray(self.last).save(stmp, format="PNG", pnginfo=info)
            except OSError as e:  # (the video is whole: say so, rather than leave it looking like a failure's)
                raise VideoError(
                    f"{e.filename or self.still}: {e.strerror or e} (the video {self.path} is complete; "
                    "only its last frame's PNG was not written)"
                ) from None
        return self.frames

    def abort(self) -> None:
        """Stop at once: kill the render workers and close their pipes (the
        encoder thread then stops too); the video stays ``.partial``."""
        if self.aborted:
            return
        self.aborted = True
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()
        for c in self.tick_conns + self.frame_conns:
            c.close()


def render_ticks(
    batches: Iterable[TickBatch],
    header: RunHeader,
    opts: VideoOptions,
    path: Path,
    still: Path | None = None,
    workers: int | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> int:
    """Render and encode a video from batches of ticks (e.g. read back from a
    log). Returns the number of frames written; ``on_frame`` as for
    :class:`VideoPipeline`."""
    pipe = VideoPipeline(header, opts, path, still, workers, on_frame)
    try:
        for b in batches:
            pipe.feed(b)
    except BaseException:  # (a log that fails to read, Ctrl-C): no workers left behind
        pipe.abort()
        raise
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
    set, and the workers get that backend (:data:`mjtrack.RENDER_GL`) even
    where the CLI turned OpenGL off in its own process.
    ``on_frame`` (progress) as for :class:`VideoPipeline`; it may be set
    until the run starts.
    """

    def __init__(
        self,
        path: str | Path,
        opts: VideoOptions | None = None,
        still: str | Path | None = None,
        batch: int = 10,
        workers: int | None = None,
        on_frame: Callable[[int], None] | None = None,
    ):
        opts = opts or VideoOptions()
        self.on_frame = on_frame
        opts.check()
        self.path, self.opts = Path(path), opts
        self.still = Path(still) if still is not None else None
        for p in [self.path] + ([self.still] if self.still else []):
            if not p.parent.is_dir():  # say so now, not as a render worker that stopped
                raise FileNotFoundError(errno.ENOENT, "the video's directory does not exist", str(p.parent))
            for q in (p, partial_path(p)):  # (now, not after the whole run has rendered into its .partial)
                if q.is_dir():
                    raise IsADirectoryError(errno.EISDIR, "a directory is in the way", str(q))
        self.batch, self.workers = batch, workers
        self.frames = 0

    @property
    def files(self) -> list[Path]:
        return [self.path] + ([self.still] if self.still else [])

    def open(self, header: RunHeader) -> None:
        self._pipe = VideoPipeline(header, self.opts, self.path, self.still, self.workers, self.on_frame)

    def ship(self, ticks: TickBatch) -> None:
        if self._pipe.error is not None:  # the video cannot be made: stop the run now, not after all of it
            raise self._failed(self._pipe.error)
        self._pipe.feed(ticks)

    def close(self, end: RunEnd) -> None:
        try:
            self.frames = self._pipe.close()
        except VideoError as e:
            raise self._failed(str(e)) from None

    def _failed(self, why: str) -> Exception:
        from .workers import RecorderError

        part = self._pipe.tmp
        return RecorderError(f"video failed: {why}", [part] if part.exists() else [])


def worker_main(argv: list[str]) -> None:
    """Entry point of a render worker (``python -m mjtrack.record.render_worker TICK_FD FRAME_FD``)."""
    tick_conn, frame_conn = Connection(int(argv[0])), Connection(int(argv[1]))
    rank, workers, header, opts = tick_conn.recv()
    _render_worker(rank, workers, tick_conn, frame_conn, header, opts)
