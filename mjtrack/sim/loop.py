"""The simulation loop: one loop owns time.

Each sensor tick k (t = k T), for all UAVs at once:

    plant state (truth)  ->  proximity graph G(q)  ->  measurements z_i, R_i
      ->  KCF update (own z_i + neighbours' priors)  ->  controller (a_i, w_i)
      ->  StepRecord to every consumer  ->  KCF predict  ->  plant step (T)

With faults (``comms``, ``faults``, ``sensing.detection_probability`` or
``max_range_m``) the graph loses the failed UAVs' links, some UAVs miss the
target, and the priors and states travel as packets
(:class:`~mjtrack.core.comms.Network`) that can be lost or late; without
them the loop is exactly the paper's, bit for bit.

A run is built explicitly (:meth:`Simulation.build`: fresh random streams,
filter, controller and plant state, and the run's :class:`RunHeader`), then
stepped (:meth:`Simulation.steps`) or run to its end with consumers
(:meth:`Simulation.run`), which see the header, the records and a
:class:`RunEnd`, never the loop itself.

Randomness comes from one ``numpy.random.SeedSequence(seed)`` spawned into
named streams (:data:`RNG_STREAMS`), so changing one subsystem's draws never
shifts another's. The same scenario, plant and seed give identical records.
"""

from __future__ import annotations

import contextlib
import math
import numbers
import os
import signal
import threading
import time
import warnings
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import compiling
from ..core.comms import LinkFailure, Network
from ..core.control import ControlCommand, PotentialController
from ..core.estimation import Estimator, make_estimator
from ..core.metrics import TeamSeries
from ..core.motion import TargetAccelSampler, cv_matrices
from ..core.network import Connectivity, Graph, NeighbourList, proximity_graph
from ..core.safety import SafetyLayer, safety_layer
from ..core.sensing import Detector, PositionSensor
from ..files import STOP_SIGNALS, stop_signals_held
from .batching import BatchFeed, TickConsumer
from .plants import Plant, PlantState, make_plant
from .provenance import versions
from .records import Consumer, FaultTick, RunEnd, RunHeader, StepRecord
from .scenario import Scenario, ScenarioError, is_whole_ticks, warn_of_idle_controls
from .summary import SummaryMetrics

__all__ = [
    "Simulation",
    "RunParts",
    "RNG_STREAMS",
    "spawn_streams",
    "RunInterrupted",
    "NonFiniteState",
    "STOP_SIGNALS",
    "ignore_stop_signals",
    "deferred_stop_signals",
    "stop_signals_held",
    "FaultWarning",
    "ShadowDivergedWarning",
    "warn_of_faults_beyond",
]

#: Order of the spawned random streams. Append only: reordering changes runs.
RNG_STREAMS = ("target", "sensing", "initial_estimate", "comms", "detection", "wind", "airframe")


def spawn_streams(seed: int) -> dict[str, np.random.Generator]:
    """The run's named random streams (:data:`RNG_STREAMS`), spawned from ``seed``."""
    children = np.random.SeedSequence(seed).spawn(len(RNG_STREAMS))
    return dict(zip(RNG_STREAMS, (np.random.default_rng(c) for c in children)))


@dataclass
class RunParts:
    """One run's freshly built components (see :meth:`Simulation.build`).

    truth: the plant's initial state; sampler: the target's acceleration
    w(k); sensor, estimator, controller: every UAV's, vectorised; initial:
    G_0; header: the run's :class:`RunHeader`; shadows: the shadow
    estimators by method; safety: the safety filter (None: none); network:
    the packets between UAVs (None: the paper's perfect exchange);
    detector: who measures the target (None: every UAV, every tick);
    fail_tick: (N,) the tick each UAV fails (None: none fails); used: a run
    has taken them (one run each: :meth:`Simulation.steps` refuses them again).
    """

    truth: PlantState
    sampler: TargetAccelSampler
    sensor: PositionSensor
    estimator: Estimator
    controller: PotentialController
    initial: Graph
    header: RunHeader
    shadows: dict[str, Estimator]
    safety: SafetyLayer | None = None
    network: Network | None = None
    detector: Detector | None = None
    fail_tick: np.ndarray | None = None
    used: bool = False  # set by the run that takes them: their random streams and filters move on with it


