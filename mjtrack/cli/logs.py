"""Commands on recorded runs: ``render``, ``analyze``, ``export`` and ``recover``."""

import itertools
import signal
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from ..files import atomic_write, partial_path, to_json
from .common import (
    CamOpt,
    FpsOpt,
    ProgressOpt,
    ResOpt,
    app,
    claimed,
    clear_earlier_analysis,
    fail,
    file_path,
    out_path,
    prepare_out,
    progress_mode,
    video_options,
    video_path,
    warn,
)
from .progress import command_seconds, video_frames

__all__ = ["render", "analyze", "export", "recover"]

LogArg = Annotated[
    Path,
    typer.Argument(help="A run.mcap written by mjtrack run.", show_default=False, metavar="RUN.mcap", parser=file_path),
]


def _load_logs(logs: list[Path], topics: Any = None) -> list[Any]:
    """Read logs; their readers' warnings (a log cut short) become ``warning:`` lines."""
    from ..analysis.logs import LogError
    from ..analysis.runlog import load_run

    runs = []
    for p in logs:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                runs.append(load_run(p, topics))
            except LogError as e:
                fail(str(e))
        for w in caught:
            warn(str(w.message))
    return runs


def _beside(log: Path, suffix: str) -> Path:
    """An output beside the log, named for it: run.mcap and a cut-short
    run.mcap.partial both give run + suffix."""
    base = log.name.removesuffix(".partial").removesuffix(".mcap") or log.stem
    return log.with_name(base + suffix)


def _until(batches: Iterator[Any], end_s: float) -> Iterator[Any]:
    """The batches up to the first that reaches ``end_s`` (the video's window ends
    there: the rest of the log is not read)."""
    for b in batches:
        yield b
        if b.t[-1] >= end_s - 1e-9:
            return


@app.command(short_help="Re-render a video from a log (no re-simulation).")
def render(
    log: LogArg,
    out: Annotated[
        Path | None,
        typer.Option(
            parser=video_path,
            metavar="FILE.mp4",
            help="Video file (default: next to the log, RUN_render.mp4; a .png still beside it).",
            show_default=False,
        ),
    ] = None,
    fps: FpsOpt = 30,
    resolution: ResOpt = "640x480",
    camera: CamOpt = "overview",
    start: Annotated[
        float,
        typer.Option(
            "--from",
            metavar="S",
            help="Start the video at this simulated time, s (the trails and the camera still follow the run from "
            "t = 0, so its first frame is the full video's frame at that time).",
        ),
    ] = 0.0,
    stop: Annotated[
        float | None,
        typer.Option("--to", metavar="S", help="End the video at this simulated time, s.  [default: the log's end]"),
    ] = None,
    progress: ProgressOpt = True,
) -> None:
    """Re-render a video from a recorded run, without re-simulating.

    Writes the video (default: RUN_render.mp4 beside the log, so the run's own
    run.mp4 and run.png stay) and its last frame as a PNG beside it; --from and
    --to render a part of the run.
    """
    from ..analysis.logs import LogError, iter_batches, read_end, read_header
    from ..progress import Progress
    from ..record.video import VideoError, render_ticks

    opts = video_options(fps, resolution, camera, start, stop)
    if out is not None and out.suffix.lower() != ".mp4":
        fail(f"--out: {out}: must end in .mp4")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            header = read_header(log)
            batches = iter_batches(log)
            first = next(batches, None)  # a log with no complete tick fails here, before any output exists
        except LogError as e:
            fail(str(e))
    said = [str(w.message) for w in caught]
    if first is None:  # (one line: the reader's last warning says why)
        why = f" ({said[-1].removeprefix(f'{log}: ')})" if said else ""
        fail(f"{log}: no complete tick in the log: nothing to render{why}")
    for m in said:
        warn(m)
    if out is None:
        out = _beside(log, "_render.mp4")
    prepare_out(out.parent, "--out")
    still = out.with_suffix(".png")
    for p in (out, still):  # (said now, not after the whole render)
        if p.is_dir():
            fail(f"--out: {p} is a directory: give the video a file name, e.g. --out {out.parent / 'top.mp4'}")
        if partial_path(p).is_dir():  # (each file is written as NAME.partial first)
            fail(f"--out: {partial_path(p)} is a directory in the way of {p.name}: move it, or choose another --out")
    with warnings.catch_warnings():  # (said above)
        warnings.simplefilter("ignore")
        try:
            end = read_end(log)
        except LogError:
            end = None
    ticks = end.ticks if end is not None and end.ticks else header.n_ticks  # a log cut short: as planned
    last = (ticks - 1) * header.T
    if start > last + 1e-9:
        fail(f"--from {start:g}: the run {'ends' if end is not None else 'was planned to end'} at t = {last:g} s")
    total = video_frames(ticks, header.T, opts.fps, opts.start_s, opts.end_s)
    if total == 0:  # (a window narrower than a frame's period, or past the last frame)
        to = f"{min(opts.end_s, last):g} s" + (" (the run's end)" if opts.end_s >= last else "")
        fail(f"--from {start:g}: no frame at {opts.fps} fps from t = {start:g} s to {to}: nothing to render")
    bar = Progress(
        f"render {log.name} ({opts.width}x{opts.height}, {opts.camera})",
        total,
        counts=lambda d, t: f"{d:.0f}/{t:.0f} frames",
        mode=progress_mode(progress),
    )
    bar.update(note="starting the render workers")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            n = render_ticks(
                _until(itertools.chain([first], batches), opts.end_s), header, opts, out, still,
                on_frame=lambda f: bar.update(f, note=""),
            )  # fmt: skip
        for w in caught:
            warn(str(w.message))
    except (LogError, VideoError) as e:
        bar.close("failed")
        part = partial_path(out)
        named = str(e).startswith((str(part), str(still)))  # (a write error names the file it hit)
        msg = str(e) if named else f"{out}: {e}"
        fail(msg + (f"; incomplete: {part}" if part.exists() else ""))
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM (RunInterrupted): stop, and name what is left
        from ..sim.loop import RunInterrupted

        bar.close("stopped")
        part = partial_path(out)
        why, code = (
            (f"stopped by {signal.Signals(e.signum).name}", 128 + e.signum)
            if isinstance(e, RunInterrupted)
            else ("interrupted", 130)
        )
        fail(f"{out}: {why}" + (f"; incomplete: {part}" if part.exists() else ""), code)
    except BaseException:
        bar.close("stopped")
        raise
    if end is None:  # a log cut short: the total was the run as planned, so the bar ends where the log did
        bar.total = max(float(n), 1.0)
        bar.update(n)
    bar.close("done")
    secs = command_seconds()
    window = (
        ""
        if (start, stop) == (0.0, None)
        else f" from t = {start:g} s to {'the end' if stop is None else f'{stop:g} s'}"
    )
    typer.echo(
        f"{log}: {n} frame{'' if n == 1 else 's'}{window} at {opts.fps} fps, {opts.width}x{opts.height}, "
        f"camera {opts.camera}; "
        f"{n / secs:.1f} frames/s over the whole command ({secs:.1f} s)\n"
        f"  wrote {out} and {still}"
    )


