"""``mjtrack run`` and ``mjtrack scenario``."""

import contextlib
import math
import signal
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, TypeGuard

import typer

from ..files import RECOVERED_BY, atomic_write, partial_path, to_json
from .common import (
    AllowLargeOpt,
    CamOpt,
    FpsOpt,
    ProgressOpt,
    ResOpt,
    ScenarioArg,
    SetOpt,
    app,
    check_budget,
    check_plants,
    claimed,
    clear_earlier_analysis,
    fail,
    load,
    out_path,
    progress_mode,
    video_options,
    warn,
)
from .progress import RunProgress, command_seconds, times_line

__all__ = ["run", "show_scenario"]


@app.command(short_help="Run a scenario's closed loop: summary, logs, video.")
def run(
    scenario: ScenarioArg,
    out: Annotated[
        Path | None,
        typer.Option(
            parser=out_path,
            metavar="DIR",
            help="Output directory: summary.json, scenario.toml, model.xml and the recordings.",
            show_default=False,
        ),
    ] = None,
    duration: Annotated[
        float | None,
        typer.Option(
            metavar="SECONDS", help="Simulated time in seconds (overrides run.duration_s).", show_default=False
        ),
    ] = None,
    seed: Annotated[
        int | None, typer.Option(metavar="N", help="Random seed (overrides run.seed).", show_default=False)
    ] = None,
    set_: SetOpt = None,
    plant: Annotated[
        str, typer.Option(metavar="NAME", help="Plant: mujoco (physics) or kinematic (ideal Eq. 10 reference).")
    ] = "mujoco",
    mcap: Annotated[bool, typer.Option("--mcap/--no-mcap", help="Write DIR/run.mcap (Foxglove).")] = True,
    rerun: Annotated[bool, typer.Option("--rerun/--no-rerun", help="Write DIR/run.rrd (Rerun).")] = True,
    video: Annotated[
        bool, typer.Option("--video", help="Write DIR/run.mp4 and DIR/run.png (slow without a GPU).")
    ] = False,
    fps: FpsOpt = 30,
    resolution: ResOpt = "640x480",
    camera: CamOpt = "overview",
    progress: ProgressOpt = True,
    allow_large: AllowLargeOpt = False,
) -> None:
    """Run a scenario's closed loop and print a summary.

    With --out DIR, writes DIR/summary.json (flat metrics, seed, plant, versions),
    DIR/scenario.toml (the exact scenario that ran), DIR/model.xml (the composed
    MJCF, MuJoCo plant), DIR/run.mcap and DIR/run.rrd (unless --no-mcap /
    --no-rerun) and, with --video, DIR/run.mp4 and DIR/run.png.
    """
    from ..sim.plants import PLANTS
    from ..sim.provenance import prefetch

    prefetch()  # (the git revision for the outputs, looked up while the rest loads)
    if plant not in PLANTS:
        fail(f"--plant: unknown plant {plant!r}, choose one of: {', '.join(PLANTS)}")
    if video and out is None:
        fail("--video: needs --out DIR")
    if out is not None and (out / "sweep.json").is_file():  # (its runs/ and tables would sit beside this run's files)
        fail(f"--out: {out} holds a study or sweep (sweep.json): give this run a directory of its own")
    opts = video_options(fps, resolution, camera)  # (checked with or without --video: a bad value is an error)
    if not video:
        if (fps, resolution, camera) != (30, "640x480", "overview"):
            warn("--fps, --resolution and --camera have no effect without --video")
        opts = None
    if out is None and not (mcap and rerun):
        warn("--no-mcap and --no-rerun have no effect without --out")
    s = load(scenario, set_, duration, seed)
    check_plants([s], [plant])
    recording = out is not None and (mcap or rerun or video)
    check_budget(
        s, plant, recording, out, allow_large, video=(opts.fps, opts.width, opts.height) if opts is not None else None
    )
    busy = f"{out}: another mjtrack command is writing into this directory; wait for it or choose another --out"
    with claimed(out, busy) if out is not None else contextlib.nullcontext():  # (check_budget made out)
        _run_into(s, plant, out, mcap, rerun, opts, progress)


