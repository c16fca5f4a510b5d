"""System programs the tests drive (Xvfb, xdotool, Chromium), installed with
apt-get where they are missing (CI runs as root on Debian), and a virtual
display for the viewer tests."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

#: program -> the Debian package that has it.
PACKAGES = {"Xvfb": "xvfb", "xdotool": "xdotool", "chromium": "chromium"}
_updated = False


def need(*programs: str) -> dict[str, str]:
    """Paths of ``programs``, installing their Debian packages with apt-get
    when missing; fails (not skips) when they cannot be had."""
    global _updated
    missing = [p for p in programs if shutil.which(p) is None]
    if missing:
        pkgs = sorted({PACKAGES[p] for p in missing})
        if shutil.which("apt-get") is None or os.geteuid() != 0:
            pytest.fail(f"{', '.join(missing)} missing: install the Debian packages {' '.join(pkgs)} (apt-get as root)")
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        cmd = ["apt-get", "install", "-y", "--no-install-recommends", *pkgs]
        if subprocess.run(cmd, env=env, capture_output=True).returncode != 0 and not _updated:
            subprocess.run(["apt-get", "update"], env=env, capture_output=True)
            _updated = True
            out = subprocess.run(cmd, env=env, capture_output=True, text=True)
            if out.returncode != 0:
                pytest.fail(f"apt-get install {' '.join(pkgs)} failed: {out.stderr.strip()[-500:]}")
    paths = {p: shutil.which(p) for p in programs}
    still = [p for p, path in paths.items() if path is None]
    if still:
        pytest.fail(f"{', '.join(still)} still missing after apt-get install")
    return {p: str(path) for p, path in paths.items()}


class VirtualDisplay:
    """An Xvfb server (``width`` x ``height`` x 24) on a free display number."""

    def __init__(self, width: int = 1280, height: int = 800):
        xvfb = need("Xvfb")["Xvfb"]
        self.size = (width, height)
        r, w = os.pipe()
        self.proc = subprocess.Popen(
            [xvfb, "-displayfd", str(w), "-screen", "0", f"{width}x{height}x24", "-nolisten", "tcp"],
            pass_fds=[w],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(w)
        with os.fdopen(r) as f:
            number = f.readline().strip()
        if not number:
            self.proc.kill()
            pytest.fail("Xvfb did not start")
        self.name = f":{number}"

    def env(self) -> dict[str, str]:
        return dict(os.environ, DISPLAY=self.name)

    def grab(self):
        """The whole screen as an (H, W, 3) uint8 array."""
        import numpy as np
        from PIL import ImageGrab

        return np.asarray(ImageGrab.grab(xdisplay=self.name).convert("RGB"))

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def wait_for_line(path: Path, text: str, seconds: float, proc: subprocess.Popen | None = None) -> str:
    """Wait until a line containing ``text`` appears in the file ``path``; returns it."""
    deadline = time.time() + seconds
    while time.time() < deadline:
        if path.exists():
            for line in path.read_text(errors="replace").splitlines():
                if text in line:
                    return line
        if proc is not None and proc.poll() is not None:
            break
        time.sleep(0.05)
    got = path.read_text(errors="replace") if path.exists() else "(nothing)"
    pytest.fail(f"no line with {text!r} within {seconds} s in {path.name}: {got[-2000:]}")
