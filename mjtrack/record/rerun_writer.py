"""``run.rrd``: the run as a Rerun recording, saved without a viewer.

Entities (timeline ``sim_time``, a duration in seconds from 0):

    world/target            Points2D   true target (red)
    world/target/path       LineStrips2D  the target's true path so far, its 1 s knots (sent each second)
    world/target/path/head  LineStrips2D  from its newest knot to the target (each tick)
    world/uavs              Points2D   UAVs, one colour each, labelled uav{i}
    world/uavs/trails       LineStrips2D  last 30 s of each UAV's path, its 1 s knots (sent each second)
    world/uavs/trails/head  LineStrips2D  from each trail's newest knot to the UAV (each tick)
    world/links/initial     LineStrips2D  links of G_0 (blue, thick)
    world/links/other       LineStrips2D  links formed later (grey, thin)
    world/links/lost        LineStrips2D  links whose packet did not get through this tick (orange; faults)
    world/uavs/failed       Points2D   failed UAVs (grey; faults)
    world/uavs/unresolved   Points2D   yellow halo: the safety layer found no command keeping every barrier
    world/estimates         Points2D   each UAV's estimate of the target
    world/estimates/ellipses  LineStrips2D  their 2-sigma ellipses (32-gons; 16-gons beyond 64 UAVs)
    plots/error/mean, plots/error/uav   Scalars  estimation error, m
    plots/error/METHOD                  Scalars  a shadow estimator's mean error, m
    plots/distance/min_pair             Scalars  closest pair, m (with R and r)
    plots/distance/max_initial_link     Scalars  largest initial-link length, m
    plots/claims/pairs_within_r, plots/claims/initial_links_beyond_R   Scalars  how far each safety claim fails
    plots/lambda2, plots/n_links, plots/centre_target_distance
    plots/network/delivery_ratio, plots/network/message_age   (runs with faults)
    plots/distance/min_failed           Scalars  closest approach of a live UAV to a failed one, m (runs with faults)

Everything is buffered and sent column-wise (``send_columns``) every
``flush_ticks`` ticks (200, fewer in large teams: every batch from N = 512)
and at the end; the geometry (ellipses, link segments) is computed per batch of ticks, vectorised over ticks and UAVs.
Rerun writes the file through a pipe that a thread of ours copies into
``run.rrd`` (:class:`_FilePump`: Rerun's own file writer hangs on a full disk).
The default blueprint opens on the map beside the error, distance,
claims' extent (pairs within r, initial links beyond R), lambda_2, link-count
and centre-target distance plots. Units: m, s.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import select
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pandas  # noqa: F401  rerun's arrow conversion imports it lazily on first save (0.2 s); import
import rerun as rr  # it here so a forked recorder worker starts warm
import rerun.blueprint as rrb

from ..sim.fields import TickBatch
from ..sim.records import RunEnd, RunHeader
from ..style import (
    FAILED_UAV_RGBA,
    INITIAL_LINK_RGBA,
    LOST_LINK_RGBA,
    OTHER_LINK_RGBA,
    SAFETY_UNRESOLVED_RGBA,
    TARGET_RGBA,
    uav_colours,
)
from .ellipse import cov_ellipses

__all__ = ["RerunSink", "ENTITIES", "TIMELINE"]

TIMELINE = "sim_time"
TRAIL_S = 30.0
_PATH_KNOTS = 200  # the target's path is drawn with 200-400 knots, however long the run (each tick sends it whole)
ENTITIES = (
    "world/target",
    "world/target/path",
    "world/target/path/head",
    "world/uavs",
    "world/uavs/trails",
    "world/uavs/trails/head",
    "world/links/initial",
    "world/links/other",
    "world/estimates",
    "world/estimates/ellipses",
    "plots/error/mean",
    "plots/error/uav",
    "plots/distance/min_pair",
    "plots/distance/max_initial_link",
    "plots/claims/pairs_within_r",
    "plots/claims/initial_links_beyond_R",
    "plots/lambda2",
    "plots/n_links",
    "plots/centre_target_distance",
)
#: Points of a 2-sigma ellipse (closed: the first repeated), and of a large team's: 16 sides stay within
#: 1.9 % of the ellipse (32: 0.5 %), and halve the ellipses' share of run.rrd, most of a large team's.
_ELLIPSE_PTS, _ELLIPSE_PTS_LARGE, _ELLIPSE_LARGE_N = 33, 17, 64


def _u8(rgba) -> np.ndarray:
    return (np.asarray(rgba, float) * 255).round().astype(np.uint8)


def _strip_array(rows: list[np.ndarray]):
    """Arrow LineStrip2D array of every strip in ``rows`` (each (S, P, 2)),
    built in one pass (rerun's generic converter walks strip by strip)."""
    import pyarrow as pa
    from rerun.components import LineStrip2DBatch

    pts = np.concatenate([r.reshape(-1, 2) for r in rows]).astype(np.float32, copy=False)
    lens = np.concatenate([np.full(r.shape[0], r.shape[1], np.int32) for r in rows])
    offsets = np.concatenate([[0], np.cumsum(lens)]).astype(np.int32)
    inner = pa.FixedSizeListArray.from_arrays(pa.array(pts.reshape(-1)), 2)
    dtype = LineStrip2DBatch._ARROW_DATATYPE
    return pa.ListArray.from_arrays(pa.array(offsets), inner.cast(dtype.value_type), type=dtype)


def blueprint():
    """The default layout: the map beside one time-series view per plot entity (``plots/...``)."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="world", name="Map (top-down, m)"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="plots/error", name="Estimation error (m)"),
                rrb.TimeSeriesView(origin="plots/distance", name="Distances (m)"),
                rrb.TimeSeriesView(origin="plots/claims", name="Pairs within r, initial links beyond R"),
                rrb.TimeSeriesView(origin="plots/lambda2", name="lambda_2"),
                rrb.TimeSeriesView(origin="plots/n_links", name="Links of G(q)"),
                rrb.TimeSeriesView(origin="plots/centre_target_distance", name="Centre-target distance (m)"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def recording_id(header: RunHeader) -> str:
    """The run's Rerun recording id: scenario, seed and plant, and a digest of
    the scenario that ran (with its overrides; canonical TOML, so comments and
    layout do not count). The viewer shows files of the same id as one
    recording: so two ``--set`` variants of a scenario stay two recordings
    side by side, and only the same run repeated merges."""
    md = header.metadata()
    digest = hashlib.sha256(header.scenario().to_toml().encode()).hexdigest()[:8]
    return f"{md.get('scenario', 'run')}-seed{md.get('seed', '0')}-{md.get('plant', '')}-{digest}"


class RerunSink:
    """Writes ``run.rrd`` from a header and ticks (see the module doc)."""

    #: Default flush interval: about this many UAV-ticks (200 ticks at N = 64, every batch of 25 from N = 512).
    FLUSH_UAV_TICKS = 12_800

    def __init__(self, path: str | Path, header: RunHeader, flush_ticks: int | None = None):
        self.rr = rr
        self.path = Path(path)
        self.h = header
        self.rec = rr.RecordingStream("mjtrack", recording_id=recording_id(header))
        layout = blueprint()  # (before the file is opened: nothing to clean up if it fails)
        self._file: _FilePump | None = None
        if os.path.isdir("/dev/fd"):  # (Linux, macOS: see _FilePump)
            self._file = _FilePump(self.path)
            self._file.connect(self.rec, layout)
        else:
            self.rec.save(str(self.path), default_blueprint=layout)
        # Sending is the bulk of this sink's work at large N (arrow conversion and
        # Rerun's encoding): sent at 200 ticks, a 20 s run at N = 1024 did all of
        # it at the end, after the loop, which then waited 0.5 s for the file.
        # Sent every batch there, it runs beside the loop; small teams keep
        # 200 ticks (each send has a fixed cost, 17 entities).
        self.flush_ticks = flush_ticks or min(200, max(1, -(-self.FLUSH_UAV_TICKS // header.n)))
        n = header.n
        self.colours = _u8(uav_colours(n))
        self.labels = [f"uav{i}" for i in range(n)]
        log = self.rec.log
        log(
            "run",
            rr.TextDocument(
                "\n".join(f"{k}: {v}" for k, v in header.metadata().items()) + "\n\nscenario:\n" + header.scenario_toml
            ),
            static=True,
        )
        # Styles are static; per-tick data are only positions and strips.
        log("world/target", rr.Points2D.from_fields(colors=[_u8(TARGET_RGBA)], radii=[8.0]), static=True)
        for key in ("world/target/path", "world/target/path/head"):
            log(key, rr.LineStrips2D.from_fields(colors=[_u8(TARGET_RGBA)], radii=[0.8]), static=True)
        log(
            "world/uavs",
            rr.Points2D.from_fields(colors=self.colours, radii=[7.0], labels=self.labels, show_labels=False),
            static=True,
        )
        for key in ("world/uavs/trails", "world/uavs/trails/head"):
            log(key, rr.LineStrips2D.from_fields(colors=self.colours, radii=[0.8]), static=True)
        log("world/estimates", rr.Points2D.from_fields(colors=self.colours, radii=[3.0]), static=True)
        log("world/estimates/ellipses", rr.LineStrips2D.from_fields(colors=self.colours, radii=[1.0]), static=True)
        log(
            "world/links/initial",
            rr.LineStrips2D.from_fields(colors=[_u8(INITIAL_LINK_RGBA)], radii=[2.0]),
            static=True,
        )
        log("world/links/other", rr.LineStrips2D.from_fields(colors=[_u8(OTHER_LINK_RGBA)], radii=[1.0]), static=True)
        log("world/links/lost", rr.LineStrips2D.from_fields(colors=[_u8(LOST_LINK_RGBA)], radii=[1.5]), static=True)
        log("world/uavs/failed", rr.Points2D.from_fields(colors=[_u8(FAILED_UAV_RGBA)], radii=[9.0]), static=True)
        if header.safety != "none":  # (under the UAV's own dot: a yellow halo round it)
            log(
                "world/uavs/unresolved",
                rr.Points2D.from_fields(colors=[_u8(SAFETY_UNRESOLVED_RGBA)], radii=[12.0], draw_order=29.0),
                static=True,
            )
        log("plots/distance/R", rr.SeriesLines(colors=[[120, 120, 120]], names=["R (comm range)"]), static=True)
        log("plots/distance/r", rr.SeriesLines(colors=[[200, 40, 40]], names=["r (safety)"]), static=True)
        log("plots/error/mean", rr.SeriesLines(colors=[[20, 20, 20]], names=["mean"], widths=[2.5]), static=True)
        within = rr.SeriesLines(colors=[[200, 40, 40]], names=["pairs within r"])
        log("plots/claims/pairs_within_r", within, static=True)
        log(
            "plots/claims/initial_links_beyond_R",
            rr.SeriesLines(colors=[[120, 120, 120]], names=["initial links beyond R"]),
            static=True,
        )
        log("plots/error/uav", rr.SeriesLines(colors=self.colours[:, :3], names=self.labels), static=True)
        self._knots_t: list[float] = []
        self._knots: np.ndarray | None = None  # (N, <= 31, 2): the trails' 1 s knots
        self._knots_target: list[np.ndarray] = []
        th = np.linspace(0, 2 * np.pi, _ELLIPSE_PTS if n <= _ELLIPSE_LARGE_N else _ELLIPSE_PTS_LARGE)
        self._circle = np.stack([np.cos(th), np.sin(th)], axis=1).astype(np.float32)
        self._reset_buffers()
        self._styled: set[str] = set()
        self.ticks = 0

    def _reset_buffers(self) -> None:
        self._t: list[np.ndarray] = []
        self._series: dict[str, list[np.ndarray]] = {}
        # Per entity: (points (S, 2), per-tick counts) pieces.
        self._points: dict[str, list] = {"world/target": [], "world/uavs": [], "world/estimates": []}
        # Per entity: (strips (S, P, 2), per-tick strip counts) pieces.
        self._strips: dict[str, list] = {
            "world/target/path/head": [],
            "world/uavs/trails/head": [],
            "world/estimates/ellipses": [],
            "world/links/initial": [],
            "world/links/other": [],
        }
        # The trails' and the path's knots, sent at the ticks that add one (their own times): (S, P, 2) a tick.
        self._knot_times: list[float] = []
        self._knot_strips: dict[str, list[np.ndarray]] = {"world/target/path": [], "world/uavs/trails": []}
        self._buffered = 0

    def write(self, b: TickBatch) -> None:
        """Buffer a :class:`~mjtrack.sim.fields.TickBatch`; the geometry is
        computed for the whole batch at once."""
        if not len(b):
            return
        K, n = b.q.shape[:2]
        self._t.append(b.t)
        P, S = self._points, self._strips
        per_tick_n = np.full(K, n)
        P["world/target"].append((b.target[:, :2], np.ones(K, int)))
        P["world/uavs"].append((b.q.reshape(-1, 2), per_tick_n))
        P["world/estimates"].append((b.x_hat[:, :, :2].reshape(-1, 2), per_tick_n))
        # 2-sigma ellipses: the unit circle through each ellipse's map [[c ax, -s ay], [s ax, c ay]] (its
        # semi-axes, rotated), moved to the estimate. Written straight into the (K N, P, 2) float32 points
        # Rerun stores: a float64 (K N, 2, P) product, transposed, cost a strided copy and a cast of
        # every point after it (N = 1024: 33 points x 1024 UAVs a tick, about 1 ms a tick of the worker).
        ax, ay, ang = cov_ellipses(b.M[:, :, :2, :2].reshape(-1, 2, 2), 2.0)
        c, s_ = np.cos(ang), np.sin(ang)
        centre = b.x_hat[:, :, :2].reshape(-1, 2).astype(np.float32)
        ell = np.empty((ax.size, self._circle.shape[0], 2), np.float32)
        for d, (u, v) in enumerate(((c * ax, -s_ * ay), (s_ * ax, c * ay))):  # x, then y, of every point
            np.multiply(u.astype(np.float32)[:, None], self._circle[:, 0], out=ell[:, :, d])
            ell[:, :, d] += v.astype(np.float32)[:, None] * self._circle[:, 1]
            ell[:, :, d] += centre[:, d, None]
        S["world/estimates/ellipses"].append((ell, per_tick_n))
        tick_of_link = np.repeat(np.arange(K), np.diff(b.link_offsets))
        faults = "alive" in b.fields  # (a run with faults)
        through = b.link_delivered == 2 if faults else np.ones(b.link_i.size, bool)
        groups = [("initial", b.link_initial & through), ("other", ~b.link_initial & through)]
        if faults:
            groups.append(("lost", ~through))
            failed = ~b.alive
            P.setdefault("world/uavs/failed", []).append((b.q[failed], failed.sum(axis=1)))
        if self.h.safety != "none":
            stuck = b.safety_unresolved
            P.setdefault("world/uavs/unresolved", []).append((b.q[stuck], stuck.sum(axis=1)))
        q32 = b.q.astype(np.float32)  # (the links' ends gathered as Rerun stores them)
        for name, sel in groups:
            kk = tick_of_link[sel]
            seg = np.stack([q32[kk, b.link_i[sel]], q32[kk, b.link_j[sel]]], axis=1)  # (L, 2, 2)
            S.setdefault(f"world/links/{name}", []).append((seg, np.bincount(kk, minlength=K)))
        # Trails and the target's path: 1 s knots, sent only at the tick that adds one, and each tick a head from
        # the newest knot to where each is now (a loop over the batch's ticks). Sending each trail whole every
        # tick (31 points a UAV) was a fifth of a 30 s run.rrd at N = 1024 (161 -> 129 MB), more of a longer
        # one; the head is 2 points a UAV.
        keep = int(TRAIL_S) + 1
        for k in range(K):
            t, q = float(b.t[k]), b.q[k]
            if self._knots is None or t - self._knots_t[-1] >= 1.0 - 1e-9:
                self._knots_t = [t]
                self._knots = (
                    q[:, None].copy()
                    if self._knots is None
                    else np.concatenate([self._knots[:, -(keep - 1) :], q[:, None]], axis=1)
                )
                self._knots_target.append(b.target[k, :2].copy())
                if len(self._knots_target) > 2 * _PATH_KNOTS:  # a long run's path: keep every other knot
                    self._knots_target = self._knots_target[::2]
                self._knot_times.append(t)
                self._knot_strips["world/uavs/trails"].append(self._knots)
                self._knot_strips["world/target/path"].append(np.asarray(self._knots_target)[None])
            S["world/uavs/trails/head"].append((np.stack([self._knots[:, -1], q], axis=1), [n]))
            S["world/target/path/head"].append((np.stack([self._knots_target[-1], b.target[k, :2]])[None], [1]))
        tm = b
        for key, v in (
            ("plots/error/mean", tm.mean_error),
            ("plots/error/uav", tm.error),
            ("plots/distance/min_pair", tm.min_pair_distance),
            ("plots/distance/max_initial_link", tm.max_initial_link_distance),
            *(
                (
                    ("plots/claims/pairs_within_r", tm.pairs_within_r),
                    ("plots/claims/initial_links_beyond_R", tm.initial_links_beyond_R),
                )
                if "pairs_within_r" in b.fields  # (a batch made without the potentials' parameters has none)
                else ()
            ),
            ("plots/lambda2", tm.lambda2),
            ("plots/n_links", tm.n_links),
            ("plots/centre_target_distance", tm.centre_target_distance),
            *((f"plots/error/{m}", b.estimator(m).mean_error) for m in b.methods),  # the shadow estimators
            *(
                (
                    ("plots/network/delivery_ratio", b.delivery_ratio),
                    ("plots/network/message_age", b.message_age),
                    ("plots/distance/min_failed", b.min_failed_distance),
                )
                if faults
                else ()
            ),
        ):
            self._series.setdefault(key, []).append(np.asarray(v, float))
        for m in b.methods:
            if m not in self._styled:
                self.rec.log(
                    f"plots/error/{m}", self.rr.SeriesLines(names=[f"mean ({m}, shadow)"], widths=[1.5]), static=True
                )
                self._styled.add(m)
        self.ticks += K
        self._buffered += K
        if self._buffered >= self.flush_ticks:
            self._flush()

    def _flush(self) -> None:
        if not self._t:
            return
        rr, send = self.rr, self.rec.send_columns
        t = np.concatenate(self._t)
        times = [rr.TimeColumn(TIMELINE, duration=t)]
        for key, pieces in self._points.items():
            pts = np.concatenate([p for p, _ in pieces])
            send(
                key,
                indexes=times,
                columns=rr.Points2D.columns(positions=pts).partition(
                    np.concatenate([np.asarray(c) for _, c in pieces])
                ),
            )
        for key, pieces in self._strips.items():
            send(
                key,
                indexes=times,
                columns=rr.LineStrips2D.columns(strips=_strip_array([p for p, _ in pieces])).partition(
                    np.concatenate([np.asarray(c) for _, c in pieces])
                ),
            )
        if self._knot_times:
            knot_times = [rr.TimeColumn(TIMELINE, duration=np.array(self._knot_times))]
            for key, rows in self._knot_strips.items():
                strips = rr.LineStrips2D.columns(strips=_strip_array(rows))
                send(key, indexes=knot_times, columns=strips.partition([r.shape[0] for r in rows]))
        for key, vals in self._series.items():
            arr = np.concatenate(vals)
            if key in ("plots/lambda2", "plots/network/delivery_ratio", "plots/network/message_age"):
                # sampled or undefined on some ticks: drop the ticks without a value
                ok = ~np.isnan(arr)
                if ok.any():
                    send(
                        key,
                        indexes=[rr.TimeColumn(TIMELINE, duration=t[ok])],
                        columns=rr.Scalars.columns(scalars=arr[ok]),
                    )
                continue
            send(key, indexes=times, columns=rr.Scalars.columns(scalars=arr))
        const = np.ones_like(t)
        send("plots/distance/R", indexes=times, columns=rr.Scalars.columns(scalars=const * self.h.R))
        send("plots/distance/r", indexes=times, columns=rr.Scalars.columns(scalars=const * self.h.r))
        self._reset_buffers()
        if self._file is not None:  # a full disk stops the run at the next send, as the MCAP sink does
            self._file.check()

    def close(self, end: RunEnd) -> None:
        self._flush()
        # how the run ended, as the MCAP's ``mjtrack.end`` metadata says it (wall time, warnings, the reason)
        text = "\n".join(f"{k}: {v}" for k, v in {**end.metadata(), "ticks": str(self.ticks)}.items())
        self.rec.log("run/end", self.rr.TextDocument(text), static=True)
        self.rec.flush()
        self.rec.disconnect()
        if self._file is not None:
            self._file.close()


class _FilePump:
    """The bytes of ``run.rrd``: Rerun writes them into a pipe, and a thread of
    ours copies them into the file.

    Why not ``rec.save(path)``: Rerun 0.41's file writer thread stops at its
    first failed write (a full disk), and then ``flush``, ``disconnect``,
    ``RecordingStream.__del__`` and Rerun's exit hook can wait forever
    (measured on a 64 KiB tmpfs: the recorder worker hung in ``flush``, and
    with a bounded flush in ``__del__``; a plain script hung at exit). A pipe
    never fails, so Rerun always finishes; this thread keeps the file's first
    OSError (naming the file), drains the rest, and :meth:`check` and
    :meth:`close` raise it."""

    #: Pipe capacity asked for: the copy thread waits for the GIL between reads.
    PIPE_BYTES = 1 << 20

    #: Longest wait for the copy to finish once Rerun has disconnected, s.
    CLOSE_TIMEOUT_S = 60.0

    def __init__(self, path: Path):
        self.path = path
        self.error: OSError | None = None
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)  # (a bad path fails here)
        try:
            r, self._w = os.pipe()
        except OSError:
            os.close(self._fd)
            raise
        with contextlib.suppress(ImportError, AttributeError, OSError):  # (Linux) room for Rerun's writes
            import fcntl

            fcntl.fcntl(r, fcntl.F_SETPIPE_SZ, self.PIPE_BYTES)
        # The end of the copy is "Rerun has disconnected and the pipe is empty",
        # said on a second pipe, not the data pipe's end of file: a process
        # forked meanwhile (a video worker) holds a copy of Rerun's write end
        # and would keep that end of file from coming.
        self._done_r, self._done_w = os.pipe()
        #: Where Rerun writes: the pipe's write end, by name (Linux and macOS).
        self.pipe_path = f"/dev/fd/{self._w}"
        self._thread = threading.Thread(target=self._copy, args=(r,), name="mjtrack-rrd-file", daemon=True)
        self._thread.start()

    def connect(self, rec: rr.RecordingStream, blueprint: Any = None) -> None:
        """``rec.save`` into the pipe, with its default blueprint. Our
        write end is dropped either way; if Rerun refuses, the copy ends too
        (every descriptor closed) and the error propagates."""
        try:
            rec.save(self.pipe_path, default_blueprint=blueprint)
        except BaseException:
            os.close(self._w)
            with contextlib.suppress(Exception):
                self.close()
            raise
        os.close(self._w)

    def _copy(self, r: int) -> None:
        try:
            while True:
                ready, _, _ = select.select([r, self._done_r], [], [])
                if r in ready:
                    chunk = os.read(r, 1 << 20)
                    if not chunk:
                        break
                    self._write(chunk)
                elif self._done_r in ready:  # Rerun has disconnected, and nothing is left to read
                    break
        finally:
            for fd in (r, self._fd, self._done_r):
                os.close(fd)

    def _write(self, chunk: bytes) -> None:
        if self.error is not None:
            return  # keep draining: Rerun must never block on a failed file
        try:
            view = memoryview(chunk)
            while view:
                view = view[os.write(self._fd, view) :]
        except OSError as e:
            self.error = OSError(e.errno, e.strerror, str(self.path))

    def check(self) -> None:
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Finish the copy; call after Rerun's ``disconnect`` (all it wrote is in
        the pipe). A second call only reports the error again."""
        if self._done_w >= 0:
            with contextlib.suppress(BrokenPipeError):  # (the copy has ended already: Rerun's end of file)
                os.write(self._done_w, b"x")
            os.close(self._done_w)
            self._done_w = -1
        self._thread.join(self.CLOSE_TIMEOUT_S)
        if self._thread.is_alive():
            raise TimeoutError(f"{self.path}: the copy from Rerun did not finish in {self.CLOSE_TIMEOUT_S:.0f} s")
        self.check()