def _run_into(s: Any, plant: str, out: Path | None, mcap: bool, rerun: bool, opts: Any, progress: bool) -> None:
    """The run command's run, with ``out`` (if any) created and held (see :func:`.common.claimed`)."""
    if out is not None:  # first: a run that is stopped or fails can be repeated from it (mjtrack run DIR/scenario.toml)
        _clear_earlier_run(out)
        clear_earlier_analysis(out)  # (an analysis of the run before, written into its directory)
        repeat = f"# ran on the {plant} plant: mjtrack run THIS_FILE --plant {plant} repeats it\n"
        text = s.text  # (a scenario.toml run again: its own first line replaced, not piled up)
        text = text.split("\n", 1)[1] if text.startswith("# ran on the ") else text
        atomic_write(out / "scenario.toml", repeat + text)
    # The bar shows from here: composing the scene and starting the recorders take a moment.
    bar = RunProgress(f"{s.run.name} [{plant}]", s.run.duration_s, opts.fps if opts else None, progress_mode(progress))
    try:
        summary, sim, files = _run(s, plant, out, mcap, rerun, opts, bar)
        if out is not None:
            model = sim.plant.description()
            if model:
                atomic_write(out / "model.xml", model)
            atomic_write(out / "summary.json", to_json(summary))
    except BaseException:
        bar.close("stopped")
        raise
    bar.close()
    print_summary(summary, s.network.comm_range_m, s.network.safety_distance_m, out, files, command_seconds())


#: What ``mjtrack run --out DIR`` may write into DIR (and the ``.partial`` of each).
RUN_OUTPUTS = ("summary.json", "scenario.toml", "model.xml", "run.mcap", "run.rrd", "run.mp4", "run.png")


def _clear_earlier_run(out: Path) -> None:
    """Remove an earlier run's outputs from ``out`` before this run writes its
    own: a file this run does not write (a log it was told not to record, a
    video, the kinematic plant's missing model.xml) would otherwise stay beside
    this run's summary, and a run that fails would leave the earlier summary
    beside its scenario.toml. Only a directory an mjtrack run wrote (its
    summary.json, or a scenario.toml that says which plant ran it) is cleared;
    one whose log was cut short (run.mcap.partial: the only copy of that run)
    is refused until it is recovered or removed."""
    toml = out / "scenario.toml"
    try:
        ours = (out / "summary.json").is_file() or (
            toml.is_file() and toml.read_bytes()[:64].startswith(b"# ran on the ")
        )
    except OSError:  # (unreadable: not known to be a run's, so left alone)
        ours = False
    if not ours:
        return
    cut = partial_path(out / "run.mcap")
    if cut.is_file():
        fail(
            f"{cut}: an earlier run's log, cut short: recover it first (mjtrack recover {cut}), or remove it "
            "(if it was recovered to another --out, which keeps it)"
        )
    if _recovered(out / "run.mcap"):
        fail(f"{out / 'run.mcap'}: a log rebuilt by mjtrack recover (the only copy of a killed run): move or remove it")
    gone = []
    for name in RUN_OUTPUTS:
        for f in (out / name, partial_path(out / name)):
            if f.is_file():
                f.unlink()
                if name != "scenario.toml":  # (written again at once: not worth a word)
                    gone.append(f.name)
    if gone:
        warn(f"{out}: removed an earlier run's {', '.join(gone)}")


def _recovered(log: Path) -> bool:
    """Whether ``log`` is an MCAP file that ``mjtrack recover`` wrote (its header's library says so)."""
    from mcap.records import Header
    from mcap.stream_reader import StreamReader

    try:
        with open(log, "rb") as f:
            first = next(iter(StreamReader(f, skip_magic=False).records), None)
    except Exception:  # (missing, unreadable, or not MCAP: not a recovered log)
        return False
    return isinstance(first, Header) and first.library == RECOVERED_BY


