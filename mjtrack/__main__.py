"""The ``mjtrack`` command: ``python -m mjtrack`` and the console script.

Not :func:`mjtrack.cli.main` directly, because of the garbage collector:
importing the CLI creates about 66 000 tracked objects (pydantic's models of
the scenario, typer, numpy, MuJoCo's bindings), and Python's cyclic
collector walks all of them on each of its full passes, many times during
the imports and again during the run. With the collector off for the imports and what they made
frozen out of its passes (``gc.freeze``), Example 1's cold start took
0.07-0.09 s beyond the import floor instead of 0.18-0.22 s (medians of 8
alternating rounds). The collector is on again for the command itself.
"""

import gc
import sys


def caused_by_interrupt(e: BaseException) -> bool:
    """Whether a KeyboardInterrupt is in ``e``'s chain of causes (a C extension's
    import cut short by Ctrl-C raises ImportError from it). Here, not in the CLI:
    the CLI's own imports need it."""
    seen: set[int] = set()
    cur: BaseException | None = e
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return True
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return False


def main() -> int:
    collecting = gc.isenabled()
    gc.disable()
    try:
        from .cli import main as cli_main
    except BaseException as e:  # Ctrl-C while the command starts: as one between ticks
        if not caused_by_interrupt(e):
            raise
        sys.stderr.write("error: interrupted\n")
        return 130
    finally:
        gc.freeze()
        if collecting:
            gc.enable()
    return cli_main()


if __name__ == "__main__":
    sys.exit(main())
