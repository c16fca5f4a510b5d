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
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["partial_path", "atomic_output", "atomic_write", "json_safe", "to_json"]


def partial_path(path: str | Path) -> Path:
    """Where ``path`` is written before it is complete: ``NAME.partial``."""
    p = Path(path)
    return p.with_name(p.name + ".partial")


@contextlib.contextmanager
def atomic_output(path: str | Path, tmp: str | Path | None = None) -> Iterator[Path]:
    """Yield the temporary path to write ``path`` through (``tmp``, default
    :func:`partial_path`); on success rename it into place, on an exception
    remove it (nothing half-written remains)."""
    final = Path(path)
    tmp = partial_path(final) if tmp is None else Path(tmp)
    try:
        yield tmp
        os.replace(tmp, final)
    except OSError as e:  # (a full disk, a read-only directory): name the file meant, not its .partial,
        # unless the .partial itself is what is in the way (a directory of that name)
        where = tmp if tmp.is_dir() else final
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OSError(e.errno, e.strerror or str(e), str(where)) from e
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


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
