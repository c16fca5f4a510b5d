"""What recorders see of a run: a header once, then one :class:`Tick` per sensor tick.

Both are plain data (numpy arrays, strings, numbers), so they cross process
boundaries cheaply: recorders run in worker processes and never touch the
simulation. Ticks are built from :class:`~mjtrack.sim.StepRecord` s in batches
(:class:`TickBatch`) while the run goes, or read back from a ``run.mcap``
(``mjtrack render``), and every recorder consumes them the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sim import TeamMetrics, team_series

__all__ = ["RunHeader", "Tick", "TickBatch", "TickConsumer", "header_from_sim", "end_info"]


@dataclass(frozen=True)
class RunHeader:
    """What produced the run and the constants every view needs.

    metadata: string key/values (seed, plant, scenario text, versions, ...).
    scenario_toml: the exact scenario text; model_xml: composed MJCF or "".
    n: UAVs; T: sensor period, s; altitude_m: UAV altitude, m.
    R, r, r_a: communication range, safety and repulsion distances, m.
    initial_i, initial_j: links of G_0 (i < j).
    """

    metadata: dict
    scenario_toml: str
    model_xml: str
    n: int
    T: float
    n_ticks: int
    altitude_m: float
    R: float
    r: float
    r_a: float
    initial_i: np.ndarray
    initial_j: np.ndarray


@dataclass(frozen=True)
class Tick:
    """One sensor tick. Shapes: N UAVs, L links of G(q) (i < j).

    t: s. q, p: (N, 2) m, m/s. speed, heading: (N,) m/s, rad.
    target: (4,) [x, y, vx, vy]; target_accel: (2,) m/s^2 over [t, t+T).
    z: (N, 2) m; rho: (N,) m^2. x_hat: (N, 4); M: (N, 4, 4).
    a_cmd, w_cmd: (N,) commands over [t, t+T); a, w: (N,) realised over
    [t-T, t] (zeros at the first tick); u: (N, 2); saturated: (N,) bool.
    degree: (N,). link_i, link_j, link_dist, link_initial: (L,).
    team: the loop's :class:`mjtrack.sim.TeamMetrics` (per-UAV error, mean
    error, closest pair, lambda_2, ...).
    """

    k: int
    t: float
    q: np.ndarray
    p: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    target: np.ndarray
    target_accel: np.ndarray
    z: np.ndarray
    rho: np.ndarray
    x_hat: np.ndarray
    M: np.ndarray
    a_cmd: np.ndarray
    w_cmd: np.ndarray
    a: np.ndarray
    w: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    degree: np.ndarray
    link_i: np.ndarray
    link_j: np.ndarray
    link_dist: np.ndarray
    link_initial: np.ndarray
    team: TeamMetrics


def header_from_sim(sim) -> RunHeader:
    from ..metrics import versions
    import json

    s = sim.scenario
    v = versions()
    md = {
        "scenario": s.run.name, "scenario_file": str(s.source or ""), "seed": str(sim.seed),
        "plant": sim.plant_name, "n_uav": str(s.n_uav), "sensor_period_s": repr(sim.T),
        "n_ticks": str(sim.n_ticks), "lambda2_every_ticks": str(sim.lambda2_every),
        "versions": json.dumps(v), "git_revision": v.get("git_revision", ""),
    }
    i, j = sim.initial_graph.undirected()
    net = s.network
    return RunHeader(md, s.text, sim.plant.to_xml() if hasattr(sim.plant, "to_xml") else "", s.n_uav, sim.T,
                     sim.n_ticks, s.mujoco.altitude_m, net.comm_range_m, net.safety_distance_m,
                     net.repulsion_distance_m, i.copy(), j.copy())


#: Tick fields with one array per tick (stacked in a batch), and with one entry per link (concatenated).
_PER_TICK = ("q", "p", "speed", "heading", "target", "target_accel", "z", "rho", "x_hat", "M", "a_cmd", "w_cmd",
             "a", "w", "u", "saturated", "degree")
_PER_LINK = ("link_i", "link_j", "link_dist", "link_initial")


def _offsets(sizes) -> np.ndarray:
    out = np.zeros(len(sizes) + 1, np.intp)
    np.cumsum(sizes, out=out[1:])
    return out


@dataclass(frozen=True)
class TickBatch:
    """K consecutive ticks held column-wise: each :class:`Tick` field as one
    array with a leading tick axis (links concatenated, tick k's are
    ``[link_offsets[k], link_offsets[k + 1])``; ``team`` a
    :class:`~mjtrack.sim.TeamMetrics` series). A batch crosses a pipe as a
    few dozen arrays rather than K x 24, and is built with one stack per
    field. Iterating (or indexing) gives the ticks, as views.
    """

    k: np.ndarray
    t: np.ndarray
    q: np.ndarray
    p: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    target: np.ndarray
    target_accel: np.ndarray
    z: np.ndarray
    rho: np.ndarray
    x_hat: np.ndarray
    M: np.ndarray
    a_cmd: np.ndarray
    w_cmd: np.ndarray
    a: np.ndarray
    w: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    degree: np.ndarray
    link_offsets: np.ndarray
    link_i: np.ndarray
    link_j: np.ndarray
    link_dist: np.ndarray
    link_initial: np.ndarray
    team: TeamMetrics

    @classmethod
    def from_records(cls, recs, initial, prev: tuple | None, T: float) -> "TickBatch":
        """Batch step records. initial: the run's :class:`~mjtrack.network.LinkSet`
        of G_0; prev: (speed, heading) of the tick before the first (None at
        the run's start, where realised a, w are zeros); T: sensor period, s."""
        st = [r.truth for r in recs]
        cmd = [r.command for r in recs]
        g = [r.graph for r in recs]
        col = lambda xs: np.stack(xs)  # noqa: E731
        speed, heading = col([s.speed for s in st]), col([s.heading for s in st])
        q, target, x_hat = col([s.q for s in st]), col([s.target for s in st]), col([r.x_hat for r in recs])
        if prev is None:
            prev = (speed[0], heading[0])
        sp0, hd0 = np.concatenate([prev[0][None], speed[:-1]]), np.concatenate([prev[1][None], heading[:-1]])
        i, j = np.concatenate([x.a for x in g]), np.concatenate([x.b for x in g])
        return cls(
            k=np.array([r.k for r in recs]), t=np.array([r.t for r in recs]), q=q, p=col([s.p for s in st]),
            speed=speed, heading=heading, target=target, target_accel=col([r.target_accel for r in recs]),
            z=col([r.z for r in recs]), rho=col([r.rho for r in recs]), x_hat=x_hat, M=col([r.M for r in recs]),
            a_cmd=col([c.a for c in cmd]), w_cmd=col([c.w for c in cmd]), a=(speed - sp0) / T, w=(heading - hd0) / T,
            u=col([c.u for c in cmd]), saturated=col([c.saturated for c in cmd]), degree=col([x.degree for x in g]),
            link_offsets=_offsets([x.a.size for x in g]), link_i=i, link_j=j,
            link_dist=np.concatenate([x.dist for x in g]), link_initial=initial.contains(i, j),
            team=team_series(q, target, x_hat, g, recs[0].initial, [r.lambda2 for r in recs]))

    @classmethod
    def of(cls, ticks) -> "TickBatch | None":
        """``ticks`` as a batch: a TickBatch as it is, a sequence of :class:`Tick`
        batched; None when there are no ticks."""
        b = ticks if isinstance(ticks, TickBatch) else (cls.from_ticks(list(ticks)) if len(ticks) else None)
        return b if b is not None and len(b) else None

    @classmethod
    def from_ticks(cls, ticks: list) -> "TickBatch":
        """Batch :class:`Tick` objects (e.g. read back from a log)."""
        return cls(k=np.array([t.k for t in ticks]), t=np.array([t.t for t in ticks]),
                   **{f: np.stack([getattr(t, f) for t in ticks]) for f in _PER_TICK},
                   link_offsets=_offsets([t.link_i.size for t in ticks]),
                   **{f: np.concatenate([getattr(t, f) for t in ticks]) for f in _PER_LINK},
                   team=TeamMetrics(*(np.asarray([t.team[f] for t in ticks]) for f in range(len(TeamMetrics._fields)))))

    def __len__(self) -> int:
        return int(self.t.size)

    def __getitem__(self, k: int) -> Tick:
        lo, hi = self.link_offsets[k], self.link_offsets[k + 1]
        return Tick(k=int(self.k[k]), t=float(self.t[k]), **{f: getattr(self, f)[k] for f in _PER_TICK},
                    **{f: getattr(self, f)[lo:hi] for f in _PER_LINK}, team=self.team.at(k))

    def __iter__(self):
        return (self[k] for k in range(len(self)))


class TickConsumer:
    """Base of the recorders: turns step records into ticks and hands them
    on in batches of ``batch`` (a :class:`TickBatch`, iterable as ticks) to
    :meth:`ship` (subclasses), ending with :meth:`close` with
    :func:`end_info` (whether the run got to its end, its wall time, MuJoCo
    warnings)."""

    batch = 25

    def start(self, sim) -> None:
        self.sim = sim
        self._initial = sim.controller.initial_links
        self._prev: tuple | None = None  # (speed, heading) of the last tick shipped
        self._recs: list = []
        self.open(header_from_sim(sim))

    def __call__(self, rec) -> None:
        self._recs.append(rec)
        if len(self._recs) >= self.batch:
            self._ship_records()

    def finish(self) -> None:
        self._ship_records()
        self.close(end_info(self.sim))

    def _ship_records(self) -> None:
        recs, self._recs = self._recs, []
        if recs:
            batch = TickBatch.from_records(recs, self._initial, self._prev, self.sim.T)
            self._prev = (batch.speed[-1], batch.heading[-1])
            self.ship(batch)

    # -- for subclasses -------------------------------------------------------
    def open(self, header: RunHeader) -> None:
        raise NotImplementedError

    def ship(self, ticks: list[Tick]) -> None:
        raise NotImplementedError

    def close(self, end: dict) -> None:
        raise NotImplementedError


def end_info(sim) -> dict:
    """How a run ended, for the logs: completed, wall_time_s, mujoco_warnings (or None)."""
    warn = getattr(sim.plant, "warnings", None)
    return {"completed": bool(getattr(sim, "completed", False)),
            "wall_time_s": float(getattr(sim, "wall_time_s", float("nan"))),
            "mujoco_warnings": sum(warn().values()) if warn is not None else None}