def as_scenario(scenario: Any) -> Scenario:
    """A :class:`Scenario` as it is, or the one a scenario file's path holds
    (:func:`~mjtrack.sim.scenario.load_scenario`); anything else is a TypeError
    that says what is wanted."""
    from .scenario import load_scenario

    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, str | os.PathLike):
        return load_scenario(os.fspath(scenario))
    raise TypeError(
        f"scenario: a Scenario (mjtrack.load_scenario) or a scenario file's path, got {type(scenario).__name__}"
    )


class Simulation:
    """Runs of one scenario on one plant with one seed.

    Args:
        scenario: validated scenario, or a scenario file's path.
        plant: ``"mujoco"``, ``"kinematic"`` or a :class:`~mjtrack.sim.plants.Plant`.
        seed: overrides ``scenario.run.seed``.
        duration_s: overrides ``scenario.run.duration_s``.
        lambda2_every: compute lambda_2 every this many ticks; default every
            tick up to 64 UAVs, every 20 ticks up to 256 and every 50 beyond
            (5 s at T = 0.1 s): it is a monitor, not an input of the loop.
            Each sample is exact (:class:`~mjtrack.core.network.Connectivity`,
            warm-started from the last sample), and at N = 1024 still costs
            as much as a tick of physics (6-20 ms: ``python -m mjtrack.bench
            --only 12``), too much for every tick.

    After :meth:`run`: ``end`` (:class:`RunEnd`), ``team_series`` (the per-tick
    :class:`~mjtrack.core.metrics.TeamSeries`) and ``ticks_done``.
    """

    def __init__(
        self,
        scenario: Scenario | str | os.PathLike[str],
        plant: str | Plant = "mujoco",
        seed: int | None = None,
        duration_s: float | None = None,
        lambda2_every: int | None = None,
    ):
        scenario = as_scenario(scenario)
        if not isinstance(plant, str) and not all(hasattr(plant, m) for m in ("reset", "step", "description")):
            raise TypeError(f"plant: 'mujoco', 'kinematic' or a Plant (reset, step, ...), got {type(plant).__name__}")
        if lambda2_every is not None and (
            not isinstance(lambda2_every, numbers.Integral) or isinstance(lambda2_every, bool) or lambda2_every < 1
        ):
            raise ValueError(f"lambda2_every: a whole number of ticks >= 1, got {lambda2_every!r}")
        # Applied to the scenario, so they are checked as its keys are (one line naming the key) and the
        # scenario text in the logs is the one that ran; a random layout without its own seed follows the run's.
        if isinstance(seed, numbers.Integral) and not isinstance(seed, bool):  # (numpy's integers too: np.arange)
            seed = int(seed)
        given = {"run.seed": seed, "run.duration_s": duration_s}
        if any(v is not None for v in given.values()):
            try:
                scenario = scenario.with_overrides({k: v for k, v in given.items() if v is not None})
            except ScenarioError as e:  # (the argument's value, not the file's: said so)
                if e.key not in given:
                    raise
                arg = e.key.removeprefix("run.")
                raise ScenarioError(f"{e.source} with {arg}={given[e.key]!r}", e.key, e.reason) from None
        self.seed = scenario.run.seed
        self.scenario = scenario
        T = scenario.timing.sensor_period_s
        dur = scenario.run.duration_s
        self.n_ticks = round(dur / T)
        if not is_whole_ticks(dur, T):
            raise ValueError(f"duration {dur} s is not a positive multiple of the sensor period {T} s")
        self.T = T
        warn_of_faults_beyond(scenario, self.n_ticks)
        warn_of_idle_controls(scenario)
        self.plant = make_plant(plant, scenario) if isinstance(plant, str) else plant
        n = scenario.n_uav
        self.lambda2_every = int(lambda2_every or (1 if n <= 64 else 20 if n <= 256 else 50))
        self.ticks_done = 0
        self.end: RunEnd | None = None

    @property
    def sim_time_s(self) -> float:
        return self.n_ticks * self.T

    def build(self) -> RunParts:
        """Fresh random streams, sensors, filters, controller and plant state for one run."""
        s = self.scenario
        streams = spawn_streams(self.seed)
        truth = self.plant.reset(streams)  # (it draws the "wind" field and the "airframe" spread)
        n = truth.q.shape[0]
        A, B = cv_matrices(self.T)
        tgt, sen, est, net, ctl = s.target, s.sensing, s.estimation, s.network, s.control
        sampler = TargetAccelSampler(tgt.accel_noise, tgt.accel_std_mps2, tgt.accel_bound_mps2, streams["target"])
        sensor = PositionSensor(
            sen.alpha, sen.standoff_m, sen.sigma0_m, streams["sensing"], sen.noise, sen.noise_bound_sigma
        )
        P0 = np.diag(est.initial_covariance_diag)
        if est.initial_estimate == "sampled":
            x0 = truth.target + streams["initial_estimate"].multivariate_normal(np.zeros(4), P0, size=n)
        elif est.initial_estimate == "truth":
            x0 = np.tile(truth.target, (n, 1))
        else:
            x0 = np.tile(np.asarray(est.initial_estimate_value, float), (n, 1))

        def estimator(method: str) -> Estimator:
            return make_estimator(
                method,
                A,
                B,
                est.process_noise_q * np.eye(2),
                x0,
                P0,
                est.consensus_gain,
                est.consensus_normalization == "degree",
                est.consensus_iterations,
                independent_priors=est.initial_estimate == "sampled",  # (truth, fixed: one estimate, N copies)
            )

        kcf = estimator(est.method)
        shadows: dict[str, Estimator] = {m: estimator(m) for m in est.shadow}
        g0 = proximity_graph(truth.q, net.comm_range_m)
        controller = PotentialController(
            g0,
            r=net.safety_distance_m,
            r_a=net.repulsion_distance_m,
            r_c=net.attraction_distance_m,
            R=net.comm_range_m,
            eps=ctl.sigma_eps,
            alpha1=ctl.repulsion_gain_mps2,
            alpha2=ctl.attraction_gain_mps2,
            c1=ctl.c1,
            c2=ctl.c2,
            b=ctl.b,
            accel_limits=ctl.accel_limits_mps2,
            turn_rate_limits=ctl.turn_rate_limits_rps,
            method=ctl.method,
        )
        safety = safety_layer(
            ctl.safety,
            r=net.safety_distance_m,
            R=net.comm_range_m,
            accel_limits=ctl.accel_limits_mps2,
            turn_rate_limits=ctl.turn_rate_limits_rps,
            speed_limits=ctl.speed_limits_mps,
            period_s=s.timing.sensor_period_s,
            horizon_s=ctl.safety_horizon_s,
            margin_m=ctl.safety_margin_m,
            gamma_per_s=ctl.safety_gamma_per_s,
        )
        header = RunHeader(
            estimator=est.method,
            controller=ctl.method,
            safety=ctl.safety,
            shadows=tuple(est.shadow),
            scenario_name=s.run.name,
            scenario_file=s.source,
            scenario_toml=s.text,
            seed=self.seed,
            plant=self.plant.name,
            model=self.plant.description,
            n=n,
            T=self.T,
            n_ticks=self.n_ticks,
            altitude_m=s.mujoco.altitude_m,
            R=net.comm_range_m,
            r=net.safety_distance_m,
            r_a=net.repulsion_distance_m,
            initial_i=g0.a.copy(),
            initial_j=g0.b.copy(),
            lambda2_every=self.lambda2_every,
            versions=versions(),
        )
        network = detector = fail_tick = None
        T = self.T
        if s.comms_faulty:
            cm = s.comms
            estimators = {"": kcf, **shadows}
            blocks = [("state", "state")] + [(m, "estimate") for m, e in estimators.items() if e.distributed]
            network = Network(
                n,
                T,
                net.comm_range_m,
                streams["comms"],
                blocks,
                packet_loss=cm.packet_loss,
                loss_model=cm.loss_model,
                mean_burst_ticks=cm.mean_burst_ticks,
                fade_start_m=cm.fade_start_m,
                latency_ticks=cm.latency_ticks,
                stale={"estimate": cm.stale_estimate, "state": cm.stale_state},
                max_age_ticks=cm.max_age_ticks,
                channels=cm.channels,
                link_failures=[
                    LinkFailure(lf.a, lf.b, _tick_of(lf.t_s, T), _tick_of(lf.t_s + lf.duration_s, T))
                    for lf in s.faults.link_failures
                ],
            )
        if s.imperfect:
            detector = Detector(sen.detection_probability, sen.max_range_m, streams["detection"])
            fail_tick = np.full(n, np.iinfo(np.int64).max)
            for uf in s.faults.uav_failures:
                fail_tick[uf.uav] = _tick_of(uf.t_s, T)
        return RunParts(
            truth, sampler, sensor, kcf, controller, g0, header, shadows, safety, network, detector, fail_tick
        )

    def steps(self, parts: RunParts | None = None) -> Iterator[StepRecord]:
        """Run the loop from ``parts`` (default: a fresh :meth:`build`),
        yielding one :class:`StepRecord` per tick."""
        p = parts or self.build()
        if p.used:
            raise RuntimeError(
                "these RunParts have run already (their random streams and filters moved on with that run): "
                "take fresh ones from build()"
            )
        p.used = True
        truth, sampler, sensor, kcf, controller, g0 = p.truth, p.sampler, p.sensor, p.estimator, p.controller, p.initial
        shadows, safety = p.shadows, p.safety
        network, detector, fail_tick = p.network, p.detector, p.fail_tick
        R = self.scenario.network.comm_range_m
        connectivity, nan = Connectivity(), float("nan")
        neighbours = NeighbourList(R)  # G(q) each tick (a Verlet list for large teams: the same graphs)
        diverged: set[str] = set()  # the shadow estimators that have turned non-finite
        isfinite = math.isfinite
        faults = alive = detected = exchange = None
        boxes: dict[str, Any] = {}
        delay = self.scenario.control.command_delay_ticks
        zeros = np.zeros(truth.q.shape[0])
        queue: deque[tuple[np.ndarray, np.ndarray]] = deque([(zeros, zeros)] * delay)  # commands on their way
        first_failure = int(fail_tick.min()) if fail_tick is not None else 0
        sharing = [e for e in (kcf, *shadows.values()) if e.distributed]  # (their priors go into the packets)
        live = None  # (None: every UAV alive)
        for k in range(self.n_ticks):
            if fail_tick is not None:  # a run with faults (a failed UAV is silent: its links are gone)
                alive = k < fail_tick
                live = None if k < first_failure else alive
                graph = neighbours(truth.q, live)
            else:
                graph = neighbours(truth.q)
            z, rho = sensor.measure(truth.q, truth.target)
            if detector is not None:  # a run with faults
                assert alive is not None
                detected = detector(truth.q, truth.target, alive)
                z = np.where(detected[:, None], z, nan)  # no detection, no measurement
                if network is not None:
                    payload = np.concatenate([truth.q, truth.p, *[e.x_bar for e in sharing]], axis=1)
                    exchange = network.exchange(k, graph, payload, alive)
                    boxes = exchange.inboxes
                faults = FaultTick(alive, detected, exchange)
            x_hat, M = kcf.update(z, rho, graph, boxes.get(""), detected)
            if not isfinite(x_hat.sum()):  # one sum a tick: a NaN anywhere upstream reaches x_hat
                raise NonFiniteState(_where_nonfinite(k * self.T, truth, x_hat, M))
            cmd = controller(truth.q, truth.p, truth.speed, truth.heading, x_hat, graph, boxes.get("state"))
            if safety is not None:  # (it reads the neighbours' true states: an onboard sensor, not the network)
                cmd, _ = safety(
                    truth.q, truth.p, truth.speed, truth.heading, cmd, graph, controller.initial_link_mask(graph)
                )
            if live is not None:  # a failed UAV holds its speed and heading: no command, nothing clipped
                cmd = ControlCommand(
                    cmd.u,
                    np.where(live, cmd.a, 0.0),
                    np.where(live, cmd.w, 0.0),
                    cmd.saturated & live,
                    None if cmd.filtered is None else cmd.filtered & live,
                    None if cmd.unresolved is None else cmd.unresolved & live,
                )
            w_target = sampler()
            # (over the live UAVs only when some have failed: otherwise the warm-started solve)
            lam2 = connectivity(graph, live, truth.q) if k % self.lambda2_every == 0 else nan
            out = (
                {m: sh.update(z, rho, graph, boxes.get(m), detected) for m, sh in shadows.items()} if shadows else None
            )
            if out is not None and len(diverged) < len(out):  # a shadow does not fly the team: said, not stopped
                for m, (xs, _) in out.items():
                    if m not in diverged and not isfinite(xs.sum()):
                        diverged.add(m)
                        warnings.warn(
                            f"the shadow estimator {m} diverged at t = {k * self.T:.1f} s (its estimate is not "
                            f"finite): its shadow_{m}_* numbers are NaN from there on",
                            ShadowDivergedWarning,
                            stacklevel=2,
                        )
            yield StepRecord(k, k * self.T, truth, graph, z, rho, x_hat, M, cmd, w_target, lam2, g0, out, faults)
            kcf.predict()
            for sh in shadows.values():
                sh.predict()
            if delay:  # the plant gets the command of ``delay`` ticks before
                queue.append((cmd.a, cmd.w))
                a, w = queue.popleft()
                if live is not None:  # (a failed UAV flies none of the commands still on their way to it)
                    a, w = np.where(live, a, 0.0), np.where(live, w, 0.0)
                truth = self.plant.step(a, w, w_target)
            else:
                truth = self.plant.step(cmd.a, cmd.w, w_target)

    def run(self, consumers: Iterable[Consumer] = (), progress: bool = False) -> dict[str, Any]:
        """Run to the end, feeding every record to ``consumers``; returns the summary.

        Each consumer gets ``start(header)``, every record, and ``finish(end)``,
        also when the run stops early (Ctrl-C, an exception: ``end.completed``
        is then False), so recorders can finalise their files; the exception
        then propagates. A Ctrl-C (SIGINT, when run from the main thread)
        stops the run between ticks, so every consumer has seen exactly
        ``end.ticks`` records; a second Ctrl-C interrupts at once. The summary
        (a :class:`~mjtrack.sim.summary.SummaryMetrics` the loop always runs
        first) is the dict written as ``summary.json``. ``progress``: show the
        simulated time on stderr (:class:`mjtrack.progress.Progress`).
        """
        summary = SummaryMetrics()
        consumers = [summary, *consumers]
        parts = self.build()
        self.ticks_done, completed, wall, reason = 0, False, float("nan"), "not started"
        stop: list[int] = []  # the stop signal noted, if one came (see deferred_stop_signals)
        started: list[Consumer] = []
        feed: BatchFeed | None = None
        bar = None
        t0, compiled0 = time.perf_counter(), compiling.seconds()
        # From the first start to the last finish a first stop signal is only noted: the loop stops at the next
        # tick, and the files are finished (a video's last frames, the recorders' flush) before the run stops;
        # after a first signal a second stops it at once, wherever it lands.
        with deferred_stop_signals(stop):
            try:
                for c in consumers:
                    c.start(parts.header)
                    started.append(c)
                # The consumers that take batches of ticks get one batching between them (and the summary
                # its team metrics from it): each tick's metrics are computed once, not once a consumer.
                takers = [c for c in started if TickConsumer.takes_batches(c)]
                feed = BatchFeed(parts.header, [summary, *takers]) if takers else None
                each = [c for c in started if not (feed and c in feed.takers)]  # (the consumers given every record)
                if progress:  # (the command line's display: a bar on a terminal, plain lines elsewhere)
                    from ..progress import Progress, sig

                    T, total_s = self.T, self.n_ticks * self.T
                    bar = Progress(
                        f"{self.scenario.run.name} [{self.plant.name}]",
                        total_s,
                        counts=lambda done, total: f"{sig(done)}/{sig(total)} s simulated",
                    )
                t0, compiled0 = time.perf_counter(), compiling.seconds()
                # A diverging filter overflows (numpy's "overflow encountered in matmul") a tick before its
                # estimate turns non-finite, which the loop then reports itself in one line (NonFiniteState)
                with np.errstate(over="ignore", invalid="ignore"):
                    for rec in self.steps(parts):
                        if feed is not None:  # (first, where the summary is: a consumer that stops the run
                            feed.add(rec)  # from its own call has the batch takers hold its tick)
                        for c in each:
                            c(rec)
                        self.ticks_done += 1
                        if bar is not None:
                            bar.update(self.ticks_done * T)
                        if stop:
                            raise RunInterrupted(stop[0])
                completed = True
            except BaseException as e:
                reason = (
                    f"stopped by {signal.Signals(e.signum).name}"
                    if isinstance(e, RunInterrupted)
                    else "interrupted"
                    if isinstance(e, KeyboardInterrupt)
                    else f"{type(e).__name__}: {e}"
                )
                raise
            finally:
                wall = time.perf_counter() - t0
                if bar is not None:
                    bar.close()
                why = None if completed else reason
                compiled = compiling.seconds() - compiled0  # (of the wall time: kernels compiled, not loaded)
                self.end = RunEnd(completed, self.ticks_done, wall, self.plant.diagnostics(), why, compiled)
                errors = []
                held: BaseException | None = None  # (a second Ctrl-C as the last batch is handed over)
                if feed is not None:  # the ticks since the last batch, to every taker before it finishes
                    try:
                        feed.flush()
                    except Exception as e:
                        errors.append(e)
                    except BaseException as e:  # the consumers still finish, then it is raised
                        held = e
                for c in started:
                    try:
                        c.finish(self.end)
                    except Exception as e:  # finish the others, then report the first
                        errors.append(e)
                if summary in started:  # (a consumer that failed to start leaves no series to take)
                    self.team_series: TeamSeries = summary.series
                if held is not None:
                    raise held
                if errors and completed:
                    raise errors[0]
                if stop and completed:  # a signal as the files were finished: every tick ran, the files are whole
                    raise RunInterrupted(stop[0])
        return summary.result


