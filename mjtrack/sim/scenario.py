"""Scenarios: validated, frozen configuration loaded from TOML.

A scenario file has one table per subsystem (see ``scenarios/`` and the
README for every key). Every value carries its unit in its key name
(``_m``, ``_s``, ``_mps``, ``_mps2``, ``_rps``, ``_kg``). Values the paper
leaves open have documented defaults here, in one place.

Errors are :class:`ScenarioError`: one line naming the file, the dotted key
and the reason, e.g.::

    scenarios/bad.toml: network.repulsion_distance_m: must be larger than
    network.safety_distance_m (r < r_a), got r_a=100.0 <= r=120.0
"""

from __future__ import annotations

import datetime
import functools
import hashlib
import math
import tomllib
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from ..core.network import closest_pair
from ..files import as_path
from .tomltext import toml_text

if TYPE_CHECKING:
    from ..core.guarantees import PotentialParams

__all__ = [
    "Scenario",
    "ScenarioError",
    "check_plant",
    "load_scenario",
    "parse_scenario",
    "apply_overrides",
    "parse_override",
]


class ScenarioError(ValueError):
    """A scenario that cannot be run: ``source: key: reason`` on one line."""

    def __init__(self, source: str, key: str, reason: str):
        self.source, self.key, self.reason = source, key, reason
        super().__init__(f"{source}: {key}: {reason}" if key else f"{source}: {reason}")


#: Largest magnitude of any number in a scenario: a coordinate of 1e6 m is 1000 km,
#: far beyond any team's range, and keeps products and squares well inside float64.
MAX_MAGNITUDE = 1e6
#: The most seeds a sweep or a study runs per grid point (``sweep.seeds``, ``--seeds``).
MAX_SEEDS = 100_000
#: Smallest measurement noise sigma_0, m (below it the variance underflows or the gain's denominator is singular).
SIGMA0_MIN_M = 1e-3
#: Smallest bound of a truncated Gaussian, in standard deviations (its rejection sampler then accepts >= 11 %).
TRUNCATION_MIN_SIGMA = 0.5
#: Most UAVs a scenario may have (a 100 000-UAV team needs tens of GB for its MuJoCo scene).
MAX_UAVS = 100_000

