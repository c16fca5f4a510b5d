"""Time spent compiling the large-team kernels, and who wants to hear of it.

numba compiles a kernel (:mod:`mjtrack.core.kernels`) the first time a
machine runs it and caches it on disk; that first run of a large team then
spends tens of seconds in the compiler (measured: a 30 s run of
``swarm1024`` took 49 s instead of 7.5 s, its bar at 0 % for 20 s). The
kernels module reports each compilation here (numba's ``numba:compile``
event: a cache miss, not a load from the cache), so that the loop can say how
much of its time it was (``RunEnd.compile_s``) and a progress display can say
what it waits for. This module imports nothing heavy: a command registers its
listener before it knows whether numba will load at all.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

__all__ = ["listeners", "seconds", "started", "ended"]

#: Called with the kernel's name when a compilation starts and with None when it ends (from the compiling
#: thread; a compilation inside another, of a kernel it calls, is part of the outer one).
listeners: list[Callable[[str | None], None]] = []

_lock = threading.Lock()
_total = 0.0
_depth = 0
_t0 = 0.0


def seconds() -> float:
    """Seconds spent compiling kernels in this process so far (nested compilations counted once)."""
    with _lock:
        return _total + (time.perf_counter() - _t0 if _depth else 0.0)


def started(name: str) -> None:
    """A kernel's compilation started (a kernel that calls another compiles it inside its own)."""
    global _depth, _t0
    with _lock:
        outer = _depth == 0
        if outer:
            _t0 = time.perf_counter()
        _depth += 1
    if outer:
        for f in list(listeners):
            f(name)


def ended() -> None:
    """The innermost compilation under way ended."""
    global _depth, _total
    with _lock:
        if _depth == 0:  # (an end whose start was not heard: a listener registered mid-compilation)
            return
        _depth -= 1
        done = _depth == 0
        if done:
            _total += time.perf_counter() - _t0
    if done:
        for f in list(listeners):
            f(None)
