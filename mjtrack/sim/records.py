"""What the loop hands its consumers: a header, one record per tick, an end.

A consumer (metrics, recorders, a notebook's collector) sees a run as

    start(header: RunHeader)  ->  __call__(rec: StepRecord) per tick  ->  finish(end: RunEnd)

and never the :class:`~mjtrack.sim.loop.Simulation` itself. The header and
the end are plain data (they cross process boundaries to the recorder
workers and are written into, and read back from, every log).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np

from ..core.comms import Exchange
from ..core.control import ControlCommand
from ..core.metrics import TeamTick, team_tick
from ..core.network import Graph
from .plants import PlantState

if TYPE_CHECKING:
    from .scenario import Scenario

__all__ = ["StepRecord", "FaultTick", "RunHeader", "RunEnd", "Consumer"]


class FaultTick(NamedTuple):
    """What the faults did at one tick (a run with ``comms``, ``faults`` or
    imperfect ``sensing``; see :mod:`mjtrack.core.comms`).

    alive: (N,) the UAVs not failed; detected: (N,) the UAVs that measured the
    target; exchange: the network's tick (None: a perfect network).
    """

    alive: np.ndarray
    detected: np.ndarray
    exchange: Exchange | None


class StepRecord(NamedTuple):
    """Everything that happened at one sensor tick (arrays are not reused).

    k: tick index; t: time, s.
    truth: plant state at t (UAVs and target).
    graph: proximity graph G(q) at t; initial: G_0.
    z: (N, 2) measurements, m; rho: (N,) measurement variances, m^2.
    x_hat: (N, 4) posterior estimates; M: (N, 4, 4) posterior covariances.
    command: the controller's output at t (after the safety layer): applied over
        [t, t + T), or with ``control.command_delay_ticks`` = d over [t + d T, t + (d + 1) T)
        (the plant gets the command of d ticks before; a, w = 0 over the first d ticks).
    target_accel: (2,) target acceleration w(k) over [t, t + T), m/s^2.
    lambda2: algebraic connectivity of ``graph`` (NaN on ticks where it is not sampled).
    shadows: the shadow estimators' (x_hat, M) by method (``estimation.shadow``),
    run on the same measurements without feeding the controller; None if there are none.
    faults: the tick's :class:`FaultTick`, None in a run without faults.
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
    shadows: dict[str, tuple[np.ndarray, np.ndarray]] | None = None
    faults: FaultTick | None = None

    @property
    def team(self) -> TeamTick:
        """Team-level metrics at t over the live UAVs (as the summary and the log have them), computed on
        access; without the counts of pairs within r and initial links beyond R (a record does not
        carry r and R: the tick's batch, or the log, has them)."""
        alive = self.faults.alive if self.faults is not None else None
        return team_tick(
            self.truth.q, self.truth.target, self.x_hat, self.M, self.graph, self.initial, self.lambda2, alive
        )


