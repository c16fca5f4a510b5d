"""Progress of the commands: a run's bar (through the video's last frame) and the command's own time."""

from __future__ import annotations

import contextlib
import math
import os
import time
from typing import Any

from ..core import compiling
from ..progress import Progress, sig

__all__ = ["RunProgress", "command_seconds", "times_line", "video_frames"]

_IMPORTED = time.perf_counter()


def command_seconds() -> float:
    """Wall time since this process started, s: from ``/proc`` (interpreter
    start-up and imports included), else since this module was imported."""
    try:
        with open("/proc/self/stat") as f:
            after_name = f.read().rsplit(")", 1)[1].split()
        start_ticks = int(after_name[19])  # field 22, starttime, in clock ticks after boot
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        elapsed = uptime - start_ticks / os.sysconf("SC_CLK_TCK")
        if 0 <= elapsed < 10 * 365 * 86400:
            return elapsed
    except (OSError, ValueError, IndexError):
        pass
    return time.perf_counter() - _IMPORTED


def video_frames(n_ticks: int, T: float, fps: int, start_s: float = 0.0, end_s: float = math.inf) -> int:
    """Frames of a video of ``n_ticks`` ticks of period ``T`` at ``fps``: one at
    each t = f / fps from ``start_s`` up to the last tick's time or ``end_s``
    (:class:`~mjtrack.record.video.VideoOptions`' window), whichever is first."""
    last = math.floor((n_ticks - 1) * T * fps + 1e-9)
    if end_s < math.inf:
        last = min(last, math.floor((end_s + 1e-9) * fps))
    return max(0, last - math.ceil((start_s - 1e-9) * fps) + 1)


def _secs(x: float) -> str:
    return f"{sig(x, 3)} s"


#: A loop that spent this long compiling kernels says so beside its time, s.
COMPILE_NOTE_S = 0.5


def times_line(sim_s: float, loop_s: float | None, command_s: float, compile_s: float | None = None) -> str:
    """``loop 0.110 s (550x real time), whole command 1.90 s (32x)``: the loop's
    and the whole command's wall time, each with its real-time factor
    (simulated / wall, two significant digits); and how much of the loop was
    ``compile_s``, numba compiling the large-team kernels, where it was long."""
    parts = []
    if loop_s is not None and loop_s > 0:
        jit = ""
        if compile_s is not None and compile_s >= COMPILE_NOTE_S:
            jit = f", {_secs(compile_s)} of it compiling the large-team kernels, which later runs load from the cache"
        parts.append(f"loop {_secs(loop_s)} ({sig(sim_s / loop_s)}x real time{jit})")
    parts.append(f"whole command {_secs(command_s)} ({sig(sim_s / command_s)}x real time)")
    return ", ".join(parts)


class RunProgress:
    """A simulation consumer that draws the run's progress bar.

    The position is simulated time, s: how far the loop has got or, with a
    video, how far the encoder has got (the slower of the two), so the bar
    keeps moving while the video's last frames are rendered after the loop.
    Feed frames with :meth:`on_frame` (from any thread); :meth:`close` ends
    the bar (the command calls it once the recorders have finished).

    Args:
        desc: the bar's label. sim_time_s: the run's simulated time, s.
        fps: the video's frame rate, or None without a video. mode: see
        :func:`mjtrack.progress.progress_mode`.
    """

    def __init__(self, desc: str, sim_time_s: float, fps: int | None = None, mode: str | None = None):
        self.sim_time_s, self.fps = float(sim_time_s), fps
        self.sim_t = 0.0
        self.frames: int | None = 0 if fps else None
        self.n_frames = 1
        self.bar = Progress(desc, self.sim_time_s, counts=self._counts, mode=mode)
        self.bar.update(note="starting")
        compiling.listeners.append(self._compiling)  # (a machine's first large run: tens of seconds)

    def _compiling(self, kernel: str | None) -> None:
        """Say what the bar waits for while numba compiles a kernel (None: done)."""
        self.bar.update(note="" if kernel is None else "compiling the large-team kernels (a machine's first run)")

    def _counts(self, done: float, total: float) -> str:
        if self.frames is None:
            return f"{self.sim_t:.1f}/{total:.1f} s sim"
        return f"sim {self.sim_t:.1f}/{total:.1f} s, video {self.frames}/{self.n_frames} frames"

    def _position(self) -> float:
        if self.frames is None:
            return self.sim_t
        return min(self.sim_t, self.sim_time_s * self.frames / self.n_frames)

    # -- consumer -------------------------------------------------------------
    def start(self, header: Any) -> None:
        self.T = float(header.T)
        if self.fps:  # frames at t = f / fps up to the last tick, t = (n_ticks - 1) T
            self.n_frames = video_frames(header.n_ticks, self.T, self.fps)
        self.bar.update(note="")

    def __call__(self, rec: Any) -> None:
        self.sim_t = rec.t + self.T
        self.bar.update(self._position())

    def finish(self, end: Any) -> None:
        self.sim_t = end.ticks * self.T
        if self.frames is not None and end.completed:
            self.bar.update(self._position(), note="rendering the last frames")
        else:
            self.bar.update(self._position(), note="writing the logs")

    # -- video ----------------------------------------------------------------
    def on_frame(self, frames: int) -> None:
        """``frames`` frames have been encoded (called from the encoder thread)."""
        self.frames = frames
        self.bar.update(self._position())

    def close(self, note: str | None = None) -> None:
        """End the bar: ``note`` says how (default: done, at 100 %)."""
        with contextlib.suppress(ValueError):
            compiling.listeners.remove(self._compiling)
        if note is None:
            self.bar.update(self.sim_time_s)
        self.bar.close(note if note is not None else "done")
