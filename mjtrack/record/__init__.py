"""Recorders: what a run leaves behind for people to open without code.

``run.mcap`` (Foxglove; :mod:`.mcaplog`), ``run.rrd`` (Rerun; :mod:`.rrd`)
and ``run.mp4`` (MuJoCo offscreen rendering; :mod:`.video`). All consume
:class:`~.tick.Tick` s built from the simulation's step records and run in
worker processes, so they never change, and barely slow, the simulation.
"""

from .tick import RunHeader, Tick
from .video import CAMERAS, VideoOptions, VideoRecorder
from .writer import SINKS, RecorderError, Recorders

__all__ = ["Recorders", "RecorderError", "SINKS", "VideoRecorder", "VideoOptions", "CAMERAS", "RunHeader", "Tick"]