@dataclass(frozen=True)
class RunHeader:
    """What produced a run, and the constants every view of it needs.

    scenario_name, scenario_file: the scenario's ``run.name`` and where it was read.
    scenario_toml: the exact scenario text that ran (overrides applied).
    seed: the run's seed; plant: plant name; model: the plant's model
    description (the composed MJCF on the MuJoCo plant, "" otherwise), or a
    function that returns it: it is made only when a consumer reads
    :attr:`model_xml` (writing a large scene's MJCF takes seconds), and
    always before the header is pickled for a worker.
    n: UAVs; T: sensor period, s; n_ticks: ticks planned; altitude_m: UAV
    altitude, m; R, r, r_a: communication range, safety and repulsion
    distances, m; initial_i, initial_j: (L0,) links of G_0 (i < j);
    lambda2_every: lambda_2 is sampled every this many ticks;
    versions: mjtrack's and its libraries' versions (and the git revision);
    estimator: the method every UAV's controller used; shadows: the methods
    run beside it on the same measurements; controller, safety: the
    ``control.method`` and ``control.safety`` that flew the team.
    """

    scenario_name: str
    scenario_file: str
    scenario_toml: str
    seed: int
    plant: str
    model: str | Callable[[], str] = field(repr=False)
    n: int
    T: float
    n_ticks: int
    altitude_m: float
    R: float
    r: float
    r_a: float
    initial_i: np.ndarray
    initial_j: np.ndarray
    lambda2_every: int
    versions: dict[str, str] = field(default_factory=dict)
    estimator: str = "kcf"
    shadows: tuple[str, ...] = ()
    controller: str = "paper"
    safety: str = "none"

    @property
    def model_xml(self) -> str:
        """The plant's model description (composed on first access)."""
        if callable(self.model):
            object.__setattr__(self, "model", self.model())
        return str(self.model)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["model"] = self.model_xml
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    def scenario(self) -> Scenario:
        """The scenario that ran, parsed again from its text."""
        import tomllib

        from .scenario import parse_scenario

        return parse_scenario(tomllib.loads(self.scenario_toml), source=self.scenario_file or "<run>")

    def about(self) -> str:
        """One line of what produced the run (:func:`.provenance.about`, with the versions it recorded)."""
        from .provenance import about

        details = f"seed {self.seed}, {self.plant} plant"
        return about(self.scenario_name, self.scenario().sha256(), details, self.versions)

    def metadata(self) -> dict[str, str]:
        """String key/values for a log's metadata record (see :meth:`from_metadata`)."""
        return {
            "scenario": self.scenario_name,
            "scenario_file": self.scenario_file,
            "seed": str(self.seed),
            "plant": self.plant,
            "n_uav": str(self.n),
            "sensor_period_s": repr(self.T),
            "n_ticks": str(self.n_ticks),
            "lambda2_every_ticks": str(self.lambda2_every),
            "altitude_m": repr(self.altitude_m),
            "comm_range_m": repr(self.R),
            "safety_distance_m": repr(self.r),
            "repulsion_distance_m": repr(self.r_a),
            "initial_links": json.dumps([[int(i), int(j)] for i, j in zip(self.initial_i, self.initial_j)]),
            "versions": json.dumps(self.versions),
            "estimator": self.estimator,
            "shadows": json.dumps(list(self.shadows)),
            "controller": self.controller,
            "safety": self.safety,
            "git_revision": self.versions.get("git_revision", ""),
        }

    def provenance(self) -> dict[str, Any]:
        """:meth:`metadata`, less G_0's links, with each value of its JSON type
        (numbers as numbers, the versions a mapping, the shadows a list): what
        an export says produced its tables."""
        md: dict[str, Any] = self.metadata()
        del md["initial_links"]
        md |= {
            "seed": self.seed, "n_uav": self.n, "sensor_period_s": self.T, "n_ticks": self.n_ticks,
            "lambda2_every_ticks": self.lambda2_every, "altitude_m": self.altitude_m, "comm_range_m": self.R,
            "safety_distance_m": self.r, "repulsion_distance_m": self.r_a, "versions": dict(self.versions),
            "shadows": list(self.shadows),
        }  # fmt: skip
        return md

    @classmethod
    def from_metadata(
        cls,
        md: dict[str, str],
        scenario_toml: str,
        model_xml: str,
        initial: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> RunHeader:
        """Rebuild a header from a log's metadata. Logs written before the
        header carried the ranges and G_0 (mjtrack 0.1) take them from the
        scenario text and ``initial`` (the first tick's links)."""
        import tomllib

        raw: dict[str, Any] = tomllib.loads(scenario_toml)
        net, mj = raw.get("network", {}), raw.get("mujoco", {})

        def num(key: str, section: dict[str, Any], name: str, default: float) -> float:
            return float(md[key]) if key in md else float(section.get(name, default))

        if "initial_links" in md:
            links = np.asarray(json.loads(md["initial_links"]), np.int64).reshape(-1, 2)
            ii, jj = links[:, 0], links[:, 1]
        elif initial is not None:
            ii, jj = (np.asarray(x, np.int64) for x in initial)
        else:
            ii = jj = np.empty(0, np.int64)
        return cls(
            scenario_name=md.get("scenario", ""),
            scenario_file=md.get("scenario_file", ""),
            scenario_toml=scenario_toml,
            seed=int(md.get("seed", 0)),
            plant=md.get("plant", ""),
            model=model_xml,
            n=int(md["n_uav"]),
            T=float(md["sensor_period_s"]),
            n_ticks=int(md["n_ticks"]),
            altitude_m=num("altitude_m", mj, "altitude_m", 100.0),
            R=num("comm_range_m", net, "comm_range_m", 350.0),
            r=num("safety_distance_m", net, "safety_distance_m", 50.0),
            r_a=num("repulsion_distance_m", net, "repulsion_distance_m", 120.0),
            initial_i=ii,
            initial_j=jj,
            lambda2_every=int(md.get("lambda2_every_ticks", 1)),
            versions=json.loads(md.get("versions", "{}")),
            estimator=md.get("estimator", "kcf"),
            shadows=tuple(json.loads(md.get("shadows", "[]"))),
            controller=md.get("controller", "paper"),
            safety=md.get("safety", "none"),
        )


@dataclass(frozen=True)
class RunEnd:
    """How a run ended.

    completed: it ran to its last tick (False after Ctrl-C, SIGTERM or an error).
    ticks: ticks every consumer has seen. wall_time_s: the loop's wall time, s.
    plant_warnings: the plant's warnings by name (MuJoCo's), or None for a
    plant that has none to report.
    reason: why a run that did not complete stopped (None if it completed).
    compile_s: seconds of ``wall_time_s`` numba spent compiling the large-team
    kernels (:mod:`mjtrack.core.compiling`: a machine's first run; 0 once they
    are cached; NaN where not known: a log written before it was recorded, a
    run that did not say how it ended).
    """

    completed: bool
    ticks: int
    wall_time_s: float
    plant_warnings: dict[str, int] | None = None
    reason: str | None = None
    compile_s: float = math.nan

    @property
    def warning_count(self) -> int | None:
        return None if self.plant_warnings is None else sum(self.plant_warnings.values())

    def metadata(self) -> dict[str, str]:
        return {
            "completed": "true" if self.completed else "false",
            "ticks": str(self.ticks),
            "wall_time_s": repr(self.wall_time_s),
            "mujoco_warnings": json.dumps(self.warning_count),
            "plant_warnings": json.dumps(self.plant_warnings),
            "reason": self.reason or "",
            "compile_s": repr(self.compile_s),
        }

    @classmethod
    def from_metadata(cls, md: dict[str, str]) -> RunEnd:
        warn = json.loads(md.get("plant_warnings", "null"))
        if warn is None and json.loads(md.get("mujoco_warnings", "null")) is not None:
            warn = {"total": int(json.loads(md["mujoco_warnings"]))}  # mjtrack 0.1 logs: the count only
        return cls(
            md.get("completed") == "true",
            int(md.get("ticks", 0)),
            float(md.get("wall_time_s", "nan")),
            warn,
            md.get("reason") or None,
            float(md.get("compile_s", "nan")),
        )


class Consumer(Protocol):
    """Anything that takes a run: metrics, recorders, collectors."""

    def start(self, header: RunHeader) -> None: ...

    def __call__(self, rec: StepRecord) -> None: ...

    def finish(self, end: RunEnd) -> None: ...
