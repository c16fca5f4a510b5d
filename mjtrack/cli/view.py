"""``mjtrack view``: watch a run live in MuJoCo's viewer, or replay a log in it."""

import math
from pathlib import Path
from typing import Annotated, Any

import typer

from .common import ProgressOpt, SetOpt, app, fail, file_path, load, progress_mode, warn

__all__ = ["view"]


@app.command(short_help="Watch a run live in MuJoCo's viewer, or replay a log.")
def view(
    source: Annotated[
        Path,
        typer.Argument(
            help="A scenario TOML (run live) or a run.mcap written by mjtrack run (replayed).",
            show_default=False,
            metavar="SCENARIO|RUN.mcap",
            parser=file_path,
        ),
    ],
    set_: SetOpt = None,
    duration: Annotated[
        float | None,
        typer.Option(
            metavar="SECONDS",
            help="Simulated time in seconds (a scenario; overrides run.duration_s).",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[
        int | None, typer.Option(metavar="N", help="Random seed (a scenario; overrides run.seed).", show_default=False)
    ] = None,
    plant: Annotated[str, typer.Option(metavar="NAME", help="Plant for a scenario: mujoco or kinematic.")] = "mujoco",
    speed: Annotated[
        float,
        typer.Option(
            metavar="X", help="Simulated seconds per wall-clock second (the keys - and = halve and double it)."
        ),
    ] = 1.0,
    camera: Annotated[
        str,
        typer.Option(
            metavar="NAME",
            help="Camera to start with: overview, group (chase view), topdown or target (down on the target and "
            "the estimates); it follows the team.",
        ),
    ] = "overview",
    pause_at: Annotated[
        float | None,
        typer.Option(metavar="SECONDS", help="Pause when the run reaches this time, s.", show_default=False),
    ] = None,
    close_at_end: Annotated[
        bool, typer.Option("--close-at-end", help="Close the window when the run ends (default: keep it open).")
    ] = False,
    progress: ProgressOpt = True,
) -> None:
    """Watch a run in MuJoCo's interactive viewer: live from a scenario, or replayed from a log.

    Shows what the video shows (links, trails, estimates and their 2-sigma
    ellipses, UAV numbers, the target, a scale bar, the status and a legend),
    paced in real time times --speed. Keys: Space pause/resume, Right one tick
    forward, - and = slower and faster, F follow the team again after moving
    the camera with the mouse. Needs a display (a desktop, ssh -X, or xvfb-run).
    """
    from ..progress import Progress
    from ..record.video import CAMERAS
    from ..sim.plants import PLANTS
    from ..viewer import ViewerError, ViewOptions, check_display, view_ticks

    if camera not in CAMERAS:
        fail(f"--camera: unknown camera {camera!r}, choose one of: {', '.join(CAMERAS)}")
    if not 1 / 64 <= speed <= 64:
        fail(f"--speed: {speed:g} must be within 1/64..64")
    if pause_at is not None and not (pause_at >= 0 and math.isfinite(pause_at)):
        fail(f"--pause-at: must be a time >= 0 s, got {pause_at:g}")
    is_log = source.name.lower().endswith((".mcap", ".mcap.partial"))
    if is_log and (set_ or duration is not None or seed is not None or plant != "mujoco"):
        fail("--set, --duration, --seed and --plant: only with a scenario (a log replays what ran)")
    if plant not in PLANTS:
        fail(f"--plant: unknown plant {plant!r}, choose one of: {', '.join(PLANTS)}")
    header, ticks, what = _log(source) if is_log else _live(source, set_, duration, seed, plant)
    try:
        check_display()
    except ViewerError as e:
        fail(f"view: {e}")
    last = (header.n_ticks - 1) * header.T  # the last tick's time, s
    if pause_at is not None and pause_at > last + 1e-9:
        warn(f"--pause-at {pause_at:g} s is past the run's last tick ({last:.1f} s): it will not pause")
    bar = Progress(f"view {what}", last, counts=lambda d, t: f"t = {d:.1f}/{t:.1f} s", mode=progress_mode(progress))
    opts = ViewOptions(speed=speed, camera=camera, pause_at=pause_at, close_at_end=close_at_end)
    try:
        shown, ended = view_ticks(header, ticks, opts, say=bar.write, on_time=lambda t, note: bar.update(t, note))
    except ViewerError as e:  # (e.g. a log with no complete tick)
        bar.close("failed")
        fail(f"{source}: {e}")
    except BaseException as e:
        bar.close("stopped")
        _fail_run(e, source)
        raise
    if ended and is_log and shown < last - 1e-6:  # a log cut short: the run as planned was longer than what it holds
        bar.total = max(shown, 1e-9)
        bar.update(shown)
        bar.close("done")
        typer.echo(f"{what}: shown up to t = {shown:.1f} s, where the log ends (cut short; {last:.1f} s were planned)")
        return
    bar.close("done" if ended else "window closed")
    typer.echo(f"{what}: shown up to t = {shown:.1f} s of {last:.1f} s")


def _live(source: Path, set_: list[str] | None, duration: float | None, seed: int | None, plant: str) -> Any:
    from ..sim.loop import Simulation
    from ..viewer import live_ticks

    s = load(source, set_, duration, seed)
    sim = Simulation(s, plant)
    parts = sim.build()
    return parts.header, live_ticks(sim, parts), f"{s.run.name} [{plant}, seed {sim.seed}, live]"


def _log(source: Path) -> Any:
    import dataclasses
    import warnings

    from ..analysis.logs import LogError, iter_ticks, read_end, read_header

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            header = read_header(source)
        except LogError as e:
            fail(str(e))
        try:
            end = read_end(source)
        except LogError:  # (a log cut short has no end record: the run as planned, and the reader warns below)
            end = None
    for w in caught:
        warn(str(w.message))
    if end is not None and 0 < end.ticks < header.n_ticks:  # a run stopped early: its own length, as render does
        header = dataclasses.replace(header, n_ticks=end.ticks)

    # (the reader's own warnings, "no index" and "stopped after t = ...", reach the user as the replay meets them)
    return header, iter_ticks(source), f"{header.scenario_name} [{header.plant}, seed {header.seed}, {source.name}]"


def _fail_run(e: BaseException, source: Path) -> None:
    """A view stopped by a signal, a live run that diverged, or a log that is damaged, as one line."""
    import signal

    from ..analysis.logs import LogError
    from ..sim.loop import NonFiniteState, RunInterrupted

    if isinstance(e, RunInterrupted):
        fail(f"{signal.Signals(e.signum).name}: view stopped", 128 + e.signum)
    if isinstance(e, KeyboardInterrupt):
        fail("interrupted: view stopped", 130)
    if isinstance(e, NonFiniteState):
        fail(f"{source}: the run diverged: {e}")
    if isinstance(e, LogError):
        fail(str(e))
