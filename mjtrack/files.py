"""Writing outputs safely: atomic files and JSON-safe numbers.

Every file mjtrack writes goes first to ``NAME.partial`` beside its final
name and is renamed into place when whole (``os.replace`` is atomic within
one filesystem). So a file under its final name is complete; a ``.partial``
one is either being written, or was left by a run that was killed (the
recorders' logs stay readable up to their last flushed chunk).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "as_path",
    "partial_path",
    "atomic_output",
    "atomic_outputs",
    "atomic_write",
    "json_safe",
    "to_json",
    "STOP_SIGNALS",
    "stop_signals_held",
    "RECOVERED_BY",
]

#: The MCAP header's ``library`` of a log rebuilt by ``mjtrack recover`` (the only copy of a killed run).
RECOVERED_BY = "mjtrack recover"

#: The signals a run stops on between ticks (see :func:`mjtrack.sim.loop.deferred_stop_signals`).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def as_path(path: object, what: str) -> Path:
    """``path`` (a str or os.PathLike) as a Path; anything else is a one-line
    TypeError naming ``what`` (the API's argument), not pathlib's own."""
    if isinstance(path, str | os.PathLike):
        return Path(path)
    raise TypeError(f"{what}: a file's path (a str or os.PathLike), got {type(path).__name__}")


def partial_path(path: str | Path) -> Path:
    """Where ``path`` is written before it is complete: ``NAME.partial``."""
    p = Path(path)
    return p.with_name(p.name + ".partial")


@contextlib.contextmanager
def stop_signals_held() -> Iterator[None]:
    """Hold :data:`STOP_SIGNALS` back while the block runs (they are delivered
    after it), where the main thread can; elsewhere nothing (a block that must
    not be cut short, such as stopping a sweep's workers)."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, set(STOP_SIGNALS))
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def atomic_outputs(paths: list[Path], tmps: list[Path] | None = None) -> Iterator[list[Path]]:
    """Yield the temporary paths to write ``paths`` through (``tmps``, default
    each one's :func:`partial_path`); on success rename them all into place,
    together at the end (several: with the stop signals held for the
    microseconds the renames take, so a set is replaced whole or not at all);
    on an exception remove them (nothing half-written remains). A write error
    names the file meant, not its .partial, unless the .partial itself is what
    is in the way (a directory of that name)."""
    finals = [Path(p) for p in paths]
    temps = [partial_path(f) for f in finals] if tmps is None else [Path(t) for t in tmps]
    try:
        yield temps
        if len(finals) > 1:  # (a set's renames together; one rename is atomic already)
            with stop_signals_held():
                for tmp, final in zip(temps, finals):
                    os.replace(tmp, final)
        else:
            for tmp, final in zip(temps, finals):
                os.replace(tmp, final)
    except OSError as e:  # (a full disk, a read-only directory)
        # the file it hit: the one the error names, else the last one begun (they are written in turn)
        named = [k for k, t in enumerate(temps) if str(t) == e.filename]
        begun = [k for k, t in enumerate(temps) if t.exists()]
        k = (named or begun or [0])[-1]
        where = temps[k] if temps[k].is_dir() else finals[k]
        for tmp in temps:
            with contextlib.suppress(OSError):
                tmp.unlink()
        raise OSError(e.errno, e.strerror or str(e), str(where)) from e
    except BaseException:
        for tmp in temps:
            with contextlib.suppress(OSError):
                tmp.unlink()
        raise


@contextlib.contextmanager
def atomic_output(path: str | Path, tmp: str | Path | None = None) -> Iterator[Path]:
    """:func:`atomic_outputs` of one file: yield the temporary path to write
    ``path`` through (``tmp``, default :func:`partial_path`)."""
    with atomic_outputs([Path(path)], None if tmp is None else [Path(tmp)]) as (t,):
        yield t


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` atomically; returns the path."""
    with atomic_output(path) as tmp:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data, encoding="utf-8")
    return Path(path)


def json_safe(v: Any) -> Any:
    """``v`` with numpy scalars and arrays made plain Python and non-finite
    floats made None (JSON has no NaN or infinity), recursively."""
    if isinstance(v, dict):
        return {str(k): json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, np.ndarray):
        return json_safe(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def to_json(obj: Any) -> str:
    """``obj`` as indented JSON text (see :func:`json_safe`), ending in a newline."""
    return json.dumps(json_safe(obj), indent=2) + "\n"
