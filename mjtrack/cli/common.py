"""What every command shares: the app, its errors, options and output checks."""

import contextlib
import fcntl
import math
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

from ..files import partial_path
from ..sim.scenario import Scenario, ScenarioError, load_scenario

app = typer.Typer(
    name="mjtrack",
    help="Multi-UAV cooperative target tracking (Zhou et al. 2020) on MuJoCo physics.\n\n"
    "Runs the Kalman consensus filter and the connectivity-preserving potential controller "
    "for N fixed-wing UAVs tracking a moving target, on the MuJoCo plant or the ideal "
    "kinematic (Eq. 10) reference. Scenarios are TOML files (see scenarios/).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain click help: no "<bool>" type column, no {SCENARIO} braces, no cut lines
)


def _plain_arguments() -> None:
    """typer 0.29's plain help writes a required argument as ``{NAME}`` in the
    usage line and its type (``<path>``) after it; every argument here has a
    metavar that says what it is, so show just that (``NAME``, ``[NAME]``)."""
    from typer.core import TyperArgument

    def usage(self: Any) -> str:
        name = self.display_name_raw if self.required else f"[{self.display_name_raw}]"
        return name + ("..." if self.nargs != 1 else "")

    TyperArgument._usage_display_name = usage  # type: ignore[method-assign]
    TyperArgument.display_type_rich = lambda self, ctx: None  # type: ignore[method-assign]


_plain_arguments()


class CliError(Exception):
    """An expected failure: bad input, an output that cannot be written, a run
    that cannot finish. One line on stderr, exit status 2 (or ``code``)."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


def fail(message: str, code: int = 2) -> NoReturn:
    raise CliError(message, code)


def warn(message: str) -> None:
    """One ``warning:`` line on stderr (above a progress bar, if one is drawn)."""
    from ..progress import print_line

    print_line(f"warning: {message}")


def _path(value: str | Path, hint: str) -> Path:
    """An argument's or option's value as a path, refusing an empty one (a Path makes it '.', "a directory")."""
    if not str(value).strip():
        raise typer.BadParameter(f"an empty path; {hint}")
    return Path(value)


def file_path(value: str | Path) -> Path:
    """A file argument's value (a scenario, a log) as a path."""
    return _path(value, "name a file")


ScenarioArg = Annotated[
    Path,
    typer.Argument(
        help="Scenario TOML file, e.g. scenarios/paper_example1.toml.",
        show_default=False,
        metavar="SCENARIO",
        parser=file_path,
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        metavar="KEY=VALUE",
        help="Override a scenario value by dotted key, e.g. --set estimation.consensus_gain=0 "
        "(value parsed as TOML). Repeatable.",
        show_default=False,
    ),
]
AllowLargeOpt = Annotated[
    bool,
    typer.Option(
        "--allow-large",
        help="Run even when the up-front estimate says it takes over an hour, writes over "
        "10 GB, or does not fit the free memory or disk.",
    ),
]
FpsOpt = Annotated[int, typer.Option(metavar="N", help="Video frames per second of simulated time.")]
ResOpt = Annotated[str, typer.Option(metavar="WxH", help="Video size WIDTHxHEIGHT (even numbers, at most 1920x1080).")]
CamOpt = Annotated[
    str,
    typer.Option(
        metavar="NAME",
        help="Video camera: overview, group (chase view), topdown or target (down on the target and the estimates).",
    ),
]


def out_path(value: str | Path) -> Path:
    """``--out``'s value: a directory's path."""
    return _path(value, "give a directory, e.g. --out out/run1")


def video_path(value: str | Path) -> Path:
    """``render --out``'s value: a video file's path."""
    return _path(value, "give a video file, e.g. --out out/top.mp4")


