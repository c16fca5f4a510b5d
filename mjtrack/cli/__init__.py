"""The ``mjtrack`` command line.

    mjtrack run SCENARIO [--out DIR] [--duration S] [--seed N] [--set KEY=VALUE ...] [--plant NAME]
                [--no-mcap] [--no-rerun] [--video [--fps N] [--resolution WxH] [--camera NAME]]
    mjtrack view SCENARIO|RUN.mcap [--set KEY=VALUE ...] [--speed X] [--camera NAME] [--pause-at S]
    mjtrack render RUN.mcap [--out FILE.mp4] [--fps N] [--resolution WxH] [--camera NAME]
    mjtrack analyze RUN.mcap [MORE.mcap ...] --out DIR
    mjtrack export RUN.mcap --format csv|parquet [--out DIR]
    mjtrack recover RUN.mcap.partial [--out RUN.mcap]
    mjtrack fidelity SCENARIO [--grid KEY=V1,V2 ...] [--seeds S] [--engine local|ray|serial] [--out DIR]
    mjtrack sweep SCENARIO [--seeds N] [--grid KEY=V1,V2 ...] [--plant P1,P2] [--workers K]
                  [--engine local|ray|serial] [--address RAY_ADDRESS] --out DIR
    mjtrack scenario SCENARIO [--set KEY=VALUE ...]     # print the resolved scenario

(run, fidelity and sweep also take --allow-large, past the up-front estimate's
refusal; the long-running commands --no-progress; each command's --help has all.)

One error path (:func:`main`): every expected failure (a usage error, a bad
scenario, an unreadable input, an output that cannot be written, a full disk,
a run that diverged) ends with one line on stderr, ``error: WHAT: REASON``,
and exit status 2; Ctrl-C and SIGTERM stop a run between ticks, finalise its
files and exit 130 and 143. Anything unexpected is one line and exit 1, with
the traceback only under ``MJTRACK_DEBUG=1``. Outputs are written to
``NAME.partial`` and renamed into place, so a file that exists is complete;
a ``.partial`` file left behind is named in the error.

The command modules (run, view, logs, experiments, common) do not use
``from __future__ import annotations``: typer reads every command's
signature with ``typing.get_type_hints`` at each start, and evaluating
string annotations cost 8 of the 13 ms that takes.
"""

from __future__ import annotations

import os
import signal
import sys
import warnings
from typing import Any

import typer
from typer.exceptions import Abort, Exit, TyperException

from .. import no_gl_in_process
from ..__main__ import caused_by_interrupt
from ..sim.scenario import ScenarioError
from .common import CliError, app

# The commands register in the order --help lists them: run and scenario, view, the logs', the experiments'.
# isort: off
from . import run  # noqa: F401
from . import view  # noqa: F401
from . import logs  # noqa: F401
from . import experiments  # noqa: F401

# isort: on

__all__ = ["app", "main", "CliError"]


_warned: set[str] = set()  # the warnings this command has printed


def _show_warning(message: Any, category: Any, filename: str, lineno: int, file: Any = None, line: Any = None) -> None:
    """A warning as one line, once a command (fidelity's runs warned of the same late fault once each)."""
    from ..progress import print_line

    text = f"warning: {message}"
    if text not in _warned:
        _warned.add(text)
        print_line(text)


_signalled: list[int] = []  # the stop signals delivered (typer turns any KeyboardInterrupt into a bare 130)


def _on_sigterm(signum: int, frame: Any) -> None:
    from ..sim.loop import RunInterrupted

    _signalled.append(signum)
    raise RunInterrupted(signum)


def _usage_line(e: TyperException) -> str:
    ctx = getattr(e, "ctx", None)
    where = f" (see {ctx.command_path} --help)" if ctx is not None else ""
    return f"{e.format_message()}{where}"


def main(argv: list[str] | None = None) -> int:
    """Console entry point: runs the app and turns every failure into one line."""
    args = sys.argv[1:] if argv is None else argv
    _signalled.clear()  # (a process may run several commands: tests, scripts)
    _warned.clear()
    if next((a for a in args if not a.startswith("-")), None) != "view":
        # Only the live viewer draws in this process (videos render in worker processes).
        no_gl_in_process()
    from ..sim.loop import RunInterrupted

    warnings.showwarning = _show_warning
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:  # stop like Ctrl-C does: between ticks, files finalised
        signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        rv = app(args=args, standalone_mode=False, prog_name="mjtrack")
        if isinstance(rv, int) and rv:  # typer turns a Ctrl-C that escapes a command into a return of 130
            if rv == 130 and _signalled:  # (SIGTERM's RunInterrupted is a KeyboardInterrupt to typer)
                typer.echo(f"error: stopped by {signal.Signals(_signalled[-1]).name}", err=True)
                return 128 + _signalled[-1]
            if rv == 130:
                typer.echo("error: interrupted", err=True)
            return rv
    except CliError as e:
        typer.echo(f"error: {e}", err=True)
        return e.code
    except ScenarioError as e:
        typer.echo(f"error: {e}", err=True)
        return 2
    except TyperException as e:  # typer's own copies of click's usage errors
        if type(e).__name__ == "NoArgsIsHelpError":  # (typer has printed the help on stdout)
            ctx = getattr(e, "ctx", None)
            typer.echo(f"error: no command given (see {ctx.command_path if ctx else 'mjtrack'} --help)", err=True)
            return 2
        typer.echo(f"error: {_usage_line(e)}", err=True)
        return 2
    except Exit as e:
        return e.exit_code
    except RunInterrupted as e:
        typer.echo(f"error: stopped by {signal.Signals(e.signum).name}", err=True)
        return 128 + e.signum
    except (KeyboardInterrupt, Abort):
        typer.echo("error: interrupted", err=True)
        return 130
    except OSError as e:  # an output that cannot be written: a full disk, a read-only or vanished directory
        what = f"{e.filename}: " if e.filename else ""
        if e.filename and e.filename2:  # (a rename: both names, the target is usually the one in the way)
            what = f"{e.filename} -> {e.filename2}: "
        typer.echo(f"error: {what}{e.strerror or e}", err=True)
        return 2
    except Exception as e:
        if caused_by_interrupt(e):  # a Ctrl-C that a library turned into its own error (an import cut short)
            typer.echo("error: interrupted", err=True)
            return 130
        if os.environ.get("MJTRACK_DEBUG"):
            raise
        typer.echo(f"error: internal: {type(e).__name__}: {e} (set MJTRACK_DEBUG=1 for a traceback)", err=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
