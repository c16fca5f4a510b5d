"""What produced a run: the versions of mjtrack and of the libraries that
shape its numbers, recorded in every output."""

from __future__ import annotations

import atexit
import functools
import importlib.metadata as md
import platform
import subprocess
import sys
from pathlib import Path

__all__ = ["versions"]


def versions() -> dict[str, str]:
    """Versions of mjtrack and the libraries that shape its numbers, and the
    git revision of a source checkout (a copy; looked up once per process:
    the git calls cost tens of milliseconds)."""
    return dict(_versions())


def _dist_version(module: str, *names: str) -> str:
    """The version of an imported ``module`` (its ``__version__``: the loop has
    imported them all, and reading the installed metadata costs 13 ms cold),
    else of the first installed distribution of ``names``."""
    v = getattr(sys.modules.get(module), "__version__", None)
    if isinstance(v, str):
        return v
    for name in names:
        try:
            return md.version(name)
        except md.PackageNotFoundError:
            continue
    return "unknown"


def prefetch() -> None:
    """Start the git lookup in the background now (a command calls this first
    thing, so the subprocess overlaps its imports and set-up)."""
    global _git
    if _git is None:
        _git = _start_git()
        if _git is not None:  # (a command that fails before it writes anything still reaps it)
            atexit.register(_reap, _git)


def _reap(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.communicate()


def _start_git() -> subprocess.Popen[str] | None:
    here = Path(__file__).resolve().parent
    try:  # one git call: the short hash, "-dirty" if tracked files changed (a source checkout only)
        return subprocess.Popen(
            ["git", "describe", "--always", "--dirty", "--abbrev=7", "--match=^$"],
            cwd=here,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
    except OSError:
        return None


_git: subprocess.Popen[str] | None = None


@functools.lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    from .. import __version__

    out = {
        "python": platform.python_version(),
        "mjtrack": __version__,
        "numpy": _dist_version("numpy", "numpy"),
        "scipy": _dist_version("scipy", "scipy"),
        "mujoco": _dist_version("mujoco", "mujoco", "mujoco-core"),
    }
    proc = _git or _start_git()
    if proc is not None:
        try:
            rev, _ = proc.communicate(timeout=5)
            if proc.returncode == 0 and rev.strip():
                out["git_revision"] = rev.strip()
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
    return out
