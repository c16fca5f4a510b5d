"""Commands over many runs: ``sweep`` and ``fidelity``."""

import os
from pathlib import Path
from typing import Annotated, Any

import typer

from ..files import atomic_write, to_json
from .common import (
    AllowLargeOpt,
    ProgressOpt,
    ScenarioArg,
    SetOpt,
    app,
    check_budget,
    check_plants,
    costliest,
    fail,
    load,
    out_path,
    progress_mode,
    warn,
)
from .progress import command_seconds

__all__ = ["sweep", "fidelity"]


@app.command(short_help="MuJoCo plant vs ideal Eq. (10), once or over a grid.")
def fidelity(
    scenario: ScenarioArg,
    out: Annotated[
        Path,
        typer.Option(
            parser=out_path,
            metavar="DIR",
            help="Output directory: fidelity.json and fidelity.png; with --grid or --seeds: "
            "runs/, study.csv, study.json, study.png.",
        ),
    ] = Path("out/fidelity"),
    seed: Annotated[
        int | None,
        typer.Option(metavar="N", help="Random seed (overrides run.seed; a study's base seed).", show_default=False),
    ] = None,
    grid: Annotated[
        list[str] | None,
        typer.Option(
            metavar="KEY=V1,V2",
            help="Scenario values to study, e.g. wind.speed_mps=0,4,8,12. Repeatable; every combination "
            "is a grid point, compared on each of --seeds seeds.",
            show_default=False,
        ),
    ] = None,
    seeds: Annotated[
        int | None,
        typer.Option(
            metavar="S",
            help="Seeds per grid point (seed i from the base seed and i, as in sweep) [default: 1].",
            show_default=False,
        ),
    ] = None,
    engine: Annotated[
        str, typer.Option(metavar="NAME", help="A study's engine: local (process pool), ray, or serial.")
    ] = "local",
    workers: Annotated[
        int | None, typer.Option(metavar="K", help="A study's parallel jobs (default: all cores).", show_default=False)
    ] = None,
    duration: Annotated[
        float | None,
        typer.Option(
            metavar="SECONDS", help="Simulated time per run, s [default: run.duration_s].", show_default=False
        ),
    ] = None,
    set_: SetOpt = None,
    progress: ProgressOpt = True,
    allow_large: AllowLargeOpt = False,
) -> None:
    """Compare the MuJoCo plant with ideal Eq. (10), once or over a grid.

    Drives both plants with one command sequence (open loop: RMS speed and heading
    error, of the state and of the ground velocity from the positions, position
    divergence at 10 s and 60 s, realised acceleration and turn rate against their
    limits) and runs the closed loop on both. Writes DIR/fidelity.json and
    DIR/fidelity.png.

    With --grid or --seeds above 1, a study: that comparison for every grid point and
    seed, run like a sweep (engines, resume: re-running into the same DIR skips what is
    done), writing DIR/study.csv (one row per grid point and seed), DIR/study.json
    (median, 10 % and 90 % per grid point, and what produced them) and DIR/study.png.
    """
    from ..experiments.fidelity import FIDELITY_RUNS
    from ..experiments.sweep import ENGINES

    if seeds is not None and seeds < 1:
        fail(f"--seeds: must be >= 1, got {seeds}")
    if engine not in ENGINES:
        fail(f"--engine: unknown engine {engine!r}, choose one of: {', '.join(ENGINES)}")
    if workers is not None and workers < 1:
        fail(f"--workers: must be >= 1, got {workers}")
    if grid or (seeds or 1) > 1:
        _fidelity_study(scenario, out, seed, grid, seeds or 1, engine, workers, duration, set_, progress, allow_large)
        return
    from ..experiments.fidelity import FIDELITY_GOAL, fidelity_report, plot_fidelity
    from ..progress import Progress

    if engine != "local" or workers is not None:  # (one comparison runs in this process)
        warn("--engine and --workers have no effect without --grid or --seeds above 1 (a study)")
    s = load(scenario, set_, duration, seed)
    if (out / "sweep.json").is_file():  # (a study's or a sweep's directory: its tables would sit beside another run)
        fail(f"--out: {out} holds a study or sweep (sweep.json): give this comparison a directory of its own")
    check_plants([s], ["mujoco"])
    check_budget(s, "mujoco", False, out, allow_large, runs=len(FIDELITY_RUNS))
    n_runs = len(FIDELITY_RUNS)
    with Progress(
        f"fidelity {s.run.name}", n_runs, counts=lambda d, t: f"{d:.0f}/{t:.0f} runs", mode=progress_mode(progress)
    ) as bar:
        finished: list[str] = []

        def one_done(name: str) -> None:
            finished.append(name)
            nxt = f"now {FIDELITY_RUNS[len(finished)]}" if len(finished) < n_runs else "writing fidelity.png"
            bar.update(len(finished), note=nxt)

        bar.update(note=f"now {FIDELITY_RUNS[0]}")
        report, ol = fidelity_report(s, progress=one_done)
        from ..sim.provenance import about

        why = f"seed {s.run.seed}, the MuJoCo plant against the kinematic one"
        plot_fidelity(ol, out / "fidelity.png", about(s.run.name, s.sha256(), why))
        bar.update(note="done")
    made = {"sets": list(set_ or []), "scenario_toml": s.text}  # (what ran: fidelity.json alone repeats it)
    atomic_write(
        out / "fidelity.json",
        to_json(
            {k: v for k, v in report.items() if k != "goal"} | {f"goal_{k}": v for k, v in FIDELITY_GOAL.items()} | made
        ),
    )
    r = report
    typer.echo(
        "\n".join(
            [
                f"{r['scenario']}: MuJoCo vs kinematic over {r['duration_s']:.0f} s, open loop",
                f"  speed RMS error     {r['speed_rms_error_mps']:.4f} m/s    "
                f"(goal < {FIDELITY_GOAL['speed_rms_error_mps']})",
                f"  heading RMS error   {r['heading_rms_error_rad']:.5f} rad   "
                f"(goal < {FIDELITY_GOAL['heading_rms_error_rad']})",
                f"  from the positions: ground speed RMS error {r['ground_speed_rms_error_mps']:.4f} m/s, "
                f"track RMS error {r['track_rms_error_rad']:.5f} rad",
                f"  divergence 10 s / 60 s   {_m(r['position_divergence_10s_m'])} / "
                f"{_m(r['position_divergence_60s_m'])}",
                f"  max |a| {r['max_accel_mps2']:.3f} of {r['accel_limit_mps2']:g} m/s^2"
                + ("" if r["accel_limit_judged"] else " (gusts included: not judged in turbulence)")
                + f", max |w| {r['max_turn_rate_rps']:.4f} of {r['turn_rate_limit_rps']:g} rad/s",
                "  closed loop mean error after 10 s: kinematic "
                f"{_m(r['closed_loop_kinematic_mean_error_after_10s_m'])}, "
                f"MuJoCo {_m(r['closed_loop_mujoco_mean_error_after_10s_m'])}",
                f"  meets goal: {'yes' if r['meets_goal'] else 'NO'}",
                f"  {n_runs} runs of {r['duration_s']:.0f} s in {command_seconds():.1f} s (whole command)",
                f"  wrote {out / 'fidelity.json'} and {out / 'fidelity.png'}",
            ]
        )
    )


