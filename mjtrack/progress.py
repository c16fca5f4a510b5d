"""Progress on stderr for everything that takes more than a moment.

One :class:`Progress` is one task with a known total (simulated seconds,
frames, runs). How it shows depends on where stderr goes:

* a terminal (``bar``): one line redrawn in place at least every
  :data:`REFRESH_S` seconds from the moment it is created, so it moves (the
  elapsed time) even while the work waits for something, and left on screen
  when it closes;
* anything else (``lines``: a pipe, a log file, CI): one plain line every
  :data:`LINE_EVERY_S` seconds (none for a task that ends sooner, so short
  commands stay quiet), and a last one at the end if any was printed;
* ``off``: nothing.

``MJTRACK_PROGRESS=bar|lines|off`` overrides the choice and
``MJTRACK_PROGRESS_EVERY=SECONDS`` the line interval (both used by the
tests). The work updates the progress from any thread; drawing happens under
a lock, which a fork waits for (so a forked worker never inherits a stream
caught mid-write), and a forked child draws nothing.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import threading
import time
import warnings
from collections.abc import Callable
from typing import IO

__all__ = [
    "Progress",
    "ProgressSettingWarning",
    "progress_mode",
    "line_interval",
    "sig",
    "duration",
    "active",
    "print_line",
    "MODES",
]

MODES = ("bar", "lines", "off")
REFRESH_S = 0.2  # bar: redraw interval, s
LINE_EVERY_S = 10.0  # lines: interval between two lines, s

_active: list[Progress] = []  # open progress displays, most recent last


def _before_fork() -> None:
    # A fork (the recorders' workers, a sweep's pool) must not copy a stream lock held
    # mid-write by a drawing thread: hold every display's lock across the fork.
    for p in list(_active):
        p._lock.acquire()


def _after_fork_in_parent() -> None:
    for p in list(_active):
        p._lock.release()


def _after_fork_in_child() -> None:
    # The child has no drawing thread; it must not draw either.
    for p in list(_active):
        p._lock = threading.RLock()
        p._closed.set()
        p.mode = "off"
    _active.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(before=_before_fork, after_in_parent=_after_fork_in_parent, after_in_child=_after_fork_in_child)


class ProgressSettingWarning(UserWarning):
    """A progress setting in the environment that is not understood (then not used)."""


_warned: set[str] = set()  # the settings warned of (once a process: a command may show several progresses)


def _warn_once(msg: str) -> None:
    if msg not in _warned:
        _warned.add(msg)
        warnings.warn(msg, ProgressSettingWarning, stacklevel=4)


def line_interval() -> float:
    """Seconds between two lines in ``lines`` mode: ``MJTRACK_PROGRESS_EVERY`` if
    it is a number of seconds > 0, else :data:`LINE_EVERY_S` (with a warning if it
    is set to anything else: 0 would print a line on every update)."""
    env = os.environ.get("MJTRACK_PROGRESS_EVERY", "").strip()
    if not env:
        return LINE_EVERY_S
    try:
        every = float(env)
    except ValueError:
        every = math.nan
    if not (math.isfinite(every) and every > 0):
        _warn_once(f"MJTRACK_PROGRESS_EVERY={env!r} is not a number of seconds > 0: a line every {LINE_EVERY_S:g} s")
        return LINE_EVERY_S
    return every


def progress_mode(wanted: bool = True, stream: IO[str] | None = None) -> str:
    """``bar``, ``lines`` or ``off`` for a command: ``off`` unless ``wanted``
    (``--no-progress``), else ``MJTRACK_PROGRESS`` if set, else ``bar`` on a
    terminal and ``lines`` elsewhere."""
    if not wanted:
        return "off"
    env = os.environ.get("MJTRACK_PROGRESS", "").strip().lower()
    if env in MODES:
        return env
    if env:
        _warn_once(f"MJTRACK_PROGRESS={env!r} is not one of {', '.join(MODES)}: ignored")
    stream = stream or sys.stderr
    try:
        return "bar" if stream.isatty() else "lines"
    except (AttributeError, ValueError):
        return "lines"


def sig(x: float, digits: int = 2) -> str:
    """``x`` rounded to ``digits`` significant digits, without an exponent:
    1.434 -> '1.4', 584 -> '580', 0.0456 -> '0.046', 1e5 -> '100000'."""
    if not math.isfinite(x):
        return str(x)
    if x == 0:
        return "0"
    d = digits - 1 - math.floor(math.log10(abs(x)))
    r = round(x, d)
    if r != 0 and math.floor(math.log10(abs(r))) != math.floor(math.log10(abs(x))):  # 9.96 -> 10: one digit fewer
        d -= 1
        r = round(x, d)
    return f"{r:.{max(d, 0)}f}"


def duration(s: float) -> str:
    """Seconds as ``0:07``, ``12:04`` or ``1:02:03``."""
    if not math.isfinite(s) or s < 0:
        return "?"
    s = round(s)
    h, rest = divmod(s, 3600)
    m, sec = divmod(rest, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def active() -> Progress | None:
    """The progress display open now (the innermost), if any."""
    return _active[-1] if _active else None


def print_line(text: str, stream: IO[str] | None = None) -> None:
    """Print a whole line on stderr above the open progress bar (if any), so
    a warning does not land in the middle of the bar."""
    p = active()
    if p is not None:
        p.write(text)
    else:
        s = stream or sys.stderr
        s.write(text + "\n")
        s.flush()


class Progress:
    """A task's progress: ``update(done)`` as it goes, ``close()`` at the end.

    Args:
        desc: what is being done, e.g. ``paper_example1 [mujoco]``.
        total: the amount of work, in the unit of ``done`` (> 0).
        counts: formats the position, ``counts(done, total) -> str``
            (default ``"12/60"``).
        mode: ``bar``, ``lines`` or ``off`` (default :func:`progress_mode`).
        stream: where to draw (default stderr).
        every: seconds between two lines in ``lines`` mode (default
            ``MJTRACK_PROGRESS_EVERY`` or :data:`LINE_EVERY_S`).

    The line is ``desc  37% |####......| counts, note  0:05 elapsed, ~0:09 left``;
    ``note`` is set with ``update(note=...)`` (e.g. ``"starting"`` or
    ``"1 failed"``). The time left is extrapolated from the rate since the
    first update that moved (start-up time does not count in the rate).
    """

    def __init__(
        self,
        desc: str,
        total: float,
        counts: Callable[[float, float], str] | None = None,
        mode: str | None = None,
        stream: IO[str] | None = None,
        every: float | None = None,
    ):
        self.desc, self.total = desc, float(total) if total and total > 0 else 1.0
        self.counts = counts or (lambda done, total: f"{done:g}/{total:g}")
        self.stream = stream or sys.stderr
        self.mode = mode or progress_mode(True, self.stream)
        self.every = float(every) if every is not None else line_interval()
        self.done, self.note = 0.0, ""
        self.t0 = time.perf_counter()
        self._first: tuple[float, float] | None = None  # (time, done) of the first update that moved
        self._lock = threading.RLock()
        self._printed = False  # lines mode: a line has been printed
        self._last_line = self.t0
        self._width = 0  # bar mode: length of the drawn line
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        if self.mode != "off":
            _active.append(self)
            if self.mode == "bar":
                self._draw()
            self._thread = threading.Thread(target=self._tick, name="mjtrack-progress", daemon=True)
            self._thread.start()

    # -- the work's side -----------------------------------------------------
    def update(self, done: float | None = None, note: str | None = None) -> None:
        """Set the position (absolute, in the unit of ``total``) and/or the note."""
        with self._lock:
            if done is not None:
                done = min(float(done), self.total)
                if self._first is None and done > self.done:
                    self._first = (time.perf_counter(), self.done)
                self.done = done
            if note is not None and note != self.note:
                self.note = note
                if self.mode == "bar" and not self._closed.is_set():
                    self._draw()  # a new step shows at once

    def write(self, text: str) -> None:
        """Print a line of text above the bar (or between lines)."""
        with self._lock:
            if self.mode == "bar" and self._width:
                self.stream.write("\r\x1b[K")
            self.stream.write(text + "\n")
            if self.mode == "bar" and not self._closed.is_set():
                self._draw()
            self.stream.flush()

    def close(self, note: str | None = None) -> None:
        """Draw the final state (and leave it on screen) and stop redrawing."""
        if self._closed.is_set():
            return
        with self._lock:
            if note is not None:
                self.note = note
            self._closed.set()
            if self.mode == "bar":
                self._draw()
                self.stream.write("\n")
                self.stream.flush()
            elif self.mode == "lines" and (self._printed or time.perf_counter() - self.t0 >= self.every):
                self._line()  # (the last state, once it is time for a line: the drawing thread may not have had one)
            if self in _active:
                _active.remove(self)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- drawing ------------------------------------------------------------------
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def left(self) -> float:
        """Estimated seconds left (NaN before the work has moved)."""
        if self._first is None:
            return float("nan")
        t1, d1 = self._first
        rate = (self.done - d1) / max(time.perf_counter() - t1, 1e-9)
        return (self.total - self.done) / rate if rate > 0 else float("nan")

    def text(self, bar_width: int | None = None) -> str:
        """The progress as one line (with a bar of ``bar_width`` characters, if given)."""
        frac = min(max(self.done / self.total, 0.0), 1.0)
        parts = [self.desc, f"{100 * frac:3.0f}%"]
        if bar_width:
            full = int(frac * bar_width)
            parts.append("|" + "#" * full + "." * (bar_width - full) + "|")
        what = self.counts(self.done, self.total)
        parts.append(f"{what}, {self.note}" if self.note else what)
        times = f"{duration(self.elapsed())} elapsed"
        left = self.left()
        if frac < 1 and math.isfinite(left):
            times += f", ~{duration(left)} left"
        parts.append(times)
        return "  ".join(parts)

    def _draw(self) -> None:
        cols = shutil.get_terminal_size((100, 24)).columns - 1
        plain = self.text()
        bar = max(0, min(30, cols - len(plain) - 4))
        line = self.text(bar if bar >= 8 else None)[:cols]
        self.stream.write("\r" + line + "\x1b[K")
        self.stream.flush()
        self._width = len(line)

    def _line(self) -> None:
        self.stream.write(f"progress: {self.text()}\n")
        self.stream.flush()
        self._printed = True
        self._last_line = time.perf_counter()

    def _tick(self) -> None:
        step = REFRESH_S if self.mode == "bar" else min(self.every, 1.0)
        while not self._closed.wait(step):
            with self._lock:
                if self._closed.is_set():
                    return
                if self.mode == "bar":
                    self._draw()
                elif time.perf_counter() - self._last_line >= self.every:
                    self._line()
