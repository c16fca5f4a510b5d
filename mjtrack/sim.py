"""The simulation loop: one loop owns time.

Each sensor tick k (t = k T), for all UAVs at once:

    plant state (truth)  ->  proximity graph G(q)  ->  measurements z_i, R_i
      ->  KCF update (own z_i + neighbours' priors)  ->  controller (a_i, w_i)
      ->  StepRecord to every consumer  ->  KCF predict  ->  plant step (T)

Randomness comes from one ``numpy.random.SeedSequence(seed)`` spawned into
named streams (target, sensing, initial estimates), so changing one
subsystem's draws never shifts another's. The same scenario, plant and seed
give identical records.

Team-level metrics (estimation errors, closest pair, initial-link lengths,
group-target distance) are monitors, not inputs of the loop: consumers
compute them for batches of ticks with :func:`team_series`, vectorised over
ticks and UAVs; lambda_2 is sampled in the loop and re-solved only when the
link set changes (:class:`mjtrack.network.Connectivity`).
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from typing import Iterable, Iterator, NamedTuple, Protocol

import numpy as np
from scipy.spatial import cKDTree

from .config import Scenario
from .control import ControlCommand, PotentialController
from .estimation import KalmanConsensusFilter
from .motion import TargetAccelSampler, cv_matrices
from .network import Connectivity, Graph, proximity_graph
from .plant import Plant, PlantState, make_plant
from .sensing import PositionSensor

__all__ = ["StepRecord", "TeamMetrics", "Consumer", "Simulation", "RNG_STREAMS", "team_metrics", "team_series",
           "records_team_series"]

#: Order of the spawned random streams. Append only: reordering changes runs.
RNG_STREAMS = ("target", "sensing", "initial_estimate")


class TeamMetrics(NamedTuple):
    """Team-level quantities at one tick, or over K ticks (:func:`team_series`:
    every field then gains a leading tick axis K).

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

    def at(self, k: int) -> "TeamMetrics":
        """Tick k of a series (from :func:`team_series`), as one tick's metrics (Python scalars)."""
        return TeamMetrics(self.error[k], float(self.mean_error[k]), float(self.min_pair_distance[k]),
                           (int(self.min_pair[k][0]), int(self.min_pair[k][1])),
                           float(self.max_initial_link_distance[k]), float(self.lambda2[k]),
                           float(self.centre_target_distance[k]), int(self.n_links[k]))


def team_series(q: np.ndarray, target: np.ndarray, x_hat: np.ndarray, graphs, initial: Graph,
                lambda2) -> TeamMetrics:
    """:class:`TeamMetrics` of K ticks at once, vectorised over ticks and UAVs.

    q: (K, N, 2) m; target: (K, 4); x_hat: (K, N, 4); graphs: the K graphs
    G(q_k); initial: G_0 (the links to keep); lambda2: (K,) the caller's
    lambda_2 of each graph (NaN where not sampled). Returns arrays: error
    (K, N), min_pair (K, 2), every other field (K,).

    The loop's summary runs this on chunks of ticks rather than once per
    tick: the metrics are a monitor, and a tick-at-a-time pass costs more in
    numpy call overhead than its arithmetic at small N.
    """
    err = np.hypot(x_hat[..., 0] - target[:, None, 0], x_hat[..., 1] - target[:, None, 1])  # (K, N)
    K, n = err.shape
    dmin, pair = np.empty(K), np.zeros((K, 2), np.intp)
    for k, g in enumerate(graphs):  # over ticks: each graph has its own links
        if g.dist.size:
            e = int(g.dist.argmin())
            dmin[k], pair[k] = g.dist[e], (g.a[e], g.b[e])
        elif n > 1:  # nobody within R: the closest pair is found by the tree
            dist, idx = cKDTree(q[k]).query(q[k], k=2)
            i = int(np.argmin(dist[:, 1]))
            dmin[k], pair[k] = dist[i, 1], (i, idx[i, 1])
        else:
            dmin[k] = np.inf
    if initial.a.size:
        d0 = q[:, initial.b] - q[:, initial.a]  # q_b - q_a over the links of G_0, kept or not
        max_link = np.hypot(d0[..., 0], d0[..., 1]).max(axis=1)
    else:
        max_link = np.zeros(K)
    centre = np.hypot(q[..., 0].mean(axis=1) - target[:, 0], q[..., 1].mean(axis=1) - target[:, 1])
    return TeamMetrics(err, err.mean(axis=1), dmin, pair, max_link, np.asarray(lambda2, float), centre,
                       np.array([g.n_links for g in graphs]))