def _m(x: Any) -> str:
    """A distance of the fidelity printout in metres, or n/a where the run is too short to have it (NaN, None)."""
    from .run import readable

    return "n/a (the run is shorter)" if x is None or x != x else f"{readable(x).strip()} m"


def _fidelity_study(
    scenario: Path,
    out: Path,
    seed: int | None,
    grid: list[str] | None,
    seeds: int,
    engine: str,
    workers: int | None,
    duration: float | None,
    set_: list[str] | None,
    progress: bool,
    allow_large: bool,
) -> None:
    """``mjtrack fidelity --grid/--seeds``: a sweep of kind ``fidelity`` (see :mod:`mjtrack.experiments.fidelity`)."""
    from ..experiments.fidelity import FIDELITY_RUNS, format_study, study_aggregates, study_rows
    from ..experiments.sweep import Sweep, parse_grid, run_sweep

    s = load(scenario, set_, None, seed)
    sw = Sweep(s, seeds, parse_grid(grid or []), duration_s=duration, kind="fidelity", sets=set_ or ())
    n_workers = 1 if engine == "serial" else workers or os.cpu_count() or 1
    check_plants(sw.point_scenarios, ["mujoco"])
    largest, _ = costliest(sw.point_scenarios, ["mujoco"])
    check_budget(
        largest, "mujoco", False, out, allow_large, runs=len(sw.specs()) * len(FIDELITY_RUNS), workers=n_workers,
        cores=_cores(engine),
    )  # fmt: skip
    res = _stoppable(run_sweep, sw, out, engine, workers, None, progress=progress_mode(progress))
    rows = res["rows"]
    failed = rows[rows["status"] != "ok"] if len(rows) else rows
    lines = [
        f"{s.run.name}: fidelity study, {_count(len(sw.points), 'grid point')} x {_count(seeds, 'seed')} "
        f"= {_count(len(rows), 'comparison')} "
        f"({res['done']} run now in {res['wall_s']:.1f} s with engine {engine}, {res['skipped']} already done), "
        f"{len(failed)} failed; whole command {command_seconds():.1f} s"
    ]
    if len(rows):
        lines += format_study(study_aggregates(study_rows(rows, sw), sw), sw)
    for _, r in failed.iterrows():
        lines.append(f"  failed {r['run_id']} (seed {r['seed']}): {str(r['error']).splitlines()[0]}")
    lines.append(_wrote(out, "study.csv", "study.json", "study.png", "sweep.json") + f" (runs in {out / 'runs'})")
    typer.echo("\n".join(lines))
    if len(failed):
        raise typer.Exit(1)


