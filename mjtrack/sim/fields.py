"""The vocabulary of a run: every per-tick quantity, declared once.

:data:`FIELDS` is the one table of what a tick holds: each field's name,
group (per UAV, per tick of the target or the team, or per link), shape,
unit, whether it is realised, commanded, estimated, measured or derived,
and the names of its columns in logs and tables. Everything else is
derived from it:

* :class:`TickBatch`, K ticks held column-wise: the loop's records batched
  for the recorders, a whole run's arrays (``mjtrack.run``), and what the
  log reader returns (``mjtrack.load_run``), with the same names everywhere;
* the protobuf schemas of the MCAP numeric topics (``mjtrack.record.schemas``);
* the log reader's decoders (``mjtrack.analysis.logs``), which also read
  logs written by mjtrack 0.1 through each column's ``aliases``;
* the tidy DataFrames of :meth:`TickBatch.frame`.

Shapes below are per UAV (``uav``: arrays (K, N, *shape)), per tick
(``target``, ``team``: (K, *shape)) or per link (``link``: all ticks' links
concatenated, tick k's in ``[link_offsets[k], link_offsets[k + 1])``).
``optional`` fields are present only in runs that have them (the fault
fields: a run without faults neither computes nor logs them).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from ..core.guarantees import PotentialParams, energy_series, feedback_error_max
from ..core.metrics import closest_to_failed, estimate_series, team_series
from ..core.network import LinkSet

if TYPE_CHECKING:
    import pandas as pd

    from .records import StepRecord

__all__ = [
    "Field",
    "FIELDS",
    "FIELD",
    "GROUPS",
    "TOPICS",
    "ESTIMATOR_FIELDS",
    "ESTIMATOR_TOPIC",
    "ESTIMATOR_MESSAGE",
    "TickBatch",
    "Tick",
    "EstimatorView",
    "fault_columns",
    "FAULT_TEAM",
]

Group = Literal["uav", "target", "team", "link", "estimator"]


@dataclass(frozen=True)
class Field:
    """One per-tick quantity.

    name: attribute name everywhere (records, batches, ``run()``, ``load_run()``).
    group: ``uav``, ``target``, ``team`` or ``link`` (see the module doc).
    shape: trailing shape per UAV, tick or link; () for a scalar.
    unit: SI unit ("" for counts and flags).
    kind: ``realised`` (the plant's truth), ``commanded`` (the controller's
        output), ``estimated`` (a filter's), ``measured`` (a sensor's) or
        ``derived`` (a metric computed from the others).
    doc: one line.
    columns: names of its columns in logs and tables: one per component, or
        one holding all components flattened row-major; default (name,).
    dtype: ``f8``, ``u4`` or ``bool``.
    aliases: the same columns' names in mjtrack 0.1 logs (read side only).
    optional: only in runs that have it (see the module doc).
    """

    name: str
    group: Group
    shape: tuple[int, ...]
    unit: str
    kind: Literal["realised", "commanded", "estimated", "measured", "derived"]
    doc: str
    columns: tuple[str, ...] = ()
    dtype: Literal["f8", "u4", "bool"] = "f8"
    aliases: tuple[str, ...] = ()
    optional: bool = False

    @property
    def cols(self) -> tuple[str, ...]:
        return self.columns or (self.name,)

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    @property
    def flattened(self) -> bool:
        """One column holds all components (e.g. the 16 entries of M_i)."""
        return len(self.cols) == 1 and self.size > 1

    @property
    def numpy_dtype(self) -> type:
        return {"f8": np.float64, "u4": np.int64, "bool": np.bool_}[self.dtype]


#: Every per-tick quantity of a run (order is the order of log fields and table columns).
FIELDS: tuple[Field, ...] = (
    # per UAV: /uavs/state
    Field("q", "uav", (2,), "m", "realised", "position q_i (world x, y)", ("x", "y")),
    Field("p", "uav", (2,), "m/s", "realised", "velocity p_i", ("vx", "vy")),
    Field("speed", "uav", (), "m/s", "realised", "speed p_v"),
    Field("heading", "uav", (), "rad", "realised", "heading theta (unwrapped)"),
    Field("a_cmd", "uav", (), "m/s^2", "commanded", "acceleration command a_i over [t, t+T), after the limits"),
    Field("w_cmd", "uav", (), "rad/s", "commanded", "turn-rate command w_i over [t, t+T), after the limits"),
    Field("a_real", "uav", (), "m/s^2", "realised", "realised acceleration over [t-T, t] (0 at t = 0)", aliases=("a",)),
    Field("w_real", "uav", (), "rad/s", "realised", "realised turn rate over [t-T, t] (0 at t = 0)", aliases=("w",)),
    Field(
        "u", "uav", (2,), "m/s^2", "commanded", "planar acceleration u_i of Eq. (15), before the limits", ("ux", "uy")
    ),
    Field(
        "x_hat",
        "uav",
        (4,),
        "m, m/s",
        "estimated",
        "posterior estimate of the target [x, y, vx, vy]",
        ("est_x", "est_y", "est_vx", "est_vy"),
    ),
    Field("M", "uav", (4, 4), "m^2, m^2/s, m^2/s^2", "estimated", "posterior covariance M_i, row-major", ("cov",)),
    Field("M_trace", "uav", (), "m^2 + m^2/s^2", "estimated", "trace of M_i", ("cov_trace",)),
    Field("z", "uav", (2,), "m", "measured", "measured target position z_i", ("z_x", "z_y")),
    Field("rho", "uav", (), "m^2", "measured", "measurement variance rho_i, R_i = rho_i I_2", aliases=("r",)),
    Field("error", "uav", (), "m", "derived", "position estimation error ||q_xi - q_hat_i||"),
    Field(
        "state_error",
        "uav",
        (),
        "m, m/s",
        "derived",
        "full-state error ||eta_i|| = ||x - x_hat_i|| (the paper's Figs. 4, 8)",
    ),
    Field(
        "nees", "uav", (), "", "derived", "normalised estimation error squared eta_i^T M_i^-1 eta_i (4 if consistent)"
    ),
    Field("degree", "uav", (), "", "derived", "neighbour count |N_i|", dtype="u4"),
    Field("saturated", "uav", (), "", "commanded", "an input limit clipped a_i or w_i", dtype="bool"),
    Field(
        "safety_active", "uav", (), "", "commanded", "the safety layer replaced a_i, w_i (control.safety)", dtype="bool"
    ),
    Field(
        "safety_unresolved",
        "uav",
        (),
        "",
        "commanded",
        "no command the safety layer tried keeps every barrier: it flew the least bad",
        dtype="bool",
    ),
    Field("alive", "uav", (), "", "realised", "not failed (faults.uav_failures)", dtype="bool", optional=True),
    Field(
        "detected",
        "uav",
        (),
        "",
        "measured",
        "measured the target this tick (z is NaN if not)",
        dtype="bool",
        optional=True,
    ),
    # per tick: /target/state
    Field("target", "target", (4,), "m, m/s", "realised", "target state [x, y, vx, vy]", ("x", "y", "vx", "vy")),
    Field("target_accel", "target", (2,), "m/s^2", "realised", "target acceleration w(k) over [t, t+T)", ("ax", "ay")),
    # per tick: /team/metrics
    Field("mean_error", "team", (), "m", "derived", "mean position error over UAVs"),
    Field("mean_state_error", "team", (), "m, m/s", "derived", "mean full-state error over UAVs"),
    Field("mean_nees", "team", (), "", "derived", "mean NEES over UAVs"),
    Field("min_pair_distance", "team", (), "m", "derived", "closest pair of UAVs"),
    Field("min_pair", "team", (2,), "", "derived", "the closest pair (i, j)", ("min_pair_i", "min_pair_j"), dtype="u4"),
    Field("max_initial_link_distance", "team", (), "m", "derived", "longest link of G_0, kept or not"),
    Field("pairs_within_r", "team", (), "", "derived", "pairs of UAVs at most r apart", dtype="u4"),
    Field("initial_links_beyond_R", "team", (), "", "derived", "links of G_0 longer than R", dtype="u4"),
    Field("lambda2", "team", (), "", "derived", "algebraic connectivity of G(q); NaN where not sampled"),
    Field("n_links", "team", (), "", "derived", "links of G(q)", dtype="u4"),
    Field("centre_target_distance", "team", (), "m", "derived", "distance of the team's centre from the target"),
    Field("saturated_count", "team", (), "", "derived", "UAVs with an active input limit", dtype="u4"),
    Field("safety_active_count", "team", (), "", "derived", "UAVs whose command the safety layer replaced", dtype="u4"),
    Field(
        "safety_unresolved_count",
        "team",
        (),
        "",
        "derived",
        "UAVs for which the safety layer found no command that keeps every barrier",
        dtype="u4",
    ),
    Field("uavs_alive", "team", (), "", "derived", "UAVs not failed", dtype="u4"),
    Field(
        "min_failed_distance",
        "team",
        (),
        "m",
        "derived",
        "closest approach of a live UAV to a failed one, which flies on outside G(q) (NaN: none failed)",
    ),
    Field("detections", "team", (), "", "derived", "UAVs that measured the target", dtype="u4"),
    Field("delivery_ratio", "team", (), "", "derived", "packets sent this tick that get through (NaN: none sent)"),
    Field(
        "message_age",
        "team",
        (),
        "ticks",
        "derived",
        "mean age of the neighbour messages used: the estimate channel if it is faulted and carries estimates, "
        "else the state channel (NaN: none)",
    ),
    Field(
        "energy",
        "team",
        (),
        "m^2/s^2",
        "derived",
        "H(x_0, x, v) of the relative motion, with its c1 weight (Proposition 3: below c* keeps the links)",
    ),
    Field(
        "feedback_error_max",
        "team",
        (),
        "m/s^2",
        "derived",
        "largest ||C eta_i|| over UAVs: b' of Proposition 3 needs b > 2 b'",
    ),
    # per link: /uavs/links
    Field("link_i", "link", (), "", "derived", "first UAV of each link of G(q) (i < j)", ("i",), dtype="u4"),
    Field("link_j", "link", (), "", "derived", "second UAV of each link", ("j",), dtype="u4"),
    Field("link_dist", "link", (), "m", "derived", "link length", ("distance",)),
    Field("link_initial", "link", (), "", "derived", "the link belongs to G_0", ("initial",), dtype="bool"),
    Field(
        "link_delivered",
        "link",
        (),
        "",
        "derived",
        "directions (0-2) whose packet sent this tick gets through",
        ("delivered",),
        dtype="u4",
        optional=True,
    ),
    Field(
        "link_age",
        "link",
        (),
        "ticks",
        "derived",
        "older of the two messages the link's ends use from each other, channel as message_age (NaN: one has none)",
        ("age",),
        optional=True,
    ),
)

#: What each shadow estimator (``estimation.shadow``) holds per UAV and tick: the
#: same quantities as the primary estimator's, on topic ``/estimators/METHOD``
#: (message ``mjtrack.EstimatorState``); batch columns are named ``METHOD/NAME``.
ESTIMATOR_FIELDS: tuple[Field, ...] = tuple(
    Field(f.name, "estimator", f.shape, f.unit, f.kind, f.doc, f.columns, f.dtype)
    for f in FIELDS
    if f.name in ("x_hat", "M", "M_trace", "error", "state_error", "nees")
)
#: The topic of a shadow estimator's messages.
ESTIMATOR_TOPIC = "/estimators/{method}"

#: name -> Field.
FIELD: dict[str, Field] = {f.name: f for f in FIELDS}
#: group -> its fields, in table order.
GROUPS: dict[str, tuple[Field, ...]] = {
    g: tuple(f for f in FIELDS if f.group == g) for g in ("uav", "target", "team", "link")
}
#: group -> MCAP topic and protobuf message name.
TOPICS: dict[str, tuple[str, str]] = {
    "uav": ("/uavs/state", "UavStates"),
    "target": ("/target/state", "TargetState"),
    "team": ("/team/metrics", "TeamMetrics"),
    "link": ("/uavs/links", "Links"),
}
#: The message of every shadow estimator's topic.
ESTIMATOR_MESSAGE = "EstimatorState"


#: The team's fault fields, which every run has (see :func:`fault_columns`).
FAULT_TEAM = ("uavs_alive", "min_failed_distance", "detections", "delivery_ratio", "message_age")


def fault_columns(
    recs: Sequence[StepRecord], n: int, per_link: bool = True, q: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """The fault fields of K records: the team's always (a perfect run: every
    UAV alive and measuring, every packet through at age 0), the per-UAV and
    per-link ones only in a run with faults (the per-link ones only with
    ``per_link``: the summary needs the team's alone). q: (K, N, 2) the
    records' positions where the caller has them stacked already."""
    links = np.array([r.graph.a.size for r in recs])
    no_links = np.where(links > 0, 0.0, np.nan)
    faults = [r.faults for r in recs]
    if faults[0] is None:
        return {
            "uavs_alive": np.full(len(recs), n),
            "min_failed_distance": np.full(len(recs), np.nan),
            "detections": np.full(len(recs), n),
            "delivery_ratio": no_links + 1.0,
            "message_age": no_links,
        }
    alive = np.stack([f.alive for f in faults if f is not None])
    detected = np.stack([f.detected for f in faults if f is not None])
    ex = [f.exchange for f in faults if f is not None]
    if ex[0] is None:  # a perfect network
        ratio, age = no_links + 1.0, no_links
        link_delivered = np.full(int(links.sum()) if per_link else 0, 2, np.int64)
        link_age = np.zeros(link_delivered.size)
    else:  # every tick's directed links at once, in one compiled pass (numba: loaded with the network's)
        from ..core.kernels import link_outcomes

        ratio, age, link_delivered, link_age = link_outcomes(
            np.concatenate([e.delivered for e in ex if e is not None]),
            np.concatenate([e.edge_age for e in ex if e is not None]),
            links,
            per_link,
        )
    cols = {
        "alive": alive,
        "detected": detected,
        "uavs_alive": alive.sum(axis=1),
        "min_failed_distance": closest_to_failed(np.stack([r.truth.q for r in recs]) if q is None else q, alive),
        "detections": detected.sum(axis=1),
        "delivery_ratio": ratio,
        "message_age": age,
    }
    if per_link:
        cols["link_delivered"], cols["link_age"] = link_delivered, link_age
    return cols


def _offsets(sizes: Sequence[int] | np.ndarray) -> np.ndarray:
    out = np.zeros(len(sizes) + 1, np.intp)
    np.cumsum(sizes, out=out[1:])
    return out


class TickBatch:
    """K consecutive ticks held column-wise (see the module doc for shapes).

    Attributes: ``k`` (K,) tick indices, ``t`` (K,) s, ``link_offsets``
    (K + 1,), and one array per field of :data:`FIELDS` that is present
    (``fields`` lists them: a log read with a topic subset, or a run kept
    without covariances, has fewer). Iterating or indexing gives
    :class:`Tick` views. A batch crosses a pipe as a few dozen arrays.
    """

    def __init__(
        self, k: np.ndarray, t: np.ndarray, columns: dict[str, np.ndarray], link_offsets: np.ndarray | None = None
    ):
        self.k, self.t = np.asarray(k), np.asarray(t, float)
        self.link_offsets = link_offsets if link_offsets is not None else np.zeros(self.t.size + 1, np.intp)
        self.fields = tuple(f.name for f in FIELDS if f.name in columns)
        #: the shadow estimators present (columns ``METHOD/NAME``), in the order given
        self.methods = tuple(dict.fromkeys(c.split("/", 1)[0] for c in columns if "/" in c))
        self.__dict__.update(columns)

    def __getattr__(self, name: str) -> Any:  # only called for what is not set
        f = FIELD.get(name)
        if f is not None:
            where = f"it comes from topic {TOPICS[f.group][0]}"
            if f.optional:  # (the topic was read: the field is not in a run without faults)
                where = f"it is in runs with faults only (on topic {TOPICS[f.group][0]})"
            if name == "M":  # (the one field a run in memory leaves out unless asked)
                where += " (a log), or from a run kept with covariances=True (mjtrack.run, TickCollector)"
            kept = ", ".join(self.fields)
            raise AttributeError(f"{name!r} is not in this run's data (read or kept: {kept}); {where}")
        raise AttributeError(name)

    def __len__(self) -> int:
        return int(self.t.size)

    def __getitem__(self, k: int) -> Tick:
        if not -len(self) <= k < len(self):
            raise IndexError(k)
        return Tick(self, k % len(self))

    def __iter__(self) -> Iterator[Tick]:
        return (Tick(self, k) for k in range(len(self)))

    def column(self, name: str) -> np.ndarray:
        return getattr(self, name) if "/" not in name else self.__dict__[name]

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """Every column: the fields, then the shadow estimators' ``METHOD/NAME``."""
        return {n: self.__dict__[n] for n in (*self.fields, *self._shadow_columns())}

    def _shadow_columns(self) -> list[str]:
        return [f"{m}/{f.name}" for m in self.methods for f in ESTIMATOR_FIELDS if f"{m}/{f.name}" in self.__dict__]

    def estimator(self, method: str) -> EstimatorView:
        """A shadow estimator's columns: ``batch.estimator("centralized").error`` (K, N)."""
        if method not in self.methods:
            raise KeyError(
                f"no shadow estimator {method!r} in these ticks (they have: {', '.join(self.methods) or 'none'}; "
                f"see estimation.shadow; a log read with load_run(..., topics=[...]) has it only if the topics "
                f"include {ESTIMATOR_TOPIC.format(method=method)})"
            )
        return EstimatorView(self, method)

    # -- construction ---------------------------------------------------------
    @classmethod
    def from_records(
        cls,
        recs: Sequence[StepRecord],
        initial: LinkSet,
        prev: tuple[np.ndarray, np.ndarray] | None,
        T: float,
        covariances: bool = True,
        params: PotentialParams | None = None,
    ) -> TickBatch:
        """Batch the loop's step records: the one mapping from records to fields.

        initial: the run's G_0; prev: (speed, heading) of the tick before the
        first (None at the run's start, where the realised a and w are 0);
        T: sensor period, s; covariances: keep M (K, N, 4, 4); params: the
        potentials' parameters, for ``energy`` and ``feedback_error_max``
        (left out without them).
        """
        st = [r.truth for r in recs]
        cmd = [r.command for r in recs]
        g = [r.graph for r in recs]
        speed, heading = np.stack([s.speed for s in st]), np.stack([s.heading for s in st])
        q, target, x_hat = (
            np.stack([s.q for s in st]),
            np.stack([s.target for s in st]),
            np.stack([r.x_hat for r in recs]),
        )
        M = np.stack([r.M for r in recs])
        if prev is None:
            prev = (speed[0], heading[0])
        sp0, hd0 = np.concatenate([prev[0][None], speed[:-1]]), np.concatenate([prev[1][None], heading[:-1]])
        i, j = np.concatenate([x.a for x in g]), np.concatenate([x.b for x in g])
        alive = np.stack([r.faults.alive for r in recs if r.faults is not None]) if recs[0].faults else None
        bands = None if params is None else (params.r, params.R)  # (the counts of the safety claims, with energy)
        team = team_series(q, target, x_hat, M, g, recs[0].initial, [r.lambda2 for r in recs], alive, bands)
        saturated = np.stack([c.saturated for c in cmd])
        no_filter = np.zeros(saturated.shape[1], bool)
        safety_active = np.stack([no_filter if c.filtered is None else c.filtered for c in cmd])
        unresolved = np.stack([no_filter if c.unresolved is None else c.unresolved for c in cmd])
        cols = {
            "q": q,
            "p": np.stack([s.p for s in st]),
            "speed": speed,
            "heading": heading,
            "a_cmd": np.stack([c.a for c in cmd]),
            "w_cmd": np.stack([c.w for c in cmd]),
            "a_real": (speed - sp0) / T,
            "w_real": (heading - hd0) / T,
            "u": np.stack([c.u for c in cmd]),
            "x_hat": x_hat,
            "M_trace": np.trace(M, axis1=2, axis2=3),
            "z": np.stack([r.z for r in recs]),
            "rho": np.stack([r.rho for r in recs]),
            "error": team.error,
            "state_error": team.state_error,
            "nees": team.nees,
            "degree": np.stack([x.degree for x in g]),
            "saturated": saturated,
            "safety_active": safety_active,
            "safety_unresolved": unresolved,
            "target": target,
            "target_accel": np.stack([r.target_accel for r in recs]),
            "mean_error": team.mean_error,
            "mean_state_error": team.mean_state_error,
            "mean_nees": team.mean_nees,
            "min_pair_distance": team.min_pair_distance,
            "min_pair": team.min_pair,
            "max_initial_link_distance": team.max_initial_link_distance,
            **(
                {}
                if team.pairs_within_r is None
                else {"pairs_within_r": team.pairs_within_r, "initial_links_beyond_R": team.initial_links_beyond_R}
            ),
            "lambda2": team.lambda2,
            "n_links": team.n_links,
            "centre_target_distance": team.centre_target_distance,
            "saturated_count": saturated.sum(axis=1),
            "safety_active_count": safety_active.sum(axis=1),
            "safety_unresolved_count": unresolved.sum(axis=1),
            **fault_columns(recs, saturated.shape[1], q=q),
            "link_i": i,
            "link_j": j,
            "link_dist": np.concatenate([x.dist for x in g]),
            "link_initial": initial.contains(i, j),
        }
        if covariances:
            cols["M"] = M
        if params is not None:  # (over the live UAVs, as the summary: see team_series)
            vel = np.stack([s.p for s in st])
            alive = np.stack([r.faults.alive for r in recs if r.faults is not None]) if recs[0].faults else None
            cols["energy"] = energy_series(q, vel, g, initial, params, alive)
            cols["feedback_error_max"] = feedback_error_max(x_hat, target, params.c1, params.c2, alive)
        for method in recs[0].shadows or {}:  # the shadow estimators, on the same measurements
            xs = np.stack([r.shadows[method][0] for r in recs if r.shadows])
            Ms = np.stack([r.shadows[method][1] for r in recs if r.shadows])
            est = estimate_series(xs, Ms, target)
            cols |= {
                f"{method}/x_hat": xs,
                f"{method}/M_trace": np.trace(Ms, axis1=2, axis2=3),
                f"{method}/error": est.error,
                f"{method}/state_error": est.state_error,
                f"{method}/nees": est.nees,
            }
            if covariances:
                cols[f"{method}/M"] = Ms
        return cls(np.array([r.k for r in recs]), np.array([r.t for r in recs]), cols, _offsets([x.a.size for x in g]))

    def without_covariances(self) -> TickBatch:
        """This batch without M and the shadow estimators' M (the same arrays otherwise)."""
        cols = {n: v for n, v in self.columns.items() if n != "M" and not n.endswith("/M")}
        return TickBatch(self.k, self.t, cols, self.link_offsets)

    @classmethod
    def concat(cls, batches: Sequence[TickBatch]) -> TickBatch:
        """Consecutive batches as one (the fields all of them have)."""
        if len(batches) == 1:
            return batches[0]
        if not batches:
            return cls(np.empty(0, np.intp), np.empty(0), {})
        names = [n for n in batches[0].columns if all(n in b.__dict__ for b in batches)]
        sizes = np.concatenate([np.diff(b.link_offsets) for b in batches])
        return cls(
            np.concatenate([b.k for b in batches]),
            np.concatenate([b.t for b in batches]),
            {n: np.concatenate([b.__dict__[n] for b in batches]) for n in names},
            _offsets(sizes),
        )

    def slice(self, lo: int, hi: int) -> TickBatch:
        """Ticks [lo, hi) as a batch (views)."""
        a, b = int(self.link_offsets[lo]), int(self.link_offsets[hi])
        cols = {n: v[a:b] if n in FIELD and FIELD[n].group == "link" else v[lo:hi] for n, v in self.columns.items()}
        return TickBatch(self.k[lo:hi], self.t[lo:hi], cols, self.link_offsets[lo : hi + 1] - a)

    # -- tables ---------------------------------------------------------------
    def frame(self, table: str) -> pd.DataFrame:
        """A tidy pandas DataFrame of one group: ``uavs`` (one row per tick and
        UAV: t, uav and every per-UAV column but the flattened covariance),
        ``target``, ``team`` (one row per tick) or ``links`` (one row per tick
        and link). Column names are the log's (:data:`FIELDS` ``columns``)."""
        import pandas as pd

        if table == "estimators":
            return self._estimator_frame()
        group = {"uavs": "uav", "target": "target", "team": "team", "links": "link"}.get(table)
        if group is None:
            raise ValueError(f"unknown table {table!r}: choose uavs, target, team, links or estimators")
        present = [f for f in GROUPS[group] if f.name in self.fields and not f.flattened]
        if not present:
            raise AttributeError(f"table {table!r} needs topic {TOPICS[group][0]}, which was not read")
        K = len(self)
        if group == "uav":
            n = getattr(self, present[0].name).shape[1]
            cols: dict[str, Any] = {"t": np.repeat(self.t, n), "uav": np.tile(np.arange(n), K)}
            rows = K * n
        elif group == "link":
            cols, rows = {"t": np.repeat(self.t, np.diff(self.link_offsets))}, int(self.link_offsets[-1])
        else:
            cols, rows = {"t": self.t}, K
        for f in present:
            a = getattr(self, f.name).reshape(rows, f.size)
            for c, name in enumerate(f.cols):
                cols[name] = a[:, c]
        return pd.DataFrame(cols)

    def _estimator_frame(self) -> pd.DataFrame:
        """One row per tick, UAV and shadow estimator: t, uav, method and the
        estimator's columns (the flattened covariance left out)."""
        import pandas as pd

        if not self.methods:
            raise AttributeError("table 'estimators' needs shadow estimators (estimation.shadow); this run has none")
        parts = []
        for m in self.methods:
            view = self.estimator(m)
            K, n = view.error.shape
            cols: dict[str, Any] = {"t": np.repeat(self.t, n), "uav": np.tile(np.arange(n), K), "method": m}
            for f in ESTIMATOR_FIELDS:
                if not f.flattened and hasattr(view, f.name):
                    a = getattr(view, f.name).reshape(K * n, f.size)
                    cols |= {name: a[:, c] for c, name in enumerate(f.cols)}
            parts.append(pd.DataFrame(cols))
        return pd.concat(parts, ignore_index=True)


class EstimatorView:
    """One shadow estimator's columns of a batch, by field name (``x_hat``,
    ``M``, ``M_trace``, ``error``, ``state_error``, ``nees``; (K, N, ...))."""

    def __init__(self, batch: TickBatch, method: str):
        self.method, self._batch = method, batch

    def __getattr__(self, name: str) -> Any:
        key = f"{self.method}/{name}"
        cols = self.__dict__["_batch"].__dict__
        if key not in cols:
            raise AttributeError(f"shadow estimator {self.method!r} has no {name!r}")
        return cols[key]

    def _live_mean(self, x: np.ndarray) -> np.ndarray:
        """(K,) the mean over the live UAVs (the batch's ``alive`` where the run had faults)."""
        from ..core.metrics import live_mean

        cols = self.__dict__["_batch"].__dict__
        return live_mean(np.asarray(x), cols.get("alive"))

    @property
    def mean_error(self) -> np.ndarray:
        return self._live_mean(self.error)

    @property
    def mean_state_error(self) -> np.ndarray:
        return self._live_mean(self.state_error)

    @property
    def mean_nees(self) -> np.ndarray:
        return self._live_mean(self.nees)


class Tick:
    """One tick of a :class:`TickBatch`, as a view: ``tick.q`` is
    ``batch.q[k]`` (N, 2), ``tick.link_i`` the tick's links, ``tick.t`` a float."""

    __slots__ = ("_batch", "_k")

    def __init__(self, batch: TickBatch, k: int):
        self._batch, self._k = batch, k

    @property
    def k(self) -> int:
        return int(self._batch.k[self._k])

    @property
    def t(self) -> float:
        return float(self._batch.t[self._k])

    def has(self, name: str) -> bool:
        """Whether the run has field ``name`` (an optional one, e.g. ``alive``, only with faults)."""
        return name in self._batch.fields

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):  # (unpickling and copying probe for dunders before the slots are set)
            raise AttributeError(name)
        f = FIELD.get(name)
        if f is None:
            raise AttributeError(name)
        b, k = self._batch, self._k
        col = getattr(b, name)
        if f.group == "link":
            return col[b.link_offsets[k] : b.link_offsets[k + 1]]
        return col[k]


def markdown_table() -> str:
    """The field table as the README prints it (a test keeps the two equal)."""
    lines = [
        "| field | topic | shape per tick | unit | kind | log / table columns | meaning |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in FIELDS:
        sh = ", ".join(str(x) for x in f.shape)
        shape = {"uav": f"(N, {sh})" if sh else "(N,)", "link": "(L,)"}.get(
            f.group, f"({sh},)" if len(f.shape) == 1 else f"({sh})"
        )
        doc = f.doc.replace("|", "\\|") + ("; runs with faults only" if f.optional else "")
        lines.append(
            f"| `{f.name}` | `{TOPICS[f.group][0]}` | {shape} | {f.unit} | {f.kind} | {', '.join(f.cols)} | {doc} |"
        )
    return "\n".join(lines)
