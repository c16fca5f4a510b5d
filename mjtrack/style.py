"""Colours shared by every view of a run: the MuJoCo scene, the MCAP 3D
scene, Rerun, the video, the live viewer and the figures (RGBA in [0, 1]);
and how every figure is saved (:func:`save_figure`).

UAV i has ``uav_colours(N)[i]`` everywhere: saturated hues spread over the
colour circle except the band around the target's red. Links are
achromatic (white: the initial links G_0, which the controller keeps; grey:
links formed later), so no link is ever mistaken for a UAV, whatever N.
"""

from __future__ import annotations

import colorsys
from pathlib import Path

import numpy as np

__all__ = [
    "literal_text",
    "uav_colours",
    "TARGET_RGBA",
    "INITIAL_LINK_RGBA",
    "OTHER_LINK_RGBA",
    "ESTIMATE_ALPHA",
    "LOST_LINK_RGBA",
    "FAILED_UAV_RGBA",
    "SAFETY_UNRESOLVED_RGBA",
    "UAV_HUES",
    "PANEL_RGBA",
]

TARGET_RGBA = (0.9, 0.15, 0.1, 1.0)  # hue 0.01: red
INITIAL_LINK_RGBA = (0.97, 0.97, 0.97, 0.95)  # links of G_0, which the controller keeps: white, thick
OTHER_LINK_RGBA = (0.45, 0.45, 0.45, 0.8)  # links formed later: grey, thin
ESTIMATE_ALPHA = 0.25  # fill of the 2-sigma ellipses
LOST_LINK_RGBA = (1.0, 0.55, 0.0, 0.95)  # a link whose packet did not get through this tick (faults): orange
FAILED_UAV_RGBA = (0.45, 0.45, 0.45, 1.0)  # a UAV that has failed (faults.uav_failures): grey
SAFETY_UNRESOLVED_RGBA = (1.0, 0.9, 0.0, 1.0)  # a UAV whose safety layer found no command keeping every barrier
PANEL_RGBA = (0.0, 0.0, 0.0, 0.6)  # background of the video's text boxes

#: The hues UAVs take, as (first, last) on the colour circle in [0, 1):
#: everything but +-0.1 around the target's red.
UAV_HUES = (0.1, 0.9)


def uav_colours(n: int) -> np.ndarray:
    """Distinct RGBA colours for n UAVs, (n, 4): evenly spaced hues within
    :data:`UAV_HUES` (UAV 0 blue), saturation 0.75, value 0.95."""
    lo, hi = UAV_HUES
    frac = (0.6 + np.arange(n) / max(n, 1)) % 1.0  # UAV 0 at 0.6 of the band: blue
    hues = lo + (hi - lo) * frac
    return np.array([[*colorsys.hsv_to_rgb(h, 0.75, 0.95), 1.0] for h in hues]).reshape(n, 4)


def literal_text(fig) -> None:
    """Show as written every text of the matplotlib figure ``fig`` that is not
    valid mathtext: a name the user gave (a scenario, a variant, a folder) with a
    ``$`` in it would otherwise stop the figure from drawing (matplotlib reads
    ``$...$`` as TeX). The figures' own labels keep their mathtext. Call before saving."""
    from matplotlib.mathtext import MathTextParser
    from matplotlib.text import Text

    parser = MathTextParser("path")
    for t in fig.findobj(Text):
        s = t.get_text()
        if "$" in s and t.get_parse_math():
            try:
                parser.parse(s)
            except ValueError:
                t.set_parse_math(False)


def save_figure(fig, path: Path, about: str, dpi: int = 120, close: bool = True) -> Path:
    """Save the matplotlib figure ``fig`` to ``path`` (its suffix, ``.png`` or
    ``.svg``, is the format), atomically (see :mod:`mjtrack.files`), and close it
    (unless ``close`` is False: the same figure saved again in another format).

    ``about`` (what produced it: the scenario, its SHA-256, the seed, the
    versions) goes into the file's own metadata (PNG text chunks, SVG's
    description), so a figure copied on its own still says what it shows. An
    SVG has no date and fixed element ids: the same run gives the same bytes."""
    import matplotlib
    import matplotlib.pyplot as plt

    from . import __version__
    from .files import atomic_output

    literal_text(fig)
    fmt = path.suffix.lstrip(".").lower() or "png"
    software = f"mjtrack {__version__} (matplotlib {matplotlib.__version__})"
    meta: dict[str, str | None] = {"Description": about, "Software": software}  # (PNG text chunks)
    if fmt == "svg":  # (its Dublin Core fields; no date: the same run, the same bytes)
        meta = {"Description": about, "Creator": software, "Date": None}
    with atomic_output(path) as tmp, matplotlib.rc_context({"svg.hashsalt": "mjtrack"}):
        fig.savefig(tmp, dpi=dpi, format=fmt, metadata=meta)
    if close:
        plt.close(fig)
    return path
