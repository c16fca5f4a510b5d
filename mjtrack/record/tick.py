"""What recorders see of a run: a header once, then one :class:`Tick` per sensor tick.

Both are plain data (numpy arrays, strings, numbers), so they cross process
boundaries cheaply: recorders run in worker processes and never touch the
simulation. A :class:`Tick` is built from a :class:`~mjtrack.sim.StepRecord`
while the run goes, or read back from a ``run.mcap`` (``mjtrack render``),
and every recorder consumes it the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sim import TeamMetrics, records_team_series

__all__ = ["RunHeader", "Tick", "TickConsumer", "header_from_sim", "tick_from_record", "end_info"]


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


def tick_from_record(rec, link_initial: np.ndarray, prev: "Tick | None", T: float,
                     team: TeamMetrics | None = None) -> Tick:
    """Flatten a StepRecord; ``prev`` (the tick before) gives the realised a, w;
    ``team``: the record's metrics when already computed (else ``rec.team``)."""
    st, cmd, g = rec.truth, rec.command, rec.graph
    if prev is None:
        a = w = np.zeros_like(st.speed)
    else:
        a, w = (st.speed - prev.speed) / T, (st.heading - prev.heading) / T
    i, j = g.undirected()
    return Tick(rec.k, rec.t, st.q, st.p, st.speed, st.heading, st.target, rec.target_accel, rec.z, rec.rho,
                rec.x_hat, rec.M, cmd.a, cmd.w, a, w, cmd.u, cmd.saturated, g.degree, i, j, g.dist,
                link_initial, rec.team if team is None else team)


class TickConsumer:
    """Base of the recorders: turns step records into ticks and hands them
    on in batches of ``batch`` to :meth:`ship` (subclasses), ending with
    :meth:`close` with :func:`end_info` (whether the run got to its end, its
    wall time, MuJoCo warnings). A batch's team metrics are computed at once
    (:func:`mjtrack.sim.records_team_series`)."""

    batch = 25

    def start(self, sim) -> None:
        self.sim = sim
        self._initial = sim.controller.initial_links
        self._prev: Tick | None = None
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
        if not recs:
            return
        team = records_team_series(recs)
        ticks = []
        for k, rec in enumerate(recs):
            self._prev = tick_from_record(rec, self._initial.contains(*rec.graph.undirected()), self._prev,
                                          self.sim.T, team.at(k))
            ticks.append(self._prev)
        self.ship(ticks)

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