def team_metrics(q: np.ndarray, target: np.ndarray, x_hat: np.ndarray, graph: Graph, initial: Graph,
                 lambda2: float) -> TeamMetrics:
    """One tick's :class:`TeamMetrics` (scalars; error (N,)): :func:`team_series`
    of that tick alone. q: (N, 2) m; target: (4,); x_hat: (N, 4)."""
    return team_series(q[None], target[None], x_hat[None], [graph], initial, [lambda2]).at(0)


def records_team_series(recs) -> TeamMetrics:
    """:func:`team_series` of a list of :class:`StepRecord` (one run's, in order)."""
    return team_series(np.stack([r.truth.q for r in recs]), np.stack([r.truth.target for r in recs]),
                       np.stack([r.x_hat for r in recs]), [r.graph for r in recs], recs[0].initial,
                       [r.lambda2 for r in recs])


class StepRecord(NamedTuple):
    """Everything that happened at one sensor tick (arrays are not reused).

    k: tick index; t: time, s.
    truth: plant state at t (UAVs and target).
    graph: proximity graph G(q) at t; initial: G_0.
    z: (N, 2) measurements, m; rho: (N,) measurement variances, m^2.
    x_hat: (N, 4) posterior estimates; M: (N, 4, 4) posterior covariances.
    command: controller output applied over [t, t + T).
    target_accel: (2,) target acceleration w(k) over [t, t + T), m/s^2.
    lambda2: algebraic connectivity of ``graph`` (NaN on ticks where it is not sampled).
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
    lambda2: float
    initial: Graph

    @property
    def team(self) -> TeamMetrics:
        """Team-level metrics at t (:class:`TeamMetrics`), computed on access."""
        return team_metrics(self.truth.q, self.truth.target, self.x_hat, self.graph, self.initial, self.lambda2)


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
        connectivity, nan = Connectivity(), float("nan")
        for k in range(self.n_ticks):
            graph = proximity_graph(truth.q, R)
            z, rho = sensor.measure(truth.q, truth.target)
            x_hat, M = kcf.update(z, rho, graph)
            cmd = controller(truth.q, truth.p, truth.speed, truth.heading, x_hat, graph)
            w_target = sampler()
            lam2 = connectivity(graph) if k % self.lambda2_every == 0 else nan
            yield StepRecord(k, k * self.T, truth, graph, z, rho, x_hat, M, cmd, w_target, lam2, self.initial_graph)
            kcf.predict()
            truth = self.plant.step(cmd.a, cmd.w, w_target)

    def run(self, consumers: Iterable[Consumer] = (), progress: bool = False) -> dict:
        """Run to the end, feeding every record to ``consumers``.

        Every consumer's ``finish`` is called also when the run stops early
        (Ctrl-C, an exception), with ``self.completed`` False, so recorders
        can finalise their files; the exception then propagates. A Ctrl-C
        (SIGINT, when run from the main thread) stops the run between ticks,
        so every consumer has seen exactly ``self.ticks_done`` records; a
        second Ctrl-C interrupts at once. Afterwards ``self.team_series``
        holds the per-tick team metrics (:class:`TeamMetrics` of arrays,
        tick k at t = k T).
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
            if summary in started:
                self.team_series = summary.series[1]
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
