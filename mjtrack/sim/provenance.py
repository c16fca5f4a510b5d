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


def _reap(procs: tuple[subprocess.Popen[str], ...]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


def _start_git() -> tuple[subprocess.Popen[str], ...] | None:
    """Two git calls side by side: the short hash, "-dirty" if tracked files
    changed; and the package's untracked files (a new module not yet added
    runs too, and ``describe --dirty`` does not count it). Only the checkout
    the package sits at the top of: ``GIT_CEILING_DIRECTORIES`` stops git at
    its parent folder, so an installed copy inside some other repository (a
    project's .venv) does not record that repository's revision."""
    import os

    here = Path(__file__).resolve().parent.parent  # the mjtrack package
    # GIT_OPTIONAL_LOCKS=0: status and describe otherwise refresh the index under .git/index.lock, and a
    # command that ends first kills them (see _reap): the lock was left behind, and the user's next
    # ``git commit`` in that checkout failed ("Unable to create .git/index.lock: File exists").
    env = {**os.environ, "GIT_CEILING_DIRECTORIES": str(here.parent.parent), "GIT_OPTIONAL_LOCKS": "0"}
    calls = (
        ["git", "describe", "--always", "--dirty", "--abbrev=7", "--match=^$"],
        ["git", "status", "--porcelain", "--untracked-files=normal", "--", "."],
    )
    try:
        return tuple(
            subprocess.Popen(c, cwd=here, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
            for c in calls
        )
    except OSError:
        return None


_git: tuple[subprocess.Popen[str], ...] | None = None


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
    procs = _git or _start_git()
    if procs is not None:
        try:
            (rev, _), (status, _) = (p.communicate(timeout=5) for p in procs)
            rev = rev.strip()
            if procs[0].returncode == 0 and rev:
                untracked = procs[1].returncode == 0 and any(ln.startswith("??") for ln in status.splitlines())
                out["git_revision"] = rev + "-dirty" if untracked and not rev.endswith("-dirty") else rev
        except subprocess.TimeoutExpired:
            _reap(procs)
    return out
