"""The simulation loop: one loop owns time.

Each sensor tick k (t = k T), for all UAVs at once:

    plant state (truth)  ->  proximity graph G(q)  ->  measurements z_i, R_i
      ->  KCF update (own z_i + neighbours' priors)  ->  controller (a_i, w_i)
      ->  StepRecord to every consumer  ->  KCF predict  ->  plant step (T)

Randomness comes from one ``numpy.random.SeedSequence(seed)`` spawned into
named streams (target, sensing, initial estimates), so changing one
subsystem's draws never shifts another's. The same scenario, plant and seed
give identical records.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from dataclasses import dataclass
from typing import Iterable, Iterator, Protocol

import numpy as np
from scipy.spatial import cKDTree

from .config import Scenario
from .control import ControlCommand, PotentialController
from .estimation import KalmanConsensusFilter
from .motion import TargetAccelSampler, cv_matrices
from .network import Graph, algebraic_connectivity, proximity_graph
from .plant import Plant, PlantState, make_plant
from .sensing import PositionSensor

__all__ = ["StepRecord", "TeamMetrics", "Consumer", "Simulation", "RNG_STREAMS", "team_metrics"]

#: Order of the spawned random streams. Append only: reordering changes runs.
RNG_STREAMS = ("target", "sensing", "initial_estimate")


@dataclass(frozen=True)
class TeamMetrics:
    """Team-level quantities at one tick (computed once, in the loop).

    error: (N,) ||q_xi - q_hat_i||, m. mean_error: its mean, m.
    min_pair_distance: closest pair, m (inf for one UAV); min_pair: its (i, j).
    max_initial_link_distance: largest ||q_i - q_j|| over the links of G_0, m.
    lambda2: algebraic connectivity of G(q), NaN on ticks where it is not sampled.
    centre_target_distance: ||mean_i q_i - q_xi||, m. n_links: links of G(q).
    """

    error: np.ndarray
    mean_error: float
    min_pair_distance: float
    min_pair: tuple[int, int]
    max_initial_link_distance: float
    lambda2: float
    centre_target_distance: float
    n_links: int


def team_metrics(q: np.ndarray, target: np.ndarray, x_hat: np.ndarray, graph: Graph,
                 initial_links: tuple[np.ndarray, np.ndarray], with_lambda2: bool) -> TeamMetrics:
    """Compute :class:`TeamMetrics`. q: (N, 2) m; target: (4,); x_hat: (N, 4)."""
    err = np.linalg.norm(x_hat[:, :2] - target[:2], axis=1)
    n = q.shape[0]
    if graph.dist.size:
        e = int(np.argmin(graph.dist))
        dmin, pair = float(graph.dist[e]), (int(graph.i[e]), int(graph.j[e]))
    elif n > 1:  # nobody within R: the closest pair is found by the tree
        dist, idx = cKDTree(q).query(q, k=2)
        i = int(np.argmin(dist[:, 1]))
        dmin, pair = float(dist[i, 1]), (i, int(idx[i, 1]))
    else:
        dmin, pair = float("inf"), (0, 0)
    a, b = initial_links
    max_link = float(np.max(np.linalg.norm(q[a] - q[b], axis=1))) if a.size else 0.0
    lam2 = algebraic_connectivity(graph) if with_lambda2 else float("nan")
    centre = float(np.linalg.norm(q.mean(axis=0) - target[:2]))
    return TeamMetrics(err, float(err.mean()), dmin, pair, max_link, lam2, centre, graph.n_links)


@dataclass(frozen=True)
class StepRecord:
    """Everything that happened at one sensor tick (arrays are not reused).

    k: tick index; t: time, s.
    truth: plant state at t (UAVs and target).
    graph: proximity graph at t.
    z: (N, 2) measurements, m; rho: (N,) measurement variances, m^2.
    x_hat: (N, 4) posterior estimates; M: (N, 4, 4) posterior covariances.
    command: controller output applied over [t, t + T).
    target_accel: (2,) target acceleration w(k) over [t, t + T), m/s^2.
    team: team-level metrics at t (:class:`TeamMetrics`).
    """

    k: int
    t: float
    truth: PlantState
    graph: Graph
    z: np.ndarray
    rho: np.ndarray
    x_hat: np.ndarray
    M: np.ndarray
    command: ControlCommand
    target_accel: np.ndarray
    team: TeamMetrics


class Consumer(Protocol):
    """Anything that takes step records: metrics, recorders, writers."""

    def start(self, sim: "Simulation") -> None: ...

    def __call__(self, rec: StepRecord) -> None: ...

    def finish(self) -> None: ...


class Simulation:
    """A run of one scenario on one plant with one seed.

    Args:
        scenario: validated scenario.
        plant: ``"mujoco"``, ``"kinematic"`` or a :class:`~mjtrack.plant.Plant`.
        seed: overrides ``scenario.run.seed``.
        duration_s: overrides ``scenario.run.duration_s``.
        lambda2_every: compute lambda_2 every this many ticks; default every
            tick up to 64 UAVs, every 20 ticks up to 256 and every 50 beyond
            (5 s at T = 0.1 s): it is a monitor, not an input of the loop, and
            its eigen-solve is the one per-tick cost that grows faster than N
            (8-15 ms at N = 1024).
    """

    def __init__(self, scenario: Scenario, plant: str | Plant = "mujoco", seed: int | None = None,
                 duration_s: float | None = None, lambda2_every: int | None = None):
        self.scenario = scenario
        self.seed = int(scenario.run.seed if seed is None else seed)
        T = scenario.timing.sensor_period_s
        dur = scenario.run.duration_s if duration_s is None else float(duration_s)
        self.n_ticks = int(round(dur / T))
        if self.n_ticks < 1 or abs(self.n_ticks * T - dur) > 1e-6 * max(1.0, dur):
            raise ValueError(f"duration {dur} s is not a positive multiple of the sensor period {T} s")
        self.T = T
        self.plant = make_plant(plant, scenario) if isinstance(plant, str) else plant
        self.plant_name = self.plant.name
        n = scenario.n_uav
        self.lambda2_every = int(lambda2_every or (1 if n <= 64 else 20 if n <= 256 else 50))

    @property
    def sim_time_s(self) -> float:
        return self.n_ticks * self.T

    def reset(self) -> None:
        """Build filters, controller and plant state for a fresh run.

        Sets ``initial_graph`` (G_0) and ``controller``; :meth:`steps` calls it
        unless it was just called.
        """
        self._pending = self._build()

    def _build(self):
        s = self.scenario
        streams = dict(zip(RNG_STREAMS, (np.random.default_rng(c) for c in
                                         np.random.SeedSequence(self.seed).spawn(len(RNG_STREAMS)))))
        truth = self.plant.reset()
        n = truth.q.shape[0]
        A, B = cv_matrices(self.T)
        tgt, sen, est, net, ctl = s.target, s.sensing, s.estimation, s.network, s.control
        sampler = TargetAccelSampler(tgt.accel_noise, tgt.accel_std_mps2, tgt.accel_bound_mps2, streams["target"])
        sensor = PositionSensor(sen.alpha, sen.standoff_m, sen.sigma0_m, streams["sensing"], sen.noise,
                                sen.noise_bound_sigma)
        P0 = np.diag(est.initial_covariance_diag)
        if est.initial_estimate == "sampled":
            x0 = truth.target + streams["initial_estimate"].multivariate_normal(np.zeros(4), P0, size=n)
        elif est.initial_estimate == "truth":
            x0 = np.tile(truth.target, (n, 1))
        else:
            x0 = np.tile(np.asarray(est.initial_estimate_value, float), (n, 1))
        kcf = KalmanConsensusFilter.create(A, B, est.process_noise_q * np.eye(2), est.consensus_gain,
                                           est.consensus_normalization == "degree", x0, P0)
        g0 = proximity_graph(truth.q, net.comm_range_m)
        controller = PotentialController(
            g0, r=net.safety_distance_m, r_a=net.repulsion_distance_m, r_c=net.attraction_distance_m,
            R=net.comm_range_m, eps=ctl.sigma_eps, alpha1=ctl.repulsion_gain_mps2,
            alpha2=ctl.attraction_gain_mps2, c1=ctl.c1, c2=ctl.c2, b=ctl.b,
            accel_limits=ctl.accel_limits_mps2, turn_rate_limits=ctl.turn_rate_limits_rps)
        self.initial_graph = g0
        self.controller = controller
        return truth, sampler, sensor, kcf, controller

    def steps(self) -> Iterator[StepRecord]:
        """Run the loop, yielding one :class:`StepRecord` per tick."""
        parts, self._pending = getattr(self, "_pending", None), None
        truth, sampler, sensor, kcf, controller = parts or self._build()
        R = self.scenario.network.comm_range_m
        e0 = self.initial_graph.undirected()
        for k in range(self.n_ticks):
            graph = proximity_graph(truth.q, R)
            z, rho = sensor.measure(truth.q, truth.target)
            x_hat, M = kcf.update(z, rho, graph)
            cmd = controller(truth.q, truth.p, truth.speed, truth.heading, x_hat, graph)
            w_target = sampler()
            team = team_metrics(truth.q, truth.target, x_hat, graph, e0, k % self.lambda2_every == 0)
            yield StepRecord(k, k * self.T, truth, graph, z, rho, x_hat, M, cmd, w_target, team)
            kcf.predict()
            truth = self.plant.step(cmd.a, cmd.w, w_target)

    def run(self, consumers: Iterable[Consumer] = (), progress: bool = False) -> dict:
        """Run to the end, feeding every record to ``consumers``.

        Every consumer's ``finish`` is called also when the run stops early
        (Ctrl-C, an exception), with ``self.completed`` False, so recorders
        can finalise their files; the exception then propagates. A Ctrl-C
        (SIGINT, when run from the main thread) stops the run between ticks,
        so every consumer has seen exactly ``self.ticks_done`` records; a
        second Ctrl-C interrupts at once.
        Returns the summary dict of the run (see :class:`mjtrack.metrics.SummaryMetrics`).
        """
        from .metrics import SummaryMetrics

        summary = SummaryMetrics()
        consumers = [summary, *consumers]
        self.reset()
        self.completed = False
        self.ticks_done = 0
        self.wall_time_s = float("nan")
        started = []
        bar = None
        try:
            for c in consumers:
                c.start(self)
                started.append(c)
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=self.n_ticks, unit="tick", delay=0.5, leave=False,
                           desc=f"{self.scenario.run.name} [{self.plant_name}]")
            t0 = time.perf_counter()
            with _sigint_between_ticks() as stop:
                for rec in self.steps():
                    for c in consumers:
                        c(rec)
                    self.ticks_done += 1
                    if bar is not None:
                        bar.update()
                    if stop.is_set():
                        raise KeyboardInterrupt
            summary.wall_time_s = self.wall_time_s = time.perf_counter() - t0
            self.completed = True
        finally:
            if bar is not None:
                bar.close()
            errors = []
            for c in started:
                try:
                    c.finish()
                except Exception as e:  # finish the others, then report the first
                    errors.append(e)
            if errors and self.completed:
                raise errors[0]
        return summary.result


@contextlib.contextmanager
def _sigint_between_ticks():
    """Defer SIGINT to the next tick boundary; yields the event it sets.

    An interrupt landing inside a consumer (say, halfway through sending a
    batch to a recorder process) would leave consumers disagreeing about how
    many ticks they saw. The first SIGINT only sets the event (the loop
    raises KeyboardInterrupt after the tick); a second one raises at once.
    Outside the main thread, where handlers cannot be installed, nothing is
    deferred.
    """
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = signal.getsignal(signal.SIGINT)

    def on_sigint(signum, frame):
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    signal.signal(signal.SIGINT, on_sigint)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)