# Scalars are strict: a boolean or a quoted number is refused, not coerced (ints are floats).
PositiveFloat = Annotated[float, Field(strict=True, gt=0, le=MAX_MAGNITUDE, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(strict=True, ge=0, le=MAX_MAGNITUDE, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(strict=True, ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE, allow_inf_nan=False)]
StrictInt = Annotated[int, Field(strict=True)]
StrictStr = Annotated[str, Field(strict=True)]
Vec2 = tuple[FiniteFloat, FiniteFloat]
Probability = Annotated[float, Field(strict=True, ge=0, le=1, allow_inf_nan=False)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class RunSection(_Section):
    """[run]: name, length and seed of a run."""

    name: StrictStr = "unnamed"
    description: StrictStr = ""
    duration_s: Annotated[float, Field(strict=True, gt=0, le=1e9, allow_inf_nan=False)] = 60.0
    seed: Annotated[int, Field(strict=True, ge=0, lt=2**63)] = 0


class TimingSection(_Section):
    """[timing]: the sensor/control period T and the physics step.

    ``sensor_period_s`` must be an integer multiple of ``physics_timestep_s``.
    """

    sensor_period_s: Annotated[float, Field(strict=True, gt=0, le=60.0, allow_inf_nan=False)] = 0.1  # T
    physics_timestep_s: Annotated[float, Field(strict=True, ge=1e-6, le=60.0, allow_inf_nan=False)] = 0.005


class NetworkSection(_Section):
    """[network]: ranges of the proximity graph and the potentials, 0 < r < r_a < r_c < R."""

    comm_range_m: PositiveFloat = 350.0  # R
    safety_distance_m: PositiveFloat = 50.0  # r
    repulsion_distance_m: PositiveFloat = 120.0  # r_a (paper leaves open)
    attraction_distance_m: PositiveFloat = 250.0  # r_c (paper leaves open)


class TargetSection(_Section):
    """[target]: initial state and the random acceleration w(k) of the CV model.

    ``accel_noise``:
      * ``gaussian``: w ~ N(0, accel_std^2 I) (paper Section 7);
      * ``truncated_gaussian``: the same, redrawn until ||w|| <= accel_bound
        (truly bounded, the paper's b_w);
      * ``uniform_disk``: uniform on the disk ||w|| <= accel_bound.
    """

    initial_position_m: Vec2 = (600.0, 600.0)
    initial_velocity_mps: Vec2 = (15.0, 10.0)
    accel_noise: Literal["gaussian", "truncated_gaussian", "uniform_disk"] = "gaussian"
    accel_std_mps2: NonNegFloat = 5.0
    accel_bound_mps2: PositiveFloat = 10.0  # b_w: 2 sigma of the paper's N(0, 5^2)


class SensingSection(_Section):
    """[sensing]: z_i = H x + v_i, R_i = (alpha (d_i - r_s)^2 + sigma_0^2) I.

    ``noise`` is ``gaussian`` or ``truncated_gaussian`` (each component of v_i
    redrawn until it lies within ``noise_bound_sigma`` standard deviations:
    the paper's bounded measurement noise b_v).
    """

    alpha: NonNegFloat = 0.003  # dimensionless: m^2 of variance per m^2 of (d - r_s)^2
    standoff_m: NonNegFloat = 150.0  # r_s
    sigma0_m: NonNegFloat = 10.0  # sigma_0
    noise: Literal["gaussian", "truncated_gaussian"] = "gaussian"
    noise_bound_sigma: PositiveFloat = 3.0
    detection_probability: Probability = 1.0  # P(a UAV measures the target in a tick); a miss: predict only
    max_range_m: PositiveFloat | None = None  # no measurement beyond this distance from the target


EstimatorName = Literal["kcf", "local", "centralized", "icf"]


class EstimationSection(_Section):
    """[estimation]: the estimator every UAV's controller uses, and the ones run beside it.

    ``method``: ``kcf`` (the paper's Kalman consensus filter, Eqs. 3-5,
    discretised), ``local`` (each UAV's own Kalman filter), ``centralized``
    (one filter fusing every measurement: the optimal reference, not
    distributed) or ``icf`` (the information-weighted consensus filter, with
    ``consensus_iterations`` rounds a tick). ``shadow``: more estimators run
    on the same measurements without feeding the controller, logged and
    summarised beside it (``shadow_<method>_...`` keys).

    ``consensus_gain`` is eps in gamma_i = eps / (1 + ||M_i||_F) (Olfati-Saber
    2009); with ``consensus_normalization = "degree"`` gamma_i is further
    divided by max(1, |N_i|) so the consensus step stays a contraction in
    dense graphs. ``initial_estimate``: ``sampled`` draws x_hat_i(0) ~
    N(x(0), P0) independently per UAV; ``truth`` starts at x(0); ``fixed``
    uses ``initial_estimate_value`` for every UAV.
    """

    process_noise_q: NonNegFloat = 100.0  # Q = q I_2, (m/s^2)^2
    initial_covariance_diag: tuple[PositiveFloat, PositiveFloat, PositiveFloat, PositiveFloat] = (
        500.0,
        500.0,
        50.0,
        50.0,
    )  # P0: m^2, m^2, (m/s)^2, (m/s)^2
    consensus_gain: NonNegFloat = 0.5  # eps
    consensus_normalization: Literal["degree", "none"] = "degree"
    initial_estimate: Literal["sampled", "truth", "fixed"] = "sampled"
    initial_estimate_value: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat] | None = None
    method: EstimatorName = "kcf"
    shadow: list[EstimatorName] = []
    consensus_iterations: Annotated[int, Field(strict=True, ge=1, le=1000)] = 5  # ICF rounds a tick


class ControlSection(_Section):
    """[control]: the controller, its input limits and an optional safety layer.

    ``method``: ``paper`` (Eqs. 14-16: repulsion from all neighbours,
    attraction and velocity consensus on the initial links) or ``flocking``
    (Olfati-Saber 2006 with navigational feedback: the same repulsion, no
    attraction, velocity consensus with all current neighbours). ``safety``:
    ``none``, or a filter on the commands that looks ``safety_horizon_s``
    ahead and keeps pairs ``safety_margin_m`` outside r and initial links as
    far inside R (see ``mjtrack.core.safety``): ``lookahead`` (sampled
    predicted paths) or ``cbf`` (a closed-form barrier per link, with the
    barrier condition h' >= -``safety_gamma_per_s`` h).
    """

    #: eps of the sigma-norm (Olfati-Saber 2006); at least 1e-9: below, sqrt(1 + eps d^2) - 1 loses its
    #: digits to round-off at these distances (1e-18 moved the closest pair of a 10 s run by 1 m)
    sigma_eps: Annotated[float, Field(strict=True, ge=1e-9, le=MAX_MAGNITUDE, allow_inf_nan=False)] = 0.1
    repulsion_gain_mps2: NonNegFloat = 20.0  # alpha_1
    attraction_gain_mps2: NonNegFloat = 20.0  # alpha_2
    c1: PositiveFloat = 0.04  # position feedback gain, 1/s^2
    c2: PositiveFloat = 0.4  # velocity feedback gain, 1/s
    b: NonNegFloat = 0.5  # b_i of the sgn velocity term, m/s^2
    accel_limits_mps2: Vec2 = (-5.0, 5.0)  # [a_min, a_max]
    turn_rate_limits_rps: Vec2 = (-0.3, 0.3)  # [w_min, w_max]
    speed_limits_mps: Vec2 = (20.0, 30.0)  # [p_v,min, p_v,max]
    method: Literal["paper", "flocking"] = "paper"
    safety: Literal["none", "lookahead", "cbf"] = "none"
    safety_horizon_s: Annotated[float, Field(strict=True, gt=0, le=60.0, allow_inf_nan=False)] = 4.0
    safety_margin_m: NonNegFloat = 10.0
    safety_gamma_per_s: Annotated[float, Field(strict=True, gt=0, le=100.0, allow_inf_nan=False)] = 0.5  # cbf's gamma
    # Commands applied this many ticks late (computation and link delay); until the first one
    # arrives a UAV holds its speed and heading (a = w = 0).
    command_delay_ticks: Annotated[int, Field(strict=True, ge=0, le=10_000)] = 0


class UavsSection(_Section):
    """[uavs]: the team. Give one of ``positions_m``, a ``grid`` or a ``random`` layout."""

    positions_m: Annotated[list[Vec2], Field(max_length=MAX_UAVS)] | None = None
    grid: GridLayout | None = None
    random: RandomLayout | None = None
    initial_speed_mps: PositiveFloat = 21.0
    initial_heading_rad: FiniteFloat | list[FiniteFloat] = 0.79


class GridLayout(_Section):
    """A rows x cols grid of UAVs with spacing ``spacing_m``, its lower-left UAV
    at ``origin_m`` or its centre at ``centre_m`` (one of the two; a centre
    keeps the grid around the same point as ``count`` changes in a sweep)."""

    count: Annotated[int, Field(strict=True, gt=0, le=MAX_UAVS)]
    spacing_m: PositiveFloat
    origin_m: Vec2 | None = None  # default (0, 0)
    centre_m: Vec2 | None = None
    columns: Annotated[int, Field(strict=True, gt=0, le=MAX_UAVS)] | None = None  # default: ceil(sqrt(count))

    @property
    def shape(self) -> tuple[int, int]:
        """(columns, rows)."""
        cols = self.columns or math.ceil(math.sqrt(self.count))
        return cols, math.ceil(self.count / cols)

    def positions(self) -> np.ndarray:
        """(count, 2) positions, m, row by row from the lower left."""
        cols, rows = self.shape
        k = np.arange(self.count)
        cells = self.spacing_m * np.stack([k % cols, k // cols], axis=1).astype(float)
        if self.centre_m is not None:
            return np.asarray(self.centre_m) + cells - 0.5 * self.spacing_m * np.array([cols - 1, rows - 1])
        return np.asarray(self.origin_m or (0.0, 0.0)) + cells


class RandomLayout(_Section):
    """``count`` UAVs drawn uniformly in a square, no two closer than
    ``min_spacing_m`` (dart throwing). Without a ``seed`` the layout is drawn
    from the run's seed (a sweep over seeds is a sweep over layouts); with one
    it is that layout for every run seed. The square's side is ``side_m``, or ``mean_spacing_m``
    times sqrt(count) (one of the two: a mean spacing keeps the density as
    ``count`` changes in a sweep); its lower-left corner is at ``origin_m`` or
    its centre at ``centre_m``."""

    count: Annotated[int, Field(strict=True, gt=0, le=MAX_UAVS)]
    side_m: PositiveFloat | None = None
    mean_spacing_m: PositiveFloat | None = None
    min_spacing_m: PositiveFloat = 100.0
    origin_m: Vec2 | None = None  # default (0, 0)
    centre_m: Vec2 | None = None
    seed: Annotated[int, Field(strict=True, ge=0, lt=2**63)] | None = None

    @property
    def side(self) -> float:
        """The square's side, m."""
        if self.side_m is not None:
            return self.side_m
        assert self.mean_spacing_m is not None  # (validated: one of the two)
        return self.mean_spacing_m * math.sqrt(self.count)

    @property
    def lower_left(self) -> tuple[float, float]:
        """The square's lower-left corner, m."""
        if self.centre_m is None:
            x, y = self.origin_m or (0.0, 0.0)
            return (x, y)
        h = 0.5 * self.side
        return (self.centre_m[0] - h, self.centre_m[1] - h)

    def positions(self, run_seed: int) -> np.ndarray:
        """(count, 2) positions, m, for a run with seed ``run_seed``; ValueError if they do not fit."""
        seed = run_seed if self.seed is None else self.seed
        return _random_layout(self.count, self.side, self.min_spacing_m, self.lower_left, seed).copy()


@functools.lru_cache(maxsize=64)
def _random_layout(
    count: int, side_m: float, min_spacing_m: float, origin_m: tuple[float, float], seed: int
) -> np.ndarray:
    """See :class:`RandomLayout` (cached). Dart throwing: a candidate is kept unless
    it falls within ``min_spacing_m`` of one placed before. Only the placed points
    in the cells around it (cells of that size, two either way: a point further
    off is further than the spacing, whatever the rounding of its cell) are tested,
    so a layout takes time linear in ``count`` (it was quadratic: 11.7 s for
    10 000 UAVs); the decisions, and so the positions, are the same."""
    rng = np.random.default_rng([seed, 0x6C61796F7574])  # ("layout"): apart from the run's streams
    pts = np.empty((count, 2))
    placed, tries, d2 = 0, 0, min_spacing_m**2
    cells: dict[tuple[int, int], list[tuple[float, float]]] = {}
    while placed < count:
        if tries > 200 * count + 1000:
            raise ValueError(
                f"cannot place {count} UAVs {min_spacing_m:g} m apart in a {side_m:g} m square (placed {placed})"
            )
        tries += 1
        cx, cy = rng.uniform(0.0, side_m, 2).tolist()
        i, j = math.floor(cx / min_spacing_m), math.floor(cy / min_spacing_m)
        if any(
            (px - cx) ** 2 + (py - cy) ** 2 < d2
            for di in range(-2, 3)
            for dj in range(-2, 3)
            for px, py in cells.get((i + di, j + dj), ())
        ):
            continue
        cells.setdefault((i, j), []).append((cx, cy))
        pts[placed] = cx, cy
        placed += 1
    pts += np.asarray(origin_m)
    pts.flags.writeable = False
    return pts


UavsSection.model_rebuild()


class CommsSection(_Section):
    """[comms]: the network between the UAVs (:mod:`mjtrack.core.comms`).
    Everything off by default, which is the paper's exchange exactly."""

    channels: Annotated[list[Literal["estimate", "state"]], Field(min_length=1, max_length=2)] = [
        "estimate",
        "state",
    ]  # which messages the faults hit
    packet_loss: Probability = 0.0  # per directed link and tick (long-run rate)
    loss_model: Literal["iid", "gilbert_elliott"] = "iid"
    mean_burst_ticks: Annotated[float, Field(strict=True, ge=1, le=1e6, allow_inf_nan=False)] = 5.0
    fade_start_m: PositiveFloat | None = None  # delivery probability falls from 1 here to 0 at R
    latency_ticks: Annotated[int, Field(strict=True, ge=0, le=10_000)] = 0
    # A missing message: leave the neighbour out (drop), or use the last one, brought forward (hold).
    # Measured (README, "Imperfect networks"): drop estimates (a stale prior pulls the consensus back),
    # hold states (a neighbour left out of the repulsion is a collision risk).
    stale_estimate: Literal["drop", "hold"] = "drop"
    stale_state: Literal["drop", "hold"] = "hold"
    max_age_ticks: Annotated[int, Field(strict=True, ge=0, le=10_000)] = 10  # ``hold``: forget older messages


class LinkFailureSpec(_Section):
    """One scheduled link failure: UAVs a and b carry nothing over [t_s, t_s + duration_s)."""

    a: Annotated[int, Field(strict=True, ge=0, lt=MAX_UAVS)]
    b: Annotated[int, Field(strict=True, ge=0, lt=MAX_UAVS)]
    t_s: NonNegFloat
    duration_s: PositiveFloat


class UavFailureSpec(_Section):
    """One UAV failure: from t_s on the UAV is silent (sends, receives and senses
    nothing) and its autopilot holds its last speed and heading."""

    uav: Annotated[int, Field(strict=True, ge=0, lt=MAX_UAVS)]
    t_s: NonNegFloat


class FaultsSection(_Section):
    """[faults]: scheduled failures of links and UAVs."""

    link_failures: list[LinkFailureSpec] = []
    uav_failures: list[UavFailureSpec] = []


class SweepVariant(_Section):
    """One named set of overrides of a [sweep] (e.g. a controller and its safety layer)."""

    name: Annotated[str, Field(strict=True, min_length=1, max_length=80)]
    set: dict[str, Any] = {}

    @field_validator("set")
    @classmethod
    def _dotted(cls, v: dict[str, Any]) -> dict[str, Any]:
        """TOML's unquoted ``set = { control.safety = "lookahead" }`` is a nested
        table, ``{"control": {"safety": ...}}``: flattened to dotted keys, each
        set alone (as a nested table it replaced the whole [control] of the
        scenario, every other key back to its default). A quoted key's table,
        ``{ "uavs.grid" = {...} }``, stays one value."""

        def flat(prefix: str, d: dict[str, Any]) -> dict[str, Any]:
            out: dict[str, Any] = {}
            for k, x in d.items():
                key = f"{prefix}{k}"
                out |= flat(key + ".", x) if isinstance(x, dict) and "." not in k else {key: x}
            return out

        return flat("", v)


class SweepSection(_Section):
    """[sweep]: a recipe, what ``mjtrack sweep FILE`` runs where the command
    line does not say; ``mjtrack run`` ignores it.

    ``grid`` maps dotted keys to the values to sweep (every combination is a
    grid point, as ``--grid``); ``variants`` are named override sets crossed
    with the grid (``[[sweep.variants]]`` with ``name`` and ``set``);
    ``seeds``, ``plants`` and ``duration_s`` are the defaults of ``--seeds``,
    ``--plant`` and ``--duration``.
    """

    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] = {}
    variants: list[SweepVariant] = []
    seeds: Annotated[int, Field(strict=True, gt=0, le=MAX_SEEDS)] | None = None
    plants: Annotated[list[Literal["mujoco", "kinematic"]], Field(min_length=1)] | None = None
    duration_s: Annotated[float, Field(strict=True, gt=0, le=1e9, allow_inf_nan=False)] | None = None


class MujocoSection(_Section):
    """[mujoco]: the physical plant's parameters, which trade fidelity for realism.

    * ``uav_mass_kg``: airframe mass m (also sets the servo gains kv = m / tau).
    * ``speed_servo_tau_s``: time constant of the velocity-vector autopilot;
      smaller follows Eq. (10) more closely, larger is softer.
    * ``yaw_servo_tau_s``: time constant of the turn-rate servo.
    * ``drag_coefficient_nspm``: linear aerodynamic drag c (N s/m), realised as
      slide-joint damping and fed forward by the autopilot.
    * ``thrust_margin``: actuator force limit as a multiple of m * u_max, where
      u_max = sqrt(a_max^2 + (v_max w_max)^2) is the largest planar
      acceleration Eq. (11) can ask for; below 1 the plant cannot follow.
    * ``target_mass_kg``, ``target_servo_tau_s``: the same for the target.
    """

    integrator: Literal["implicitfast", "implicit", "euler", "rk4"] = "implicitfast"
    altitude_m: PositiveFloat = 100.0
    #: (at least a milligram: MuJoCo refuses a moving body lighter than its mjMINVAL)
    uav_mass_kg: Annotated[float, Field(strict=True, ge=1e-6, le=MAX_MAGNITUDE, allow_inf_nan=False)] = 18.0
    speed_servo_tau_s: PositiveFloat = 0.02
    yaw_servo_tau_s: PositiveFloat = 0.02
    drag_coefficient_nspm: NonNegFloat = 0.9
    thrust_margin: PositiveFloat = 1.5
    target_mass_kg: Annotated[float, Field(strict=True, ge=1e-6, le=MAX_MAGNITUDE, allow_inf_nan=False)] = 1500.0
    target_servo_tau_s: PositiveFloat = 0.02
    #: "servo": the turn rate is servoed directly (the fidelity reference, close to
    #: Eq. (10)); "bank_to_turn": a coordinated turn, w = g tan(phi) / V_air, from a
    #: bank angle phi with first-order roll dynamics and bank and roll-rate limits.
    airframe: Literal["servo", "bank_to_turn"] = "servo"
    bank_limit_rad: Annotated[float, Field(strict=True, gt=0, lt=1.4, allow_inf_nan=False)] = 0.785  # 45 deg
    roll_rate_limit_rps: PositiveFloat = 1.047  # 60 deg/s
    roll_tau_s: PositiveFloat = 0.3  # first-order roll response, bank command -> bank angle
    #: per-UAV spread of mass and drag: each UAV's m and c are scaled by 1 + U(-s, s),
    #: drawn from the run's ``airframe`` stream; the autopilot stays tuned for the nominal values.
    mass_spread: Annotated[float, Field(strict=True, ge=0, lt=1, allow_inf_nan=False)] = 0.0


class WindSection(_Section):
    """[wind]: the air the UAVs fly through (see :mod:`mjtrack.core.wind`).

    * ``speed_mps``, ``direction_rad``: the steady wind; the direction is where
      it blows *towards*, counter-clockwise from the world x axis (add pi for
      the meteorological "from" direction).
    * ``turbulence``: "none" or "dryden" (a frozen Dryden field, MIL-F-8785C,
      each UAV seeing it at its own position, from the run's ``wind`` stream).
    * ``turbulence_intensity_mps``, ``scale_length_m``: sigma_u and L_u; the
      defaults are MIL-F-8785C's low-altitude values at 100 m for moderate
      turbulence (W20 = 15.4 m/s): 2.1 m/s and 262 m.

    The target is a ground vehicle and feels no wind; the kinematic plant is
    the ideal Eq. (10) and ignores it.
    """

    speed_mps: Annotated[float, Field(strict=True, ge=0, le=100, allow_inf_nan=False)] = 0.0
    direction_rad: FiniteFloat = 0.0
    turbulence: Literal["none", "dryden"] = "none"
    turbulence_intensity_mps: Annotated[float, Field(strict=True, ge=0, le=50, allow_inf_nan=False)] = 2.1
    scale_length_m: Annotated[float, Field(strict=True, ge=1.0, le=MAX_MAGNITUDE, allow_inf_nan=False)] = 262.0

    @property
    def active(self) -> bool:
        """Whether there is any air motion at all."""
        return self.speed_mps > 0 or (self.turbulence == "dryden" and self.turbulence_intensity_mps > 0)


class Scenario(_Section):
    """A whole scenario. Build with :func:`load_scenario` or :func:`parse_scenario`.

    Frozen: change a field with :meth:`with_overrides` (dotted keys), which
    re-validates and returns a new scenario.
    """

    run: RunSection = RunSection()
    timing: TimingSection = TimingSection()
    network: NetworkSection = NetworkSection()
    target: TargetSection = TargetSection()
    sensing: SensingSection = SensingSection()
    estimation: EstimationSection = EstimationSection()
    control: ControlSection = ControlSection()
    uavs: UavsSection  # required: there is no default team
    mujoco: MujocoSection = MujocoSection()
    wind: WindSection = WindSection()
    comms: CommsSection = CommsSection()
    faults: FaultsSection = FaultsSection()
    sweep: SweepSection | None = None  # a recipe for ``mjtrack sweep``; not part of a run

    # Where it came from and its raw table, kept for logs and overrides.
    _source: str = PrivateAttr("<memory>")
    _raw: dict = PrivateAttr(default_factory=dict)
    _text: str | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _cross_checks(self, info: ValidationInfo) -> Scenario:
        self._source = (info.context or {}).get("source", "<memory>")
        _check(self)
        return self

    @property
    def source(self) -> str:
        """The file (or ``<memory>``) this scenario was read from."""
        return self._source

    @property
    def text(self) -> str:
        """The scenario file's exact text, or the canonical TOML if built in code."""
        return self._text if self._text is not None else self.to_toml()

    # ------------------------------------------------------------------ derived
    def potential_params(self) -> PotentialParams:
        """The potentials' and tracking feedback's parameters, for the guarantee monitor."""
        from ..core.guarantees import PotentialParams

        n, c = self.network, self.control
        return PotentialParams(
            n.safety_distance_m,
            n.repulsion_distance_m,
            n.attraction_distance_m,
            n.comm_range_m,
            c.sigma_eps,
            c.repulsion_gain_mps2,
            c.attraction_gain_mps2,
            c.c1,
            c.c2,
        )

    @property
    def comms_faulty(self) -> bool:
        """Whether any packet can be lost or late (else the exchange is the paper's)."""
        c = self.comms
        return bool(c.packet_loss > 0 or c.fade_start_m is not None or c.latency_ticks or self.faults.link_failures)

    @property
    def network_faulty(self) -> bool:
        """Whether links can be lost or UAVs fail (what a video's legend and status show), sensing aside."""
        return bool(self.comms_faulty or self.faults.uav_failures)

    @property
    def imperfect(self) -> bool:
        """Whether the run has any network, sensing or UAV fault."""
        sen = self.sensing
        return bool(self.network_faulty or sen.detection_probability < 1 or sen.max_range_m is not None)

    @property
    def bounded_noise(self) -> bool:
        """The paper's bounded noise (Section 4, before Proposition 1): the target's acceleration and the
        measurement noise are bounded, which bounds the estimation error and so b'. (Its Assumption 1,
        Lambda + 2 gamma L_hat >= delta I, is another condition: see :mod:`mjtrack.core.guarantees`.)"""
        return self.target.accel_noise != "gaussian" and self.sensing.noise == "truncated_gaussian"

    @property
    def n_uav(self) -> int:
        u = self.uavs
        if u.positions_m is not None:
            return len(u.positions_m)
        layout = u.grid if u.grid is not None else u.random
        assert layout is not None
        return layout.count

    @property
    def substeps(self) -> int:
        """Physics steps per sensor period, T / dt (validated integer)."""
        return round(self.timing.sensor_period_s / self.timing.physics_timestep_s)

    @property
    def n_ticks(self) -> int:
        return round(self.run.duration_s / self.timing.sensor_period_s)

    def uav_positions(self) -> np.ndarray:
        """Initial UAV positions q_i(0), shape (N, 2), metres."""
        u = self.uavs
        if u.positions_m is not None:
            return np.asarray(u.positions_m, dtype=float).reshape(-1, 2)
        if u.random is not None:
            return u.random.positions(self.run.seed)
        assert u.grid is not None  # (validated: positions_m, grid or random)
        return u.grid.positions()

    def uav_headings(self) -> np.ndarray:
        """Initial headings theta_i(0), shape (N,), radians."""
        h = self.uavs.initial_heading_rad
        n = self.n_uav
        return np.full(n, float(h)) if not isinstance(h, list) else np.asarray(h, dtype=float)

    def with_overrides(self, overrides: dict[str, Any] | list[str] | str) -> Scenario:
        """A new scenario with dotted keys replaced, e.g. ``{"run.seed": 3}``,
        ``["run.seed=3"]`` or ``"run.seed=3"``. Unknown keys are errors."""
        raw = apply_overrides(self._raw or self.model_dump(mode="json", exclude_none=True), overrides, self.source)
        return parse_scenario(raw, source=self.source)

    def without_sweep(self) -> Scenario:
        """The same scenario without its [sweep] recipe (what each run of a sweep gets)."""
        if self.sweep is None:
            return self
        raw = dict(self._raw or self.model_dump(mode="json", exclude_none=True))
        raw.pop("sweep", None)
        return parse_scenario(raw, source=self.source)

    def to_toml(self) -> str:
        """The scenario as TOML text, every default made explicit."""
        return toml_text(self.model_dump(mode="json", exclude_none=True))

    def sha256(self) -> str:
        """SHA-256 (hex) of :meth:`to_toml`: the same for the same settings, however the
        file was written (``mjtrack scenario FILE [--set ...] | sha256sum`` gives it)."""
        return hashlib.sha256(self.to_toml().encode()).hexdigest()


# ------------------------------------------------------------ settings that do nothing
class SettingWarning(UserWarning):
    """A scenario setting that has no effect, or cannot do what it asks; valid,
    but surely not what was meant (one line per key, once per message: once in
    a sweep)."""


def warn_idle(source: str, idle: list[tuple[Any, Any, str, str, str]]) -> None:
    """A :class:`SettingWarning` for each (values, section model, section name,
    key, the setting that makes it idle) whose value differs from its default
    (a default written out, as a run's scenario.toml writes every one, stays quiet)."""
    for values, section, name, key, setting in idle:
        if getattr(values, key) != section.model_fields[key].default:
            warnings.warn(f"{source}: {name}.{key}: has no effect with {setting}", SettingWarning, stacklevel=4)


def warn_of_idle_controls(s: Scenario) -> None:
    """The controller's, the safety layer's and the network's keys that the chosen methods do not use."""
    idle: list[tuple[Any, Any, str, str, str]] = []
    if s.control.method == "flocking":  # (no attraction: Olfati-Saber's flocking keeps no link)
        idle.append((s.control, ControlSection, "control", "attraction_gain_mps2", 'control.method = "flocking"'))
    if s.control.safety == "none":
        idle += [(s.control, ControlSection, "control", k, 'control.safety = "none"')
                 for k in ("safety_horizon_s", "safety_margin_m", "safety_gamma_per_s")]  # fmt: skip
    elif s.control.safety == "lookahead":
        idle.append((s.control, ControlSection, "control", "safety_gamma_per_s", 'control.safety = "lookahead"'))
    # Held estimates where only the ICF shares them: its consensus rounds use this tick's messages alone.
    methods = {s.estimation.method, *s.estimation.shadow}
    if s.comms_faulty and "estimate" in s.comms.channels and "icf" in methods and "kcf" not in methods:
        idle.append((s.comms, CommsSection, "comms", "stale_estimate", "the ICF, the only estimator sharing estimates"))
    warn_idle(s.source, idle)


# ---------------------------------------------------------------------- checks
def is_whole_ticks(duration_s: float, T: float) -> bool:
    """Whether a duration is a whole, positive number of periods T: to a
    millionth of a tick (plus the division's rounding at a billion ticks), not
    to a fraction of the duration (that let 100000.05 s run as 100000.0 s)."""
    d = duration_s / T
    return round(d) >= 1 and abs(d - round(d)) <= 1e-6 + 1e-12 * d


def _check(s: Scenario) -> None:
    src = s.source
    net, tim, ctl, est, uav = s.network, s.timing, s.control, s.estimation, s.uavs

    def fail(key: str, reason: str):
        raise ScenarioError(src, key, reason)

    r, ra, rc, R = (net.safety_distance_m, net.repulsion_distance_m, net.attraction_distance_m, net.comm_range_m)
    if not r < ra:
        fail(
            "network.repulsion_distance_m",
            f"must be larger than network.safety_distance_m (r < r_a), got r_a={ra} <= r={r}",
        )
    if not ra < rc:
        fail(
            "network.repulsion_distance_m",
            f"must be smaller than network.attraction_distance_m (r_a < r_c), got r_a={ra} >= r_c={rc}",
        )
    if not rc < R:
        fail(
            "network.attraction_distance_m",
            f"must be smaller than network.comm_range_m (r_c < R), got r_c={rc} >= R={R}",
        )
    if not r < R:
        fail("network.comm_range_m", f"must be larger than network.safety_distance_m (R > r), got R={R} <= r={r}")
    if ctl.safety != "none":
        m = ctl.safety_margin_m
        if not 2.0 * m < R - r:  # the barriers d > r + margin and d < R - margin must leave room between them
            fail("control.safety_margin_m", f"must be below (R - r) / 2 = {(R - r) / 2:g} m, got {m:g}")
    if ctl.safety == "lookahead":
        from ..core.safety import SAMPLE_STEP_S

        if not is_whole_ticks(ctl.safety_horizon_s, SAMPLE_STEP_S):
            fail(
                "control.safety_horizon_s",
                f"must be a multiple of the filter's {SAMPLE_STEP_S:g} s sample step, got {ctl.safety_horizon_s:g}",
            )

    T, dt = tim.sensor_period_s, tim.physics_timestep_s
    ratio = T / dt
    if dt > T or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
        fail(
            "timing.sensor_period_s",
            f"must be an integer multiple of timing.physics_timestep_s, got {T} / {dt} = {ratio:.6g}",
        )
    if not is_whole_ticks(s.run.duration_s, T):
        fail(
            "run.duration_s",
            f"must be a positive integer multiple of timing.sensor_period_s ({T}), got {s.run.duration_s}",
        )

    for key, (lo, hi) in (
        ("control.accel_limits_mps2", ctl.accel_limits_mps2),
        ("control.turn_rate_limits_rps", ctl.turn_rate_limits_rps),
        ("control.speed_limits_mps", ctl.speed_limits_mps),
    ):
        if not lo < hi:
            fail(key, f"must be [low, high] with low < high, got [{lo}, {hi}]")
    a_lo, a_hi = ctl.accel_limits_mps2
    w_lo, w_hi = ctl.turn_rate_limits_rps
    if not (a_lo <= 0 <= a_hi):
        fail("control.accel_limits_mps2", f"must contain 0, got [{a_lo}, {a_hi}]")
    if not (w_lo <= 0 <= w_hi):
        fail("control.turn_rate_limits_rps", f"must contain 0, got [{w_lo}, {w_hi}]")
    v_lo, v_hi = ctl.speed_limits_mps
    if v_lo <= 0:
        fail("control.speed_limits_mps", f"minimum speed must be > 0 (Eq. 12 divides by the speed), got {v_lo}")
    if not v_lo <= uav.initial_speed_mps <= v_hi:
        fail(
            "uavs.initial_speed_mps",
            f"must lie within control.speed_limits_mps [{v_lo}, {v_hi}], got {uav.initial_speed_mps}",
        )

    if sum(x is not None for x in (uav.positions_m, uav.grid, uav.random)) != 1:
        fail("uavs", "give exactly one of uavs.positions_m, uavs.grid and uavs.random")
    for name, lay in (("grid", uav.grid), ("random", uav.random)):
        if lay is not None and lay.centre_m is not None and lay.origin_m is not None:
            fail(f"uavs.{name}", "give origin_m or centre_m, not both")
    if uav.random is not None:
        rl = uav.random
        if (rl.side_m is None) == (rl.mean_spacing_m is None):
            fail("uavs.random", "give exactly one of side_m and mean_spacing_m")
        x0, y0 = rl.lower_left
        if max(abs(x0), abs(y0)) + rl.side > MAX_MAGNITUDE:
            fail("uavs.random", f"reaches beyond the {MAX_MAGNITUDE:g} m of a scenario")
        if rl.min_spacing_m <= s.network.safety_distance_m:
            fail("uavs.random.min_spacing_m", f"must exceed network.safety_distance_m ({s.network.safety_distance_m})")
        try:
            rl.positions(s.run.seed)
        except ValueError as e:
            fail("uavs.random", str(e))
    if uav.positions_m is not None and len(uav.positions_m) == 0:
        fail("uavs.positions_m", "needs at least one UAV")
    if uav.grid is not None:
        g = uav.grid
        corner = g.centre_m or g.origin_m or (0.0, 0.0)
        cols, rows = g.shape
        far = max(abs(corner[0]), abs(corner[1])) + g.spacing_m * max(min(cols, g.count), rows)
        if far > MAX_MAGNITUDE:
            fail("uavs.grid", f"reaches {far:.3g} m from the origin, beyond the {MAX_MAGNITUDE:g} m of a scenario")
    if s.sensing.sigma0_m < SIGMA0_MIN_M:
        fail(
            "sensing.sigma0_m",
            f"must be at least {SIGMA0_MIN_M:g} m, got {s.sensing.sigma0_m:g}: with (almost) no measurement noise "
            "the Kalman gain's denominator H P H^T + R_i becomes singular once P converges",
        )
    # The truncated samplers redraw until a draw falls inside the bound: a bound far inside the spread
    # would take millions of draws a tick (1e-7 sigma never finished one).
    if s.sensing.noise == "truncated_gaussian" and s.sensing.noise_bound_sigma < TRUNCATION_MIN_SIGMA:
        fail(
            "sensing.noise_bound_sigma",
            f"must be at least {TRUNCATION_MIN_SIGMA:g} (standard deviations) for truncated_gaussian noise, "
            f"got {s.sensing.noise_bound_sigma:g}",
        )
    tgt = s.target
    if tgt.accel_noise == "truncated_gaussian" and tgt.accel_bound_mps2 < TRUNCATION_MIN_SIGMA * tgt.accel_std_mps2:
        fail(
            "target.accel_bound_mps2",
            f"must be at least {TRUNCATION_MIN_SIGMA:g} x target.accel_std_mps2 = "
            f"{TRUNCATION_MIN_SIGMA * tgt.accel_std_mps2:g} for truncated_gaussian, got {tgt.accel_bound_mps2:g}",
        )
    q = s.uav_positions()
    if isinstance(uav.initial_heading_rad, list) and len(uav.initial_heading_rad) != len(q):
        fail("uavs.initial_heading_rad", f"has {len(uav.initial_heading_rad)} entries for {len(q)} UAVs")
    if len(q) > 1:
        i, j, d = closest_pair(np.asarray(q, dtype=float))
        if d <= r:
            fail(
                "uavs.positions_m"
                if uav.positions_m is not None
                else "uavs.grid.spacing_m"
                if uav.grid
                else "uavs.random",
                f"UAVs {i} and {j} start {d:.3g} m apart, not farther than network.safety_distance_m ({r})",
            )
    if len(set(est.shadow)) != len(est.shadow):
        fail("estimation.shadow", f"lists an estimator twice: {est.shadow}")
    if est.method in est.shadow:
        fail("estimation.shadow", f"includes estimation.method ({est.method!r}), which already runs")
    if est.initial_estimate == "fixed" and est.initial_estimate_value is None:
        fail("estimation.initial_estimate_value", 'is required when estimation.initial_estimate = "fixed"')
    cm, fl, n = s.comms, s.faults, len(q)
    if len(set(cm.channels)) != len(cm.channels):
        fail("comms.channels", f"lists a channel twice: {cm.channels}")
    if cm.fade_start_m is not None and cm.fade_start_m >= R:
        fail("comms.fade_start_m", f"must be below network.comm_range_m ({R}), got {cm.fade_start_m}")
    if cm.loss_model == "gilbert_elliott" and 0 < cm.packet_loss < 1:
        top = cm.mean_burst_ticks / (1 + cm.mean_burst_ticks)
        if cm.packet_loss > top:
            fail(
                "comms.packet_loss",
                f"with gilbert_elliott bursts of {cm.mean_burst_ticks:g} ticks the loss rate can be at most "
                f"L / (1 + L) = {top:.3g} (or exactly 1), got {cm.packet_loss}",
            )
    holds = [c for c in cm.channels if getattr(cm, f"stale_{c}") == "hold"]
    if holds and cm.max_age_ticks < cm.latency_ticks:  # (every message is latency_ticks old when it arrives)
        fail(
            "comms.max_age_ticks",
            f"must be at least comms.latency_ticks = {cm.latency_ticks} where stale messages are held "
            f"({', '.join(f'stale_{c}' for c in holds)} = hold): every message arrives that old, "
            f"got {cm.max_age_ticks}",
        )
    if cm.latency_ticks and "estimate" in cm.channels and "icf" in (est.method, *est.shadow):
        fail("comms.latency_ticks", "the ICF's consensus rounds happen within a tick: it cannot run with latency")
    for k, lf in enumerate(fl.link_failures):
        if lf.a == lf.b or max(lf.a, lf.b) >= n:
            fail(f"faults.link_failures.{k}", f"needs two different UAVs below {n}, got a={lf.a}, b={lf.b}")
    seen: set[int] = set()
    for k, uf in enumerate(fl.uav_failures):
        if uf.uav >= n:
            fail(f"faults.uav_failures.{k}.uav", f"the team has UAVs 0..{n - 1}, got {uf.uav}")
        if uf.uav in seen:
            fail(f"faults.uav_failures.{k}.uav", f"UAV {uf.uav} fails twice")
        seen.add(uf.uav)


def check_plant(s: Scenario, plant: str) -> None:
    """Raise :class:`ScenarioError` where ``s`` cannot run on ``plant``: the
    MuJoCo plant's servos need time constants of at least one physics step.
    The kinematic plant has neither servos nor physics steps, so a scenario
    it can run is not refused for them."""
    if plant != "mujoco":
        return
    dt = s.timing.physics_timestep_s
    for key in ("speed_servo_tau_s", "yaw_servo_tau_s", "target_servo_tau_s"):
        if getattr(s.mujoco, key) < dt:
            raise ScenarioError(
                s.source,
                f"mujoco.{key}",
                f"must be at least timing.physics_timestep_s ({dt}) for the servo to resolve on the MuJoCo plant, "
                f"got {getattr(s.mujoco, key)}",
            )


# ---------------------------------------------------------------------- loading
def _format_validation_error(err: ValidationError, source: str) -> ScenarioError:
    e = err.errors()[0]
    # (a union's branch appears in the location as its type, "constrained-float" or "list[...]": not a key;
    # a key of sweep.grid, "control.b", is one)
    e["loc"] = tuple(p for p in e["loc"] if isinstance(p, int) or not ("[" in p or p.startswith("constrained-")))
    key = ".".join(str(p) for p in e["loc"])
    msg = e["msg"]
    if e["type"] == "missing" and key == "uavs":
        msg = "missing: a scenario needs a team, [uavs] with positions_m, grid or random"
    elif e["type"] == "missing" and e["loc"] and isinstance(e["loc"][-1], int):  # a fixed-length list, too short
        key = ".".join(str(p) for p in e["loc"][:-1])  # (the list's key, not its 0-based item's)
        given = e.get("input")
        count = f"{len(given)}: {given!r}" if isinstance(given, list) else repr(given)
        return ScenarioError(
            source, key, f"too few values, got {count} (item {e['loc'][-1]}, counting from 0, is missing)"
        )
    elif e["type"] == "extra_forbidden":
        msg = "unknown key"
    elif e["type"] == "value_error":
        msg = msg.removeprefix("Value error, ")
    inp = e.get("input")
    if e["type"] not in ("extra_forbidden", "missing") and not isinstance(inp, dict):
        # (a TOML date or time as written, not Python's datetime.date(1979, 5, 27))
        timely = isinstance(inp, datetime.date | datetime.time)
        shown = f"{inp.isoformat()} (a TOML {type(inp).__name__})" if timely else repr(inp)
        msg = f"{msg}, got {shown}"
    return ScenarioError(source, key, msg)


def parse_scenario(raw: dict, source: str = "<memory>") -> Scenario:
    """Validate a scenario from a plain dict (parsed TOML)."""
    if not isinstance(raw, dict):
        raise ScenarioError(source, "", "a scenario must be a table")
    try:
        scenario = Scenario.model_validate(raw, context={"source": source})

    except ScenarioError:
        raise
    except ValidationError as err:
        # A ScenarioError raised inside a validator arrives wrapped; unwrap it.
        for e in err.errors():
            ctx = e.get("ctx") or {}
            if isinstance(ctx.get("error"), ScenarioError):
                raise ctx["error"] from None
        raise _format_validation_error(err, source) from None
    scenario._raw = raw
    return scenario


def load_scenario(path: str | Path, overrides: dict[str, Any] | list[str] | None = None) -> Scenario:
    """Load and validate a scenario file, with optional dotted overrides."""
    if isinstance(path, str) and not path.strip():  # (Path("") is ".": "is a directory" would be the answer)
        raise ScenarioError(repr(path), "", "an empty path: give a scenario file, e.g. scenarios/paper_example1.toml")
    path = as_path(path, "load_scenario")
    source = str(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(source, "", "no such file") from None
    except IsADirectoryError:
        raise ScenarioError(source, "", "is a directory, not a scenario file") from None
    except OSError as e:
        raise ScenarioError(source, "", f"cannot read: {e.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(
            source, "", f"not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); a scenario is a TOML file"
        ) from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(source, "", f"not valid TOML: {e}") from None
    if overrides:
        raw = apply_overrides(raw, overrides, source)
    scenario = parse_scenario(raw, source=source)
    if not overrides:
        scenario._text = text
    return scenario


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare string


def parse_override(text: str, source: str = "<overrides>") -> tuple[str, Any]:
    """One ``--set`` override, ``"a.b=value"``, as (dotted key, value); the
    value is parsed as TOML (anything unparsable is taken as a string)."""
    if "=" not in text:
        raise ScenarioError(source, text, "an override (--set) must look like KEY=VALUE")
    k, v = text.split("=", 1)
    return k.strip(), _parse_value(v.strip())


#: Keys of which a scenario gives one: an override of one drops the others, so that ``--set
#: uavs.grid='{count = 64, spacing_m = 150}'`` turns a scenario of listed positions into a grid (it was
#: refused as giving two layouts, and ``--set`` cannot remove a key). Overrides of two of a group are
#: kept and refused as the scenario file would be.
ALTERNATIVES: tuple[tuple[str, ...], ...] = (
    ("uavs.positions_m", "uavs.grid", "uavs.random"),
    ("uavs.grid.origin_m", "uavs.grid.centre_m"),
    ("uavs.random.origin_m", "uavs.random.centre_m"),
    ("uavs.random.side_m", "uavs.random.mean_spacing_m"),
)


def within(key: str, table: str) -> bool:
    """Whether dotted ``key`` is ``table`` or a key inside it (``uavs.grid.count`` is within ``uavs.grid``)."""
    return key == table or key.startswith(table + ".")


def _drop_alternatives(raw: dict, keys: list[str]) -> None:
    """Remove from ``raw`` the alternatives (:data:`ALTERNATIVES`) of the one that ``keys`` set."""
    for group in ALTERNATIVES:
        named = {alt for alt in group for key in keys if within(key, alt)}
        if len(named) != 1:
            continue
        for alt in group:
            if alt not in named:
                *path, last = alt.split(".")
                node: Any = raw
                for part in path:
                    node = node.get(part) if isinstance(node, dict) else None
                if isinstance(node, dict):
                    node.pop(last, None)


def apply_overrides(raw: dict, overrides: dict[str, Any] | list[str] | str, source: str = "<overrides>") -> dict:
    """Return a deep copy of ``raw`` with dotted keys set.

    ``overrides`` is a mapping ``{"a.b": value}`` or a list of ``"a.b=value"``
    strings whose values are parsed as TOML (``3``, ``0.5``, ``[1, 2]``,
    ``"text"``; anything unparsable is taken as a string). A key of which a
    scenario gives one of several (:data:`ALTERNATIVES`: the team's layout,
    a layout's origin or centre) replaces the others.
    """
    import copy

    out = copy.deepcopy(raw)
    items: list[tuple[str, Any]]
    if isinstance(overrides, str):  # (one "KEY=VALUE": not a list of its characters)
        overrides = [overrides]
    if isinstance(overrides, dict):
        items = list(overrides.items())
    elif isinstance(overrides, list | tuple) and all(isinstance(o, str) for o in overrides):
        items = [parse_override(o, source) for o in overrides]
    else:
        raise TypeError(
            'overrides: a dict {"a.b": value}, a list of "a.b=value" or one "a.b=value", '
            f"got {type(overrides).__name__}" + (" with other items" if isinstance(overrides, list | tuple) else "")
        )
    for key, _ in items:
        if not isinstance(key, str):
            raise ScenarioError(source, repr(key), "an override's key is a dotted string (e.g. control.b)")
    _drop_alternatives(out, [key for key, _ in items])
    for key, value in items:
        parts = key.split(".")
        if not all(parts):
            raise ScenarioError(source, key or "--set", f"{key!r} is not a dotted key (KEY=VALUE, e.g. control.b=1.0)")
        node = out
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ScenarioError(source, key, f"{p} is not a table")
            node = nxt
        node[parts[-1]] = value
    return out
