"""Recorders: what a run leaves behind for people to open without code.

    (TickConsumer, the base of the recorders, is mjtrack.sim.batching's)
    workers.py        Recorders: one forked worker per sink (MCAP, Rerun)
    mcap_writer.py    run.mcap for Foxglove (Foxglove schemas + mjtrack's numeric schemas)
    schemas.py        mjtrack's protobuf schemas, derived from mjtrack.sim.fields.FIELDS
    rerun_writer.py   run.rrd for the Rerun viewer
    events.py         link formed/lost, close pairs, saturation
    frames.py         drawing a video frame: MuJoCo offscreen rendering plus overlays
    video.py          run.mp4: render workers and the encoder (VideoRecorder, render_ticks)

Recorders only consume the loop's records (as copies, in worker processes),
so they never change, and barely slow, the simulation.
"""

from .._lazy import lazy_attributes

__all__ = ["Recorders", "RecorderError", "SINKS", "VideoRecorder", "VideoOptions", "CAMERAS", "TickConsumer"]

__getattr__, __dir__ = lazy_attributes(
    __name__,
    {
        "Recorders": ".workers",
        "RecorderError": ".workers",
        "SINKS": ".workers",
        "VideoRecorder": ".video",
        "VideoOptions": ".video",
        "CAMERAS": ".video",
        "TickConsumer": "..sim.batching",
    },
)