def _run(s: Any, plant: str, out: Path | None, mcap: bool, rerun: bool, opts: Any, bar: RunProgress) -> Any:
    """Run ``s`` with the recorders asked for; returns (summary, simulation,
    files written). Every expected failure is a :class:`CliError`."""
    from ..record.workers import RecorderError
    from ..sim.loop import NonFiniteState, RunInterrupted, Simulation

    consumers: list[Any] = [bar]  # first: it hears of the loop's end before the recorders finish
    if out is not None:
        from ..record.video import VideoRecorder
        from ..record.workers import Recorders

        sinks = [k for k, on in (("mcap", mcap), ("rerun", rerun)) if on]
        if sinks:
            consumers.append(Recorders(out, sinks))
        if opts is not None:
            consumers.append(VideoRecorder(out / "run.mp4", opts, still=out / "run.png", on_frame=bar.on_frame))
    sim = Simulation(s, plant)
    files = [f for c in consumers[1:] for f in c.files]

    def finalised() -> str:
        done = [str(f) for f in files if f.exists()]
        left = [str(partial_path(f)) for f in files if not f.exists() and partial_path(f).exists()]
        whole = "true" if sim.end is not None and sim.end.completed else "false"  # (true: stopped as they finished)
        return (f"finalised (completed = {whole}): {', '.join(done)}; " if done else "") + (
            f"incomplete (stopped by a second signal): {', '.join(left)}; " if left else ""
        )

    try:
        summary = sim.run(consumers)
    except RunInterrupted as e:
        bar.close("stopped")
        fail(
            f"{signal.Signals(e.signum).name}: stopped at t = {sim.ticks_done * sim.T:.1f} s of "
            f"{sim.sim_time_s:.1f} s; {finalised()}summary.json not written",
            128 + e.signum,
        )
    except KeyboardInterrupt:
        bar.close("stopped")
        fail(
            f"interrupted at t = {sim.ticks_done * sim.T:.1f} s of {sim.sim_time_s:.1f} s; {finalised()}"
            "summary.json not written",
            130,
        )
    except NonFiniteState as e:
        bar.close("failed")
        fail(f"{s.source}: the run diverged: {e}; {finalised()}summary.json not written")
    except RecorderError as e:
        bar.close("failed")
        left = ", ".join(str(p) for p in e.incomplete) or "none"
        fail(f"{e}; incomplete files: {left}; summary.json not written")
    return summary, sim, files


def no_late_error(m: dict[str, Any]) -> str:
    """Why a summary's mean error after 10 s is n/a: the run has no tick at
    or after 10 s (the summary's own test, t >= 10 s, on its last tick's time
    (n_ticks - 1) T), or it has, and no UAV is alive then (every one failed)."""
    from ..core.metrics import ERROR_SETTLE_TIME_S

    last = (m.get("n_ticks", 0) - 1) * m.get("sensor_period_s", math.nan)
    return "no UAV alive after 10 s" if last >= ERROR_SETTLE_TIME_S else "no tick after 10 s"


def readable(x: float) -> str:
    """A number for the printout (a distance, a NEES): 8.2f, or 8.3g beyond a million (a diverged filter's 1e180 m)."""
    return f"{x:8.2f}" if abs(x) < 1e6 or x != x else f"{x:8.3g}"


def _method_note(m: dict[str, Any]) -> str:
    """What departs from the paper's controller: the method, the safety layer, the delay."""
    parts = [f"controller {m.get('controller')}"] if m.get("controller") != "paper" else []
    if m.get("safety_active_fraction"):
        parts.append(f"safety {m.get('safety')} acted")
    if m.get("guarantee_command_delay_ticks"):
        parts.append(f"commands {m['guarantee_command_delay_ticks']} ticks late")
    return ", ".join(parts)


def _yes(b: object) -> str:
    return "yes" if b else "NO"


def _claim_line(what: str, value: Any, bound: str, holds: bool | None, why: str) -> str:
    """One of the paper's claims judged after 10 s: its value and verdict, or n/a and ``why``
    (a run that ends by then, or one with no UAV alive then: see :func:`no_late_error`)."""
    if holds is None or not _num(value):
        return f"  {what:<34}{'n/a':>8}   ({why})"
    text = f"{value:8.1f}" if abs(value) < 1e6 else readable(value)  # (a diverged filter's 1e209 m, in 8.3g)
    return f"  {what:<34}{text} m   ({bound}: {_yes(holds)})"


def _since(m: dict[str, Any], what: str) -> str:
    """ ", first at 5.6 s, 136 ticks" for a safety claim that failed (when, and for how long)."""
    t = m.get(f"first_{what}_time_s")
    if not _num(t) or not math.isfinite(t):
        return ""
    return f", first at {t:.1f} s, {m[f'ticks_{what}']} ticks"


def _extent_line(m: dict[str, Any], extent: str, what: str) -> list[str]:
    """How far a safety claim failed, below its line: "up to 31 pairs closer than r at once, 31 at the
    end" (the summary's ``max_EXTENT`` and ``EXTENT_at_end``); nothing where it held or is not known."""
    most, end = m.get(f"max_{extent}"), m.get(f"{extent}_at_end")
    if not (_num(most) and _num(end)) or not most:
        return []
    return [f"  {'':<34}{'':>8}     up to {most} {what} at once, {end} at the end"]


def _failed_line(m: dict[str, Any], r: float) -> list[str]:
    """How close a live UAV came to a failed one, which flies on outside G(q)
    (the closest pair above does not see it); nothing in a run without a failure."""
    d = m.get("min_distance_to_failed_m")
    if not _num(d):
        return []
    kept = d > r
    return [
        f"  closest to a failed UAV           {d:8.1f} m   "
        f"(> r = {r:g} m: {_yes(kept)}{_since(m, 'closer_than_r_to_failed')})"
    ]


