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

__all__ = ["versions", "about"]


def versions() -> dict[str, str]:
    """Versions of mjtrack and the libraries that shape its numbers, and the
    git revision of a source checkout (a copy; looked up once per process:
    the git calls cost tens of milliseconds)."""
    return dict(_versions())


def about(name: str, sha256: str, details: str, recorded: dict[str, str] | None = None) -> str:
    """One line of what produced an output that has no header of its own (a
    figure's metadata): the scenario's name and SHA-256 (:meth:`.Scenario.sha256`),
    ``details`` (seed, plant, a sweep's grid) and the versions (``recorded``:
    those a log recorded; None: this process's)."""
    v = versions() if recorded is None else recorded
    libs = ", ".join(f"{k} {v[k]}" for k in ("mujoco", "numpy", "scipy", "numba") if k in v)
    git = f" (git {v['git_revision']})" if "git_revision" in v else ""
    return f"{name} (scenario sha256 {sha256}), {details}; mjtrack {v.get('mjtrack', '?')}{git}, {libs}"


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
    """Two read-only git calls side by side: the package's path in its
    checkout and the short hash (``rev-parse``); and the checkout's status,
    "-dirty" for a tracked file changed anywhere or an untracked one in the
    package (a new module not yet added runs too). Only the checkout the
    package sits at the top of: ``GIT_CEILING_DIRECTORIES`` stops git at its
    parent folder, so an installed copy inside some other repository (a
    project's .venv) does not record that repository's revision.

    Neither writes the index. ``git describe --dirty`` did, refreshing it
    under .git/index.lock (``GIT_OPTIONAL_LOCKS=0`` does not stop describe,
    only status), and a command that ended first killed it (see _reap): the
    lock stayed, and the user's next ``git commit`` in that checkout failed
    ("Unable to create .git/index.lock: File exists")."""
    import os

    here = Path(__file__).resolve().parent.parent  # the mjtrack package
    env = {**os.environ, "GIT_CEILING_DIRECTORIES": str(here.parent.parent), "GIT_OPTIONAL_LOCKS": "0"}
    calls = (
        ["git", "rev-parse", "--show-prefix", "--short=7", "HEAD"],
        ["git", "status", "--porcelain", "--untracked-files=normal"],
    )
    try:
        return tuple(
            subprocess.Popen(c, cwd=here, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
            for c in calls
        )
    except OSError:
        return None


def _revision(rev_parse: str, status: str) -> str | None:
    """The short hash, with "-dirty" as :func:`_start_git` says, from its two
    outputs (``rev-parse --show-prefix --short HEAD``: the package's path in
    the checkout, then the hash; ``status --porcelain``: paths from the
    checkout's root)."""
    lines = rev_parse.split("\n")
    if len(lines) < 2 or not lines[1].strip():
        return None
    prefix, rev = lines[0].strip(), lines[1].strip()
    entries = [ln for ln in status.splitlines() if len(ln) > 3]
    changed = any(not ln.startswith("??") for ln in entries)
    new = any(ln.startswith("?? ") and ln[3:].strip('"').startswith(prefix) for ln in entries)
    return rev + "-dirty" if changed or new else rev


_git: tuple[subprocess.Popen[str], ...] | None = None


def _cpu() -> str:
    """The processor's model name (Linux's /proc/cpuinfo; else what ``platform`` knows)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


@functools.lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    from .. import __version__

    out = {
        "python": platform.python_version(),
        "mjtrack": __version__,
        "numpy": _dist_version("numpy", "numpy"),
        "scipy": _dist_version("scipy", "scipy"),
        "mujoco": _dist_version("mujoco", "mujoco", "mujoco-core"),
        # the compiled kernels of large teams (their sums may be reordered for the CPU they were compiled on)
        "numba": _dist_version("numba", "numba"),
        "llvmlite": _dist_version("llvmlite", "llvmlite"),
        "platform": f"{platform.system()} {platform.machine()}",
        "cpu": _cpu(),
    }
    procs = _git or _start_git()
    if procs is not None:
        try:
            (rev_parse, _), (status, _) = (p.communicate(timeout=5) for p in procs)
            if procs[0].returncode == 0 and procs[1].returncode == 0:
                revision = _revision(rev_parse, status)
                if revision:
                    out["git_revision"] = revision
        except subprocess.TimeoutExpired:
            _reap(procs)
    return out