class FaultWarning(UserWarning):
    """A fault that the run ends before (see :func:`warn_of_faults_beyond`)."""


def warn_of_faults_beyond(s: Scenario, n_ticks: int) -> None:
    """Warn (:class:`FaultWarning`: the command line prints a ``warning:`` line) of
    faults that a run of ``n_ticks`` ends before, and of a command delay as
    long as the run: valid, but surely not what was meant (the run then has
    no fault of that kind, no message or no command at all)."""
    T, end = s.timing.sensor_period_s, n_ticks * s.timing.sensor_period_s
    if s.control.command_delay_ticks >= n_ticks:
        warnings.warn(
            f"{s.source}: control.command_delay_ticks: {s.control.command_delay_ticks} ticks is not less than the "
            f"run's {n_ticks}: no command reaches the UAVs before it ends (they fly straight on)",
            FaultWarning,
            stacklevel=3,
        )
    if s.comms_faulty and s.comms.latency_ticks >= n_ticks:
        warnings.warn(
            f"{s.source}: comms.latency_ticks: {s.comms.latency_ticks} ticks is not less than the run's {n_ticks}: "
            "no message arrives before it ends",
            FaultWarning,
            stacklevel=3,
        )
    starts = {
        "uav_failures": [f.t_s for f in s.faults.uav_failures],
        "link_failures": [f.t_s for f in s.faults.link_failures],
    }
    for what, times in starts.items():
        for k, t_s in enumerate(times):
            if _tick_of(t_s, T) >= n_ticks:
                warnings.warn(
                    f"{s.source}: faults.{what}.{k}.t_s: {t_s:g} s is at or after the run's end ({end:g} s): "
                    "that failure does not happen",
                    FaultWarning,
                    stacklevel=3,
                )
    for k, f in enumerate(s.faults.link_failures):  # (the link is down over the ticks in [t_s, t_s + duration))
        if _tick_of(f.t_s + f.duration_s, T) <= _tick_of(f.t_s, T) < n_ticks:
            warnings.warn(
                f"{s.source}: faults.link_failures.{k}.duration_s: {f.duration_s:g} s from {f.t_s:g} s covers no "
                f"tick (one every {T:g} s): that failure does not happen",
                FaultWarning,
                stacklevel=3,
            )


