"""Running recorders beside the simulation, in worker processes.

:class:`Recorders` is a simulation consumer. It batches step records into
:class:`~mjtrack.sim.fields.TickBatch` es and ships each batch (pickled
once) over pipes to forked workers: in large teams one per sink (MCAP,
Rerun), so that the sinks do not wait for each other, in small ones one for
both (see :class:`Recorders`). The protobuf and arrow work runs beside the
loop, and the loop's numbers cannot depend on the recorders (they only ever
see copies).

Files are written as ``NAME.partial`` and renamed when closed. On Ctrl-C
the workers (which ignore SIGINT and SIGTERM, so that a signal to the
whole process group does not kill them first) still close their sinks, so the files are
finalised and say ``completed = false``. If a worker dies or a sink fails,
:class:`RecorderError` names the files left incomplete.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import gc
import multiprocessing as mp
import os
import shutil
import traceback
import weakref
from multiprocessing.reduction import ForkingPickler
from pathlib import Path
from typing import Any, NoReturn

from ..files import partial_path
from ..sim.batching import TickConsumer
from ..sim.loop import ignore_stop_signals, stop_signals_held
from ..sim.records import RunEnd, RunHeader

__all__ = ["Recorders", "RecorderError", "SINKS", "open_sink"]

#: Scheduling niceness of the recorder workers (see ``os.nice``).
WORKER_NICENESS = 10

#: Teams up to this many UAVs get one worker for all sinks (see Recorders).
SHARED_WORKER_MAX_N = 64

#: sink name -> output file name.
SINKS = {"mcap": "run.mcap", "rerun": "run.rrd"}


class RecorderError(RuntimeError):
    """A recorder failed; ``incomplete`` lists the files it left unfinished."""

    def __init__(self, message: str, incomplete: list[Path]):
        super().__init__(message)
        self.incomplete = incomplete


def open_sink(name: str, path: Path, header: RunHeader):
    if name == "mcap":
        from .mcap_writer import McapSink

        return McapSink(path, header)
    if name == "rerun":
        from .rerun_writer import RerunSink

        return RerunSink(path, header)
    raise ValueError(f"unknown recorder {name!r}; choose from {', '.join(SINKS)}")


def describe(e: BaseException, path: Path | None = None) -> str:
    """One line for a recorder's failure: the file and the system's reason for
    an OSError (a full disk, a read-only or vanished directory), else the
    exception's type and message."""
    if isinstance(e, OSError) and e.strerror:
        where = e.filename or path
        return f"{where}: {e.strerror}" if where else e.strerror
    msg = f"{path}: {type(e).__name__}: {e}" if path else f"{type(e).__name__}: {e}"
    if path is not None:  # a writer that hides the system's reason (Rerun's file thread): is the disk full?
        with contextlib.suppress(OSError):
            free = shutil.disk_usage(Path(path).parent).free
            if free < 1 << 20:
                msg += f" (No space left on device: {free} bytes free)"
    return msg


class _SinkSet:
    """The sinks of one run, driven the same way in-process or in the worker."""

    def __init__(self, paths: dict[str, Path], header: RunHeader):
        self.paths = paths
        self.sinks = {}
        for name, path in paths.items():
            try:
                self.sinks[name] = open_sink(name, partial_path(path), header)
            except Exception as e:
                raise RecorderError(describe(e, partial_path(path)), []) from e

    def write(self, ticks) -> None:
        for s in self.sinks.values():
            s.write(ticks)

    def close(self, end: RunEnd) -> list[str]:
        """Close every sink (even if one fails) and rename the finished files."""
        errors = []
        for name, s in self.sinks.items():
            try:
                s.close(end)
                os.replace(partial_path(self.paths[name]), self.paths[name])
            except Exception as e:  # keep closing the others
                errors.append(describe(e, partial_path(self.paths[name])))
        return errors


def _abandoned(reason: str) -> RunEnd:
    """The end a recorder writes when its run did not tell it how it ended."""
    return RunEnd(completed=False, ticks=-1, wall_time_s=float("nan"), reason=reason)