def load(
    scenario: Path, overrides: list[str] | None, duration: float | None = None, seed: int | None = None
) -> Scenario:
    """The scenario file with ``--set`` overrides, ``--duration`` and ``--seed`` applied (validated;
    a bad ``--duration`` or ``--seed`` is said to be the option's, not the file's)."""
    extra = list(overrides or [])
    options = {"run.duration_s": ("--duration", duration), "run.seed": ("--seed", seed)}
    extra += [f"{key}={value!r}" for key, (_, value) in options.items() if value is not None]
    try:
        return load_scenario(scenario, extra or None)
    except ScenarioError as e:
        option, value = options.get(e.key, ("", None))
        if value is not None:
            raise ScenarioError(option, "", f"{e.reason} (it sets {e.key} of {scenario})") from None
        sets = list(overrides or [])
        if sets and e.source == str(scenario) and not any(o.partition("=")[0].strip() == e.key for o in sets):
            # (a check across keys names one the file may not set, e.g. the period against the --set physics
            # step: said where the file alone passes, so the --set is what broke it)
            try:
                load_scenario(scenario)
            except ScenarioError:
                raise e from None
            raise ScenarioError(e.source, e.key, f"{e.reason} (with --set {', --set '.join(sets)})") from None
        raise


def prepare_out(out: Path, option: str = "--out") -> Path:
    """Create the output directory ``out`` (and its parents), or say in one
    line why it cannot be: empty, a file, below a file, not writable."""
    if not str(out).strip():
        fail(f"{option}: an empty path; give a directory, e.g. {option} out/run1")
    if out.exists() and not out.is_dir():
        fail(f"{out}: {option}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        fail(f"{out}: {option}: cannot create the directory: {e.strerror}")
    if not os.access(out, os.W_OK | os.X_OK):
        fail(f"{out}: {option}: not writable")
    return out


def clear_earlier_analysis(out: Path) -> None:
    """Remove an earlier ``analyze``'s outputs from ``out`` before an analysis or a
    run writes its own: its figures, metrics.json and report.html would otherwise
    stay beside the new outputs (another run's figures in a report that looks
    whole, when the new analysis is stopped or has fewer runs; an analysis of the
    run before beside a new run's summary). Only a directory an analysis wrote
    (its metrics.json or report.html) is cleared, and in it only the names an
    analysis writes (at the top and in its ``runK/``)."""
    from ..analysis.figures import COMPARISON_FIGURES, FIGURES

    if not ((out / "metrics.json").is_file() or (out / "report.html").is_file()):
        return
    figures = [f"{n}.{ext}" for n in (*FIGURES, *COMPARISON_FIGURES) for ext in ("png", "svg")]
    names = [out / n for n in ("metrics.json", "report.html", *figures)]
    runs = sorted(d for d in out.glob("run*") if d.is_dir() and d.name[3:].isdigit())
    names += [d / n for d in runs for n in figures]
    gone = 0
    for f in names:
        for g in (f, partial_path(f)):
            if g.is_file():
                g.unlink()
                gone += 1
    for d in runs:  # (emptied: an earlier analysis's; a directory with anything else in it stays)
        if not any(d.iterdir()):
            d.rmdir()
    if gone:
        warn(f"{out}: removed an earlier analysis's {gone} files (metrics.json, report.html, figures)")


@contextlib.contextmanager
def claimed(d: Path, busy: str) -> Iterator[None]:
    """Hold an exclusive lock on the directory ``d`` while this command writes
    into it, or fail with ``busy`` (one line) where another process holds it.

    Two runs into one --out wrote into the same run.mcap.partial (a log no
    reader could open, and a run that failed at its end); ``recover`` of a
    live run's .partial deleted the file it was writing. The lock is a POSIX
    record lock on a file named for ``d`` (its device and inode, so a
    directory reached by two paths is one) in the temporary directory's
    ``mjtrack-locks/``, open to every user: it goes with the process however
    it ends, is not inherited by the recorders' forked workers (a lock on
    ``d`` itself, flock, was: a second run in the same process found it
    held), and leaves nothing in ``d``. Where the lock cannot be taken for
    another reason (no writable temporary directory, a file system without
    locks) the command runs unlocked, as before; and two machines sharing
    ``d`` over a network each have their own temporary directory."""
    import errno
    import tempfile

    where = Path(tempfile.gettempdir()) / "mjtrack-locks"
    st = os.stat(d)
    try:
        if not where.is_dir():
            where.mkdir(exist_ok=True)
            os.chmod(where, 0o1777)  # (every user's runs lock here: the umask would keep others out)
        fd = os.open(where / f"{st.st_dev:x}-{st.st_ino:x}.lock", os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:  # (no writable temporary directory: run unlocked, as before)
        yield
        return
    try:
        with contextlib.suppress(OSError):
            os.fchmod(fd, 0o666)  # (the umask's cut: another user opens it too; only its owner can widen it)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EACCES):  # held by another process
                fail(busy)
            # (ENOLCK and the like, a file system without locks: run unlocked)
        yield
    finally:
        os.close(fd)


def check_plants(scenarios: Sequence[Scenario], plants: Sequence[str]) -> None:
    """Refuse, before anything runs, a scenario that one of ``plants`` cannot
    run (:func:`~mjtrack.sim.scenario.check_plant`: one line naming the key)."""
    from ..sim.scenario import check_plant

    for s in scenarios:
        for p in plants:
            check_plant(s, p)


def costliest(scenarios: Sequence[Scenario], plants: Sequence[str]) -> tuple[Scenario, str]:
    """The scenario of a sweep's grid and the plant whose run is estimated to
    take longest (its links count as well as its UAVs and ticks: a grid over
    the range or the spacing is not one of equal runs; and MuJoCo's runs cost
    more than kinematic ones, whichever plant comes first)."""
    from ..sim.budget import estimate

    pairs = [(s, p) for s in scenarios for p in plants]
    return max(pairs, key=lambda sp: estimate(sp[0], sp[1], False).wall_s)


def check_budget(
    s: Scenario,
    plant: str,
    recorders: bool,
    out: Path | None,
    allow_large: bool,
    runs: int = 1,
    workers: int = 1,
    video: tuple[int, int, int] | None = None,
    cores: int | None = None,
) -> None:
    """Refuse a run that cannot fit, and a huge one without ``--allow-large``
    (``runs`` of them by ``workers`` processes on ``cores`` cores: see
    :meth:`~mjtrack.sim.budget.Budget.of_runs`).

    The output directory ``out`` is created first (:func:`prepare_out`): a
    path that cannot be a directory fails for that reason, not for the free
    space of whatever lies above it. A refused run leaves no directory of its
    own making behind."""
    from ..sim.budget import estimate, problems

    created: list[Path] = []
    if out is not None:
        missing = out.absolute()
        while not missing.exists() and missing != missing.parent:
            created.append(missing)
            missing = missing.parent
        prepare_out(out)
    b = estimate(s, plant, recorders, video=video).of_runs(runs, workers, cores)
    issues = problems(b, out, allow_large)
    if issues:
        for d in created:  # (deepest first; each is still empty)
            with contextlib.suppress(OSError):
                d.rmdir()
        fail(f"{s.source}: this run " + "; it ".join(issues) + "; pass --allow-large to run it anyway")


def video_options(fps: int, resolution: str, camera: str, start_s: float = 0.0, end_s: float | None = None) -> Any:
    from ..record.video import VideoOptions

    try:
        w, h = (int(x) for x in resolution.lower().split("x"))
    except ValueError:
        fail(f"--resolution: {resolution!r} is not WIDTHxHEIGHT, e.g. 640x480")
    end = math.inf if end_s is None else end_s
    opts = VideoOptions(width=w, height=h, fps=fps, camera=camera, start_s=start_s, end_s=end)
    try:
        opts.check()
    except ValueError as e:
        fail(f"--{e}")
    return opts


def progress_mode(flag: bool) -> str:
    """How the command shows progress (``--progress/--no-progress``): a bar on a
    terminal, a line every few seconds elsewhere, or nothing (see :mod:`mjtrack.progress`)."""
    from ..progress import progress_mode as mode

    return mode(flag)


ProgressOpt = Annotated[
    bool,
    typer.Option(
        "--progress/--no-progress",
        help="Progress on stderr: a bar on a terminal, otherwise a line every 10 s "
        "(MJTRACK_PROGRESS=bar|lines|off overrides).",
    ),
]