def print_summary(
    m: dict[str, Any],
    R: float,
    r: float,
    out: Path | None,
    files: Sequence[Path] = (),
    command_s: float | None = None,
) -> None:
    """The run's summary on stdout: what ran, its times (the loop's and the
    whole command's, see :func:`~.progress.times_line`), the paper's claims and
    the files written."""
    e10, final = m["mean_error_after_10s_m"], m["final_mean_error_m"]
    whole = command_s if command_s is not None else m["wall_time_s"]
    lines = [
        f"{m['scenario']}: {m['n_uav']} UAV{'s' * (m['n_uav'] != 1)}, plant {m['plant']}, seed {m['seed']}, "
        f"{m['sim_time_s']:.1f} s simulated",
        "  " + times_line(m["sim_time_s"], m["wall_time_s"], whole, m.get("kernel_compile_s")),
        "  mean estimation error after 10 s  "
        + (
            f"{readable(e10)} m   (final {readable(final).strip()} m)"
            if _num(e10)
            else f"{'n/a':>8}   ({no_late_error(m)}" + (f"; final {readable(final).strip()} m)" if _num(final) else ")")
        ),
        _claim_line(
            "max mean error after 10 s", m.get("max_mean_error_after_10s_m"),
            f"<= 3 sigma_0 = {3 * m['sigma0_m']:g} m", m.get("claim_bounded_error"), no_late_error(m),
        ),
        (
            f"  min pair distance                 {m['min_pair_distance_m']:8.1f} m   "
            f"(> r = {r:g} m: {_yes(m['safety_distance_kept'])}{_since(m, 'closer_than_r')})"
            if _num(m["min_pair_distance_m"]) and math.isfinite(m["min_pair_distance_m"])
            else f"  {'min pair distance':<34}{'n/a':>8}   (never two live UAVs)"
        ),
        *_extent_line(m, "pairs_within_r", "pairs of UAVs within r"),
        *_failed_line(m, r),
        f"  max initial-link distance         {m['max_initial_link_distance_m']:8.1f} m   "
        f"(<= R = {R:g} m: {_yes(m['initial_links_kept'])}{_since(m, 'initial_link_beyond_R')})",
        *_extent_line(m, "initial_links_beyond_R", f"of the {m.get('initial_links')} initial links beyond R"),
        f"  min lambda_2                      {m['min_lambda2']:8.3f}",
        _claim_line(
            "centre-target after 10 s (mean)", m.get("mean_centre_target_distance_after_10s_m"),
            f"<= R = {R:g} m", m.get("claim_group_follows_target"), no_late_error(m),
        ),
        *detail_lines(m),
    ]  # fmt: skip
    if m.get("mujoco_warnings"):
        lines.append(f"  MuJoCo warnings: {m['mujoco_warnings']}")
    if out is not None:
        lines.append(f"  wrote {out / 'summary.json'}" + "".join(f", {f.name}" for f in files if f.exists()))
    typer.echo("\n".join(lines))


def _guarantee_short(m: dict[str, Any]) -> str:
    """Proposition 3 in one line: whether it applies, and the conditions that fail."""
    if m.get("guarantee_applies"):
        return "applies (the links and r are guaranteed)"
    failing = []
    if m.get("guarantee_energy_ok") is False:
        e0, c_star = m.get("guarantee_energy_initial"), m.get("guarantee_energy_bound")
        failing.append(f"H(x0, v0) = {_fmt(e0, '.4g')} >= c* = {_fmt(c_star, '.4g')}")
    if m.get("guarantee_initial_graph_complete") is False:
        failing.append("G_0 not complete")
    if m.get("guarantee_bounded_noise") is False:
        failing.append("noise not bounded")
    if m.get("guarantee_b_ok") is False:
        bp = m.get("guarantee_b_prime")
        failing.append(f"b = {_fmt(m.get('guarantee_b'), '.3g')} <= 2 b' = {_fmt(2 * bp if _num(bp) else None, '.3g')}")
    if m.get("guarantee_unsaturated") is False:
        failing.append(f"inputs saturated {_pct(m.get('saturated_fraction'))}")
    if m.get("guarantee_speed_limited_fraction"):
        failing.append(f"speed limits cut a short {_pct(m.get('guarantee_speed_limited_fraction'))}")
    if m.get("guarantee_target_slower_fraction") or m.get("guarantee_target_faster_fraction"):
        failing.append("target outside the UAVs' speed range")
    if m.get("guarantee_paper_controller") is False:
        failing.append(f"not the paper's controller as the analysis has it ({_method_note(m)})")
    if m.get("guarantee_perfect_network") is False:
        failing.append("imperfect network or sensors")
    if m.get("guarantee_ideal_airframe") is False:
        failing.append("wind or bank-to-turn airframe")
    # (the conditions, and why each matters: summary.json's guarantee_verdict and the report)
    return "does not apply: " + "; ".join(failing) if failing else "does not apply"