def _stoppable(run_sweep: Any, sw: Any, out: Path, *args: Any, **kw: Any) -> dict:
    """``run_sweep(sw, out, ...)``; a stop signal is one line and exit 128 + its number."""
    import signal

    from ..experiments.sweep import SweepStopped
    from ..sim.loop import RunInterrupted

    what = "comparisons" if sw.kind == "fidelity" else "runs"
    try:
        res: dict = run_sweep(sw, out, *args, **kw)
    except SweepStopped as e:
        name = signal.Signals(e.signum).name
        if e.done == e.total:  # (the signal came as the tables were written: they are whole)
            failed = f" ({e.failed} failed: their rows say why)" if e.failed else ""
            fail(
                f"{name}: came after all {e.total} {what} had finished{failed}; the tables in {out} are complete",
                128 + e.signum,
            )
        if not e.done:  # (no tables: there is nothing to tabulate)
            fail(
                f"{name}: stopped before any of the {e.total} {what} finished; the same command starts them",
                128 + e.signum,
            )
        fail(
            f"{name}: stopped with {e.done} of {e.total} {what} done; the tables in "
            f"{out} cover those, and the same command runs the rest",
            128 + e.signum,
        )
    except RunInterrupted as e:  # a second signal: at once
        fail(
            f"{signal.Signals(e.signum).name}: stopped at once (a second signal); the {what} done are in "
            f"{out / 'runs'}, the tables not updated, and the same command runs the rest",
            128 + e.signum,
        )
    return res


def _cores(engine: str) -> int | None:
    """The cores a study's runs share for its time budget: this machine's, or None
    for Ray (a cluster's cores are not this machine's: as many as its workers)."""
    return None if engine == "ray" else os.cpu_count() or 1


def _wrote(out: Path, *names: str) -> str:
    """The "wrote" line: those of ``names`` that are in ``out`` (a figure with nothing to plot is not)."""
    there = [n for n in names if (out / n).exists()]
    return f"  wrote {out / there[0]}" + "".join(f", {n}" for n in there[1:]) if there else f"  wrote nothing to {out}"


def _count(n: int, what: str) -> str:
    return f"{n} {what}{'' if n == 1 else 's'}"