def _tick_of(t_s: float, T: float) -> int:
    """The first tick at or after time t_s (s)."""
    return math.ceil(t_s / T - 1e-9)


def _where_nonfinite(t: float, truth: PlantState, x_hat: np.ndarray, M: np.ndarray) -> str:
    """One line saying which quantity of which UAVs is not finite at time t."""
    for name, a in (
        ("position", truth.q),
        ("velocity", truth.p),
        ("target state", truth.target[None]),
        ("estimate covariance M", M),
        ("estimate x_hat", x_hat),
    ):
        bad = ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
        if bad.any():
            who = (
                "the target"
                if name == "target state"
                else "UAV"
                + ("s " if bad.sum() > 1 else " ")
                + ", ".join(str(i) for i in np.flatnonzero(bad)[:8])
                + (", ..." if bad.sum() > 8 else "")
            )
            return f"t = {t:.1f} s: the {name} of {who} is not finite (NaN or infinite)"
    return f"t = {t:.1f} s: a non-finite number reached the estimates"


class ShadowDivergedWarning(UserWarning):
    """A shadow estimator's estimate turned non-finite (the run goes on: it does not fly the team)."""


class RunInterrupted(KeyboardInterrupt):
    """The run was stopped by a signal between two ticks (SIGINT: Ctrl-C, or
    SIGTERM: ``kill``, ``timeout``, a scheduler); ``signum`` says which. Every
    consumer has been finished (``end.completed`` is False)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class NonFiniteState(FloatingPointError):
    """A run's state became NaN or infinite; the message says when and where."""