@app.command(short_help="Metrics, the paper's figures and report.html from logs.")
def analyze(
    logs: Annotated[
        list[Path],
        typer.Argument(
            help="run.mcap files written by mjtrack run.", show_default=False, metavar="RUN.mcap", parser=file_path
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            parser=out_path,
            metavar="DIR",
            help="Output directory: metrics.json, figures (PNG + SVG), report.html.",
            show_default=False,
        ),
    ],
    progress: ProgressOpt = True,
) -> None:
    """Metrics, the paper's figures and a one-page report from logged runs (no re-simulation).

    With several logs: a side-by-side table, overlaid error curves and, for
    the same scenario and seed on two plants, a fidelity figure.
    """
    from ..analysis.figures import comparison_figures, run_figures
    from ..analysis.metrics import run_metrics
    from ..analysis.report import write_report
    from ..progress import Progress

    n = len(logs)
    steps = 2 * n + (1 if n > 1 else 0) + 1  # read each log, its figures, the comparison, the report
    with Progress(
        f"analyze {n} log{'s' if n > 1 else ''}",
        steps,
        counts=lambda d, t: f"step {d:.0f}/{t:.0f}",
        mode=progress_mode(progress),
    ) as bar:
        runs = []
        for k, p in enumerate(logs):
            bar.update(k, note=f"reading {p.name}")
            runs += _load_logs([p])
        prepare_out(out)
        clear_earlier_analysis(out)
        metrics = [run_metrics(r) | {"log": str(r.path)} for r in runs]
        figures = []
        for k, r in enumerate(runs):
            bar.update(n + k, note=f"figures of {r.path.name if r.path else 'run'}")
            figures.append(run_figures(r, out if n == 1 else out / f"run{k}"))
        comparison: dict[str, Path] = {}
        doc: Any = metrics[0]
        if n > 1:
            bar.update(2 * n, note="comparison figures")
            comparison = comparison_figures(runs, out)
            doc = {"runs": metrics}
        bar.update(steps - 1, note="report.html")
        from ..sim.provenance import versions

        # (the version_* keys are the run's, as its log recorded them; these computed the metrics)
        atomic_write(out / "metrics.json", to_json(doc | {"analysis_versions": versions()}))
        report = write_report(runs, metrics, figures, comparison, out)
        bar.update(steps, note="done")
    from ..core.metrics import claim_word
    from .run import detail_lines, no_late_error, readable

    lines = []
    for m in metrics:
        verdict = ", ".join(f"{k}: {claim_word(c['holds'])}" for k, c in m["claims"].items())
        e10 = m["mean_error_after_10s_m"]
        e10 = f"n/a ({no_late_error(m)})" if e10 is None else f"{readable(e10).strip()} m"
        lines.append(
            f"{m['log']}: {m['scenario']} / {m['plant']} / seed {m['seed']}, {m['n_ticks']} ticks"
            f"{'' if m['completed'] else ' (the run did not complete)'}; mean error after 10 s {e10}; {verdict}"
        )
        lines += detail_lines(m)
    lines.append(
        f"  wrote {out / 'metrics.json'}, {report.name} and {sum(len(f) for f in figures) + len(comparison)}"
        " figures (PNG + SVG)"
    )
    typer.echo("\n".join(lines))