def _serve(conn, paths, header, parent: int) -> None:
    """Worker loop: open sinks, write ticks as they come, close on request."""
    # Everything inherited from the parent stays out of this process's garbage
    # collections: traversing it would touch, and so copy, every page of the
    # parent's heap (measured: the MCAP worker's CPU doubled after a few runs).
    gc.freeze()
    with contextlib.suppress(OSError), open("/proc/self/comm", "w") as f:  # a name for top and ps: mjtrack-mcap
        f.write("mjtrack-" + "+".join(paths))
    ignore_stop_signals()  # the parent decides when to stop
    try:  # below the loop: on a busy machine the simulation keeps its core and the recorders catch up
        os.nice(WORKER_NICENESS)
    except (AttributeError, OSError):
        pass
    if "rerun" in paths and not os.environ.get("MJTRACK_DEBUG"):
        # Rerun's Rust side logs to stderr in colour ("Dropping data ..."): its
        # failures reach the parent as messages instead (below).
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
        os.close(devnull)
    sinks = None
    try:
        sinks = _SinkSet(paths, header)
        while True:
            if not conn.poll(1.0):
                if not _alive(parent):  # parent gone without a word: finalise what we have
                    sinks.close(_abandoned("the simulation's process ended without closing the log (killed?)"))
                    return
                continue
            kind, payload = conn.recv()
            if kind == "ticks":
                sinks.write(payload)
                conn.send(("ack", None))  # written and handed to the OS: the parent may send the next
            elif kind == "close":
                errors = sinks.close(payload)
                conn.send(("error", "; ".join(errors)) if errors else ("ok", None))
                return
    except Exception as e:
        msg = str(e) if isinstance(e, RecorderError) else describe(e, partial_path(next(iter(paths.values()))))
        if os.environ.get("MJTRACK_DEBUG"):
            msg += "\n" + traceback.format_exc()
        if sinks is not None:
            with contextlib.suppress(Exception):  # (on a full disk, closing fails as well)
                sinks.close(_abandoned(f"the recorder failed: {msg}"))
        with contextlib.suppress(OSError):
            conn.send(("error", msg))


#: Threads of this process that forking is known to survive: the interpreter's
#: own (and numpy's BLAS pool, which names none), and those ``import rerun``
#: starts in every recording parent (its async runtime and allocator).
_FORK_SAFE_THREADS = {"tokio-rt-worker", "jemalloc_bg_thd"}


def _start_method() -> str:
    """How to start the workers: ``fork`` (cheap: they inherit the imports),
    unless native libraries have threads of their own running in this process
    (Ray's gRPC, Mesa's rasterisers, a Rerun recording or reader used here):
    a forked child gets their locks but not their threads, and a worker has
    been seen to wait forever on one. Then ``forkserver``: the workers fork
    from a clean server process (started once, importing the sinks once)."""
    try:
        tasks = os.listdir("/proc/self/task")
        with open("/proc/self/comm") as f:
            main = f.read().strip()
        names = set()
        for t in tasks:
            with contextlib.suppress(OSError), open(f"/proc/self/task/{t}/comm") as f:
                names.add(f.read().strip())
    except OSError:  # not Linux: fork where it exists
        return "fork"
    if not names - _FORK_SAFE_THREADS - {main}:
        return "fork"
    mp.set_forkserver_preload([__name__, f"{__package__}.mcap_writer", f"{__package__}.rerun_writer"])
    return "forkserver"