def ignore_stop_signals() -> None:
    """In a worker process of a run or a sweep (a recorder, a renderer, a
    sweep's pool worker): ignore :data:`STOP_SIGNALS`. The parent decides when
    to stop: it ends its work at a boundary (a tick, a finished run) and then
    closes or stops its workers. A signal sent to the whole process group
    (Ctrl-C in a terminal, ``timeout``, a batch scheduler cancelling a job)
    reaches the workers too, and would otherwise kill them first: a recorder
    before it finalised its files, a pool worker in the middle of the pool's
    own bookkeeping (which then hung). So whoever starts such workers stops
    them with SIGKILL or a word on their pipe, never SIGTERM (multiprocessing's
    own way, at exit or when a pool breaks: the recorders and the sweep's pool
    see to it); a recorder whose parent has gone notices by itself."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


@contextlib.contextmanager
def deferred_stop_signals(noted: list[int] | None = None) -> Iterator[list[int]]:
    """Defer SIGINT and SIGTERM to the next boundary of the caller's work (a
    run's tick, a sweep's finished run); yields the list the first signal's
    number is appended to, which the caller checks at each boundary
    (``noted``, if given: a list that already holds a signal makes the next
    one the second).

    A signal landing inside a consumer (say, halfway through sending a batch
    to a recorder process) would leave consumers disagreeing about how many
    ticks they saw; one landing in a library's callback can be swallowed
    there (numba's, in a sweep). The first signal is only noted (the caller
    raises :class:`RunInterrupted` at its boundary); a second one raises at once.
    Outside the main thread, where handlers cannot be installed, nothing is
    deferred; a signal that is ignored (SIGINT in a background job or under
    ``nohup``) stays ignored.
    """
    got: list[int] = noted if noted is not None else []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return

    def on_signal(signum: int, frame: Any) -> None:
        if got:
            raise RunInterrupted(signum)
        got.append(signum)

    previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    for sig, old in previous.items():
        if old is not signal.SIG_IGN:
            signal.signal(sig, on_signal)
    try:
        yield got
    finally:
        for sig, old in previous.items():
            if old is not signal.SIG_IGN:
                signal.signal(sig, old)
