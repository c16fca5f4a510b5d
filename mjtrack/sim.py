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

import time
from dataclasses import dataclass
from typing import Iterable, Iterator, Protocol

import numpy as np

from .config import Scenario
from .control import ControlCommand, PotentialController
from .estimation import KalmanConsensusFilter
from .motion import TargetAccelSampler, cv_matrices
from .network import Graph, proximity_graph
from .plant import Plant, PlantState, make_plant
from .sensing import PositionSensor

__all__ = ["StepRecord", "Consumer", "Simulation", "RNG_STREAMS"]

#: Order of the spawned random streams. Append only: reordering changes runs.
RNG_STREAMS = ("target", "sensing", "initial_estimate")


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
    """

    def __init__(self, scenario: Scenario, plant: str | Plant = "mujoco", seed: int | None = None,
                 duration_s: float | None = None):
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
        for k in range(self.n_ticks):
            graph = proximity_graph(truth.q, R)
            z, rho = sensor.measure(truth.q, truth.target)
            x_hat, M = kcf.update(z, rho, graph)
            cmd = controller(truth.q, truth.p, truth.speed, truth.heading, x_hat, graph)
            w_target = sampler()
            yield StepRecord(k, k * self.T, truth, graph, z, rho, x_hat, M, cmd, w_target)
            kcf.predict()
            truth = self.plant.step(cmd.a, cmd.w, w_target)

    def run(self, consumers: Iterable[Consumer] = (), progress: bool = False) -> dict:
        """Run to the end, feeding every record to ``consumers``.

        Returns the summary dict of the run (see :class:`mjtrack.metrics.SummaryMetrics`).
        """
        from .metrics import SummaryMetrics

        summary = SummaryMetrics()
        consumers = [summary, *consumers]
        self.reset()
        for c in consumers:
            c.start(self)
        ticks: Iterable[StepRecord] = self.steps()
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=self.n_ticks, unit="tick", delay=0.5, leave=False,
                       desc=f"{self.scenario.run.name} [{self.plant_name}]")
        t0 = time.perf_counter()
        for rec in ticks:
            for c in consumers:
                c(rec)
            if bar is not None:
                bar.update()
        wall = time.perf_counter() - t0
        if bar is not None:
            bar.close()
        summary.wall_time_s = wall
        for c in consumers:
            c.finish()
        return summary.result