def _alive(pid: int) -> bool:
    """Whether process ``pid`` still exists."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


#: Workers that finished their files and are exiting (see Recorders.close).
_EXITING: list[Any] = []
#: The Recorders whose workers run, to close if Python exits first (see _close_at_exit).
_OPEN: weakref.WeakSet[Recorders] = weakref.WeakSet()
_AT_EXIT: list[bool] = []


def _close_at_exit(rec: Recorders) -> None:
    """Close ``rec``'s workers if Python exits before it is closed (a script that
    never finishes its run): they ignore SIGTERM (see
    :func:`~mjtrack.sim.loop.ignore_stop_signals`), which is how
    multiprocessing's own exit handler stops daemon processes before it waits
    for them. Registered after that handler (once workers have started), so
    it runs first."""
    _OPEN.add(rec)
    if not _AT_EXIT:
        atexit.register(_close_left_open)
        _AT_EXIT.append(True)


def _close_left_open() -> None:
    for r in list(_OPEN):
        r._terminate()


def _reap(wait_s: float = 0.0) -> None:
    """Join the workers of earlier runs that have exited, waiting up to ``wait_s``
    for each still exiting (0: none; the benchmark waits, to count their CPU)."""
    for proc in list(_EXITING):
        if wait_s:
            proc.join(wait_s)
        if not proc.is_alive():  # (is_alive reaps an exited child)
            proc.join()
            _EXITING.remove(proc)


_NO_DIR = "the output directory does not exist (create it first, e.g. Path(out).mkdir(parents=True))"


class Recorders(TickConsumer):
    """Simulation consumer writing ``run.mcap`` and/or ``run.rrd`` into ``out_dir``.

    Args:
        out_dir: output directory (must exist).
        sinks: names from :data:`SINKS`.
        background: run the sinks in worker processes, forked (from a forkserver
            where other native threads run here: see _start_method; default where fork
            exists); False runs them inline (same files, slower loop).
        batch: ticks per message to the workers.
        workers: worker processes, the sinks shared out among them. Default:
            one for all sinks in teams of up to :data:`SHARED_WORKER_MAX_N`
            UAVs, where each sink's work is small and a second worker mostly
            adds its fixed costs (a fork, an exit, a copy and unpickling of
            every batch); one per sink in larger teams, where the sinks'
            work runs side by side (measured under load on 2 cores: Example 1
            added 0.61x with one worker against 0.71x with two; N = 1024 ran
            0.46x as fast with one, 0.51x with two).
    """

    def __init__(
        self,
        out_dir: str | Path,
        sinks=("mcap", "rerun"),
        background: bool | None = None,
        batch: int = 25,
        workers: int | None = None,
    ):
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and not self.out_dir.is_dir():  # say so now, not as a worker that stopped
            raise NotADirectoryError(errno.ENOTDIR, "the output directory is a file", str(self.out_dir))
        if not self.out_dir.is_dir():
            raise FileNotFoundError(errno.ENOENT, _NO_DIR, str(self.out_dir))
        for s in sinks:
            if s not in SINKS:
                raise ValueError(f"unknown recorder {s!r}; choose from {', '.join(SINKS)}")
        self.paths = {s: self.out_dir / SINKS[s] for s in sinks}
        self.background = ("fork" in mp.get_all_start_methods()) if background is None else background
        self.batch = batch
        self.workers = workers

    @property
    def files(self) -> list[Path]:
        return list(self.paths.values())

    def open(self, header: RunHeader) -> None:
        _reap()
        if not self.background:
            self._sinks = _SinkSet(self.paths, header)
            return
        if "mcap" in self.paths:  # import in the parent, so the forks inherit them
            from . import mcap_writer  # noqa: F401
        if "rerun" in self.paths:
            from . import rerun_writer  # noqa: F401
        ctx: Any = mp.get_context(_start_method())  # (fork or forkserver: both have Process)
        self._workers = {}  # sink names ("mcap+rerun" for a worker with both) -> (connection, process)
        names = list(self.paths)
        w = self.workers or (1 if header.n <= SHARED_WORKER_MAX_N else len(names))
        w = max(1, min(len(names), w))
        groups = [names[k::w] for k in range(w)]
        self._in_flight = {"+".join(g): 0 for g in groups}  # batches sent and not yet written
        self._interrupted = False  # a reply was cut short by a signal (see ship)
        for g in groups:
            name = "+".join(g)
            conn, child = ctx.Pipe()
            paths = {s: self.paths[s] for s in g}
            args = (child, paths, header, os.getpid())
            proc = ctx.Process(target=_serve, args=args, daemon=True, name=f"mjtrack-{name}")
            proc.start()
            child.close()
            self._workers[name] = (conn, proc)
        _close_at_exit(self)

    def ship(self, ticks) -> None:
        if not self.background:
            self._sinks.write(ticks)
            return
        # Pickled once for every worker; protocol 5 writes each array's buffer in
        # one piece (protocol 4, the default, went through a bytes copy: 2.4x the
        # time, about 12 ms a batch at N = 1024). recv() reads any protocol.
        if self._interrupted:  # (the replies can no longer be read: close() stops the workers)
            return
        data = ForkingPickler.dumps(("ticks", ticks), protocol=5)
        for name, (conn, proc) in self._workers.items():
            # At most one batch in flight per worker: wait for the last one to be
            # written (its "ack") before sending this one, so a hard kill loses at
            # most that batch and the one being filled; a worker that failed says
            # so instead.
            while self._in_flight[name]:
                try:
                    kind, msg = conn.recv()
                except (EOFError, OSError):
                    self._fail(self._worker_error(name, conn, proc))
                except BaseException:  # a signal in the middle of a reply: what follows on the pipe is unreadable
                    self._interrupted = True
                    raise
                if kind == "ack":
                    self._in_flight[name] -= 1
                else:
                    self._fail(str(msg))
            try:
                with stop_signals_held():  # (a signal halfway through a message would garble the worker's input)
                    conn.send_bytes(data)
            except (BrokenPipeError, OSError):
                self._fail(self._worker_error(name, conn, proc))
            self._in_flight[name] += 1

    def close(self, end: RunEnd) -> None:
        if not self.background:
            errors = self._sinks.close(end)
            if errors:
                raise RecorderError("; ".join(errors), self._incomplete())
            return
        if self._interrupted:  # a reply was cut short by a signal: no more talk, the workers close as abandoned
            self._terminate(grace_s=2.0)
            return
        try:
            self._close_workers(end)
        except BaseException as e:
            if not isinstance(e, Exception):  # interrupted while they finish (a second Ctrl-C): stop them now
                self._terminate(grace_s=2.0)
            raise
        _OPEN.discard(self)

    def _close_workers(self, end: RunEnd) -> None:
        for conn, _ in self._workers.values():
            try:
                conn.send(("close", end))
            except (BrokenPipeError, OSError):
                pass  # reported below
        errors = []
        for name, (conn, proc) in self._workers.items():
            try:
                kind, msg = conn.recv()
                while kind == "ack":  # (the last batch's)
                    kind, msg = conn.recv()
            except (EOFError, OSError):
                kind, msg = "error", self._worker_error(name, conn, proc)
            conn.close()
            if kind != "ok":
                proc.join(timeout=60)
                errors.append(msg)
            else:
                # "ok" comes after the sink closed and renamed its file: the run's
                # files are complete. The worker's exit (tearing down a forked copy
                # of this process, 10-25 ms) overlaps what the caller does next;
                # it is reaped later (_reap), at the latest when Python exits.
                _EXITING.append(proc)
        if errors:
            self._fail("; ".join(errors))

    @staticmethod
    def _worker_error(name: str, conn: Any, proc: Any) -> str:
        """What a worker that stopped said about it (its message on the pipe), or how it ended."""
        try:
            while conn.poll(2.0):
                kind, msg = conn.recv()
                if kind == "error":
                    return str(msg)
        except (EOFError, OSError):
            pass
        proc.join(timeout=2.0)
        code = proc.exitcode
        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit status {code}"
        return f"the {name} recorder process stopped ({how})"

    def _incomplete(self) -> list[Path]:
        return [p for p in (partial_path(q) for q in self.paths.values()) if p.exists()]

    def _fail(self, msg: str) -> NoReturn:
        self._terminate()
        raise RecorderError(f"recorder failed: {msg}", self._incomplete())

    def _terminate(self, grace_s: float = 10.0) -> None:
        """Stop every worker still running (after one failed, the run ends; or it
        was interrupted): each is asked to close its files as abandoned, and
        killed if it has not within ``grace_s``."""
        for conn, _proc in getattr(self, "_workers", {}).values():
            with contextlib.suppress(OSError, ValueError):
                conn.send(("close", _abandoned("the recording was stopped before the run ended")))
        for _conn, proc in getattr(self, "_workers", {}).values():
            proc.join(timeout=grace_s)
            if proc.is_alive():
                proc.kill()
                proc.join()
        _OPEN.discard(self)  # (last: an interruption above leaves them to the exit handler)
        self._workers = {}