@app.command(short_help="Many seeds over a grid of values and plants, in parallel.")
def sweep(
    scenario: ScenarioArg,
    out: Annotated[
        Path,
        typer.Option(
            parser=out_path,
            metavar="DIR",
            help="Output directory: runs/, results.parquet, results.csv, aggregate.csv, error_bands.png, boxplots.png.",
            show_default=False,
        ),
    ],
    seeds: Annotated[
        int | None,
        typer.Option(
            metavar="N",
            help="Seeds per grid point and plant (seed i from base seed and i) [default: the recipe's, else 8].",
            show_default=False,
        ),
    ] = None,
    grid: Annotated[
        list[str] | None,
        typer.Option(
            metavar="KEY=V1,V2",
            help="Scenario values to sweep, e.g. estimation.consensus_gain=0,0.5. "
            "Repeatable; every combination is a grid point [default: the recipe's sweep.grid].",
            show_default=False,
        ),
    ] = None,
    plant: Annotated[
        str | None,
        typer.Option(
            metavar="P1,P2",
            help="Plant(s), comma-separated: mujoco, kinematic [default: the recipe's, else mujoco].",
            show_default=False,
        ),
    ] = None,
    workers: Annotated[
        int | None, typer.Option(metavar="K", help="Parallel runs (default: all cores).", show_default=False)
    ] = None,
    engine: Annotated[str, typer.Option(metavar="NAME", help="local (process pool), ray, or serial.")] = "local",
    address: Annotated[
        str | None,
        typer.Option(
            metavar="HOST:PORT",
            help="Ray cluster address (engine ray); default starts a local cluster.",
            show_default=False,
        ),
    ] = None,
    duration: Annotated[
        float | None,
        typer.Option(metavar="SECONDS", help="Simulated time per run, s [default: the recipe's].", show_default=False),
    ] = None,
    set_: SetOpt = None,
    progress: ProgressOpt = True,
    allow_large: AllowLargeOpt = False,
) -> None:
    """Run many seeds over a grid of scenario values and plants, in parallel.

    A [sweep] section in the scenario is a recipe: its grid, variants, seeds,
    plants and duration are used where the command line does not say.
    Re-running into the same DIR skips runs already finished. Every row of
    results.parquet says how to repeat that run alone with mjtrack run.
    """
    from ..experiments.sweep import ENGINES, Sweep, parse_grid, probe_ray, run_sweep

    if engine not in ENGINES:
        fail(f"--engine: unknown engine {engine!r}, choose one of: {', '.join(ENGINES)}")
    if workers is not None and workers < 1:
        fail(f"--workers: must be >= 1, got {workers}")
    if address and engine != "ray":
        fail("--address: only with --engine ray")
    s = load(scenario, set_)
    plants = [p.strip() for p in plant.split(",") if p.strip()] if plant is not None else None
    sw = Sweep.from_recipe(s, seeds, parse_grid(grid) if grid else None, plants, duration, sets=set_ or ())
    n_workers = 1 if engine == "serial" else workers or os.cpu_count() or 1
    if engine == "ray" and address:  # (before check_budget makes --out: a refusal leaves no directory)
        probe_ray(address)
    check_plants(sw.point_scenarios, sw.plants)
    largest, plant = costliest(sw.point_scenarios, sw.plants)
    check_budget(largest, plant, False, out, allow_large, runs=len(sw.specs()), workers=n_workers, cores=_cores(engine))
    res = _stoppable(run_sweep, sw, out, engine, workers, address, progress=progress_mode(progress))
    rows = res["rows"]
    failed = rows[rows["status"] != "ok"] if len(rows) else rows
    lines = [
        f"{s.run.name}: {len(rows)} runs ({res['done']} run now in {res['wall_s']:.1f} s with engine "
        f"{engine}, {res['skipped']} already done), {len(failed)} failed; whole command {command_seconds():.1f} s"
    ]
    for _, r in failed.iterrows():
        lines.append(f"  failed {r['run_id']} (seed {r['seed']}): {str(r['error']).splitlines()[0]}")
    lines.append(_wrote(out, "results.parquet", "results.csv", "aggregate.csv", "error_bands.png", "boxplots.png",
                        "claims.png", "sweep.json"))  # fmt: skip
    typer.echo("\n".join(lines))
    if len(failed):
        raise typer.Exit(1)