def _pct(v: object) -> str:
    """A fraction as per cents (never 0 or 100 for one strictly between: see
    :func:`~mjtrack.sim.summary.percent`), or ``n/a``."""
    from ..sim.summary import percent

    return f"{percent(float(v))}%" if _num(v) else "n/a"


def _fmt(v: object, spec: str) -> str:
    """A summary value formatted, or ``n/a`` when it is not a number."""
    return format(v, spec) if _num(v) else "n/a"


def _num(v: object) -> TypeGuard[float]:
    """Whether a summary value is a number to print (not None, not NaN)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v == v


def detail_lines(m: dict[str, Any]) -> list[str]:
    """The summary lines beyond the paper's claims: the methods that flew the
    team, the full-state error, the covariance verdict, shadow estimators, the
    safety filter, the network and sensors when imperfect, and Proposition 3."""
    lines = [f"  estimator {m.get('estimator', 'kcf')}, controller {m.get('controller', 'paper')}, "
             f"safety {m.get('safety', 'none')}"]  # fmt: skip
    if _num(m.get("mean_state_error_after_10s_m")):  # (None for a run shorter than 10 s)
        lines.append(
            f"  mean full-state error after 10 s  {readable(m['mean_state_error_after_10s_m'])} m, m/s (paper's metric)"
        )
    if _num(m.get("nees_mean")):
        lo, hi = m.get("nees_band", (float("nan"), float("nan")))
        lines.append(
            f"  mean NEES                         {readable(m['nees_mean'])}     {m.get('nees_verdict')} "
            f"(4 if consistent, 95 % band {lo:.2g}-{hi:.2g})"
        )
    tail = "_nees_verdict"  # (one key per shadow method: shadow_<method>_nees_verdict)
    for method in [k[len("shadow_") : -len(tail)] for k in m if k.startswith("shadow_") and k.endswith(tail)]:
        pre = f"shadow_{method}_"
        if _num(m.get(f"{pre}mean_error_after_10s_m")) and _num(m.get(f"{pre}nees_mean")):
            lines.append(
                f"  shadow {method:<12} mean error {readable(m[pre + 'mean_error_after_10s_m']).strip():>6} m, "
                f"NEES {readable(m[pre + 'nees_mean']).strip()} ({m[pre + 'nees_verdict']})"
            )
    if m.get("safety", "none") != "none":
        stuck = m.get("safety_unresolved_fraction")
        lines.append(
            f"  safety filter active              {_pct(m.get('safety_active_fraction')):>8} of UAV-ticks"
            + (f"; no command kept every barrier in {_pct(stuck)}" if _num(stuck) and stuck > 0 else "")
        )
    # (a metric with nothing to average is NaN in summary.json and None once read back: "n/a")
    delivery, age, failed, det = (m.get(k) for k in ("message_delivery_ratio", "mean_message_age_ticks",
                                                       "uavs_failed", "detection_ratio"))  # fmt: skip
    faulty = (
        (_num(delivery) and delivery < 1.0)
        or (_num(age) and age > 0)
        or bool(failed)
        or (_num(det) and det < 1.0)
        or (delivery is None or age is None)  # (every message lost, or no links at all)
    )
    if faulty and "message_delivery_ratio" in m:
        lines.append(
            f"  network: {_pct(delivery)} of messages delivered, mean age {_fmt(age, '.2f')} ticks, "
            f"{failed} UAV{'' if failed == 1 else 's'} failed, {_pct(det)} detections"
        )
    if "guarantee_applies" in m:  # (wrapped between conditions, never inside one)
        line = "  Proposition 3 "
        for i, part in enumerate(_guarantee_short(m).split("; ")):
            if i and len(line) + len(part) > 96:
                lines.append(line + ";")
                line = "    " + part
            else:
                line += ("; " if i else "") + part
        lines.append(line)
    return lines


@app.command("scenario", short_help="Print a scenario with every default filled in.")
def show_scenario(scenario: ScenarioArg, set_: SetOpt = None) -> None:
    """Validate a scenario and print it with every default filled in (TOML)."""
    typer.echo(load(scenario, set_).to_toml(), nl=False)