@app.command(short_help="A log's time series as CSV or Parquet tables.")
def export(
    log: LogArg,
    format: Annotated[str, typer.Option("--format", metavar="FORMAT", help="csv or parquet.")] = "csv",
    out: Annotated[
        Path | None,
        typer.Option(
            parser=out_path,
            metavar="DIR",
            help="Output directory (default: next to the log, <log name>_tables).",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Write a logged run's time series as tables: uavs, target, team, links."""
    from ..analysis.export import export_tables

    if format not in ("csv", "parquet"):
        fail(f"--format: {format!r}: choose csv or parquet")
    run = _load_logs([log])[0]
    out = out or _beside(log, "_tables")
    prepare_out(out)
    paths = export_tables(run, out, format)
    typer.echo(f"{log}: {len(run.t)} ticks, {run.n} UAVs\n  wrote " + ", ".join(str(p) for p in paths))


@app.command(short_help="Rebuild an indexed run.mcap after a hard kill.")
def recover(
    log: Annotated[
        Path,
        typer.Argument(
            help="A run.mcap.partial left by a run that was killed, or a damaged run.mcap.",
            show_default=False,
            metavar="RUN.mcap.partial",
            parser=file_path,
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            parser=out_path,
            metavar="FILE",
            help="The rebuilt log (default: the same name without .partial; for a damaged X.mcap, X.recovered.mcap).",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Rebuild an indexed run.mcap from what a killed run left on disk.

    The ticks that reached the disk are kept; the rebuilt log of a killed
    run says completed = false. Stock MCAP readers need the index this
    writes. A complete log with a damaged chunk keeps the ticks before it;
    one whose index alone is damaged is rebuilt whole, with its own end.
    """
    from ..analysis.logs import LogError, check_log_path, recover_log

    try:  # (first: a directory or a missing file has no name to derive --out from)
        check_log_path(log)
    except LogError as e:
        fail(str(e))
    if out is None:
        out = (
            log.with_name(log.name.removesuffix(".partial"))
            if log.name.endswith(".partial")
            else log.with_name(log.stem + ".recovered.mcap")
        )
    if out.resolve() == log.resolve():
        fail(f"--out: {out}: would overwrite the log being recovered")
    if out.exists():  # (another run's log, or one recovered before: not replaced unasked)
        fail(f"--out: {out}: exists already; remove it or give another --out")
    prepare_out(out.parent, "--out")
    busy = f"{log}: a run is still writing into {log.parent}; recover its log once that run has stopped"
    try:
        with claimed(log.resolve().parent, busy):  # (a live run's .partial, or a link to one, is not a cut-short log)
            got = recover_log(log, out)
    except LogError as e:
        fail(str(e))
    if got.lost:
        typer.echo(
            f"warning: {log}: damaged before its end ({got.damage}): the ticks from there on are lost; "
            f"{log.name} is kept",
            err=True,
        )
    elif got.damage is not None:
        typer.echo(
            f"warning: {log}: {got.damage}; rebuilt from its records, no tick lost; {log.name} is kept",
            err=True,
        )
    gone = "" if log.exists() else f" (it replaces {log.name}, now removed)"
    typer.echo(f"{log}: recovered {got.ticks} ticks\n  wrote {out}{gone}")
