"""The run summary (``summary.json``), from the team metrics of every tick.

:func:`summarize` turns per-tick team series into the flat summary dict;
the live loop (:class:`SummaryMetrics`, a consumer) and the log reader
(``mjtrack.analysis.run_metrics``) both call it, so a summary recomputed
from a log equals the one the run wrote.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from ..core.guarantees import energy_bound, energy_series, feedback_error_max, speed_limited
from ..core.metrics import (
    ERROR_SETTLE_TIME_S,
    TeamSeries,
    claims,
    estimate_series,
    live_mean,
    mean_and_stderr,
    nees_band,
    nees_bands,
    nees_verdict,
    team_series,
)
from ..core.network import LinkSet
from .fields import FAULT_TEAM, TickBatch, fault_columns
from .records import RunEnd, RunHeader, StepRecord
from .scenario import Scenario

__all__ = ["summarize", "summarize_estimate", "SummaryMetrics", "TeamColumns"]


class TeamColumns(Protocol):
    """Per-tick team series, (K,) each (min_pair (K, 2)): a
    :class:`~mjtrack.core.metrics.TeamSeries` or a run's
    :class:`~mjtrack.sim.fields.TickBatch`."""

    @property
    def mean_error(self) -> np.ndarray: ...
    @property
    def min_pair_distance(self) -> np.ndarray: ...
    @property
    def min_pair(self) -> np.ndarray: ...
    @property
    def max_initial_link_distance(self) -> np.ndarray: ...
    @property
    def lambda2(self) -> np.ndarray: ...
    @property
    def centre_target_distance(self) -> np.ndarray: ...


def _late_mean(a: np.ndarray, late: np.ndarray | slice = slice(None)) -> float:
    """The mean of the ticks ``late`` (default all) that have a value (NaN: a tick with no live UAV)."""
    a = np.asarray(a, float)[late]
    return float(np.nanmean(a)) if a.size and np.isfinite(a).any() else float("nan")


def _late_max(a: np.ndarray, late: np.ndarray | slice = slice(None)) -> float:
    """The largest value of the ticks ``late`` (default all) that have one (NaN: none; inf, a diverged one's)."""
    a = np.asarray(a, float)[late]
    return float(np.nanmax(a)) if a.size and not np.isnan(a).all() else float("nan")


def percent(x: float) -> str:
    """A fraction as whole per cents ("61"), except that a fraction strictly
    between 0 and 1 is never shown as 0 or 100 ("99.8", "< 0.1"): a verdict
    must not read "100 % of the run" for 99.8 % of it."""
    p = 100.0 * x
    if 0.0 < x < 1.0 and f"{p:.0f}" in ("0", "100"):
        one = f"{p:.1f}"  # (judged on the text: 99.95 can round either way)
        return "< 0.1" if one == "0.0" else "> 99.9" if one == "100.0" else one
    return f"{p:.0f}"


def summarize_estimate(
    t: np.ndarray,
    n_uav: int,
    mean_error: np.ndarray,
    mean_state_error: np.ndarray | None,
    mean_nees: np.ndarray | None,
    prefix: str = "",
    alive: np.ndarray | None = None,
) -> dict[str, Any]:
    """The summary keys of one estimator's per-tick team means (K,): position
    and full-state error after 10 s, the final one, and the NEES after 10 s
    with the chi-square 95 % band for the team's size and a verdict. ``alive``
    (K,): the UAVs alive at each tick, whose NEES the team mean averages (None:
    all n_uav): each tick is judged against the band of its own team, and
    ``nees_band`` is that of the team at the end."""
    t = np.asarray(t, float)
    late = t >= ERROR_SETTLE_TIME_S
    err = np.asarray(mean_error, float)
    out: dict[str, Any] = {
        f"{prefix}mean_error_after_10s_m": _late_mean(err, late),
        f"{prefix}final_mean_error_m": float(err[-1]),
        f"{prefix}max_mean_error_after_10s_m": _late_max(err, late),
    }
    if mean_state_error is not None:
        st = np.asarray(mean_state_error, float)
        out |= {
            f"{prefix}mean_state_error_after_10s_m": _late_mean(st, late),
            f"{prefix}final_mean_state_error_m": float(st[-1]),
            f"{prefix}max_mean_state_error_after_10s_m": _late_max(st, late),
        }
    if mean_nees is not None:
        a = np.asarray(mean_nees, float)[late]
        live = np.full(t.size, n_uav) if alive is None else np.maximum(np.asarray(alive, int), 1)
        lo, hi = nees_bands(live[late])
        band = nees_band(int(live[-1])) if live.size else nees_band(n_uav)
        nees, se = mean_and_stderr(a)
        has = np.isfinite(a)  # (a tick with no UAV alive has no NEES: neither inside nor outside)
        inside = float(np.mean((a >= lo) & (a <= hi), where=has)) if has.any() else float("nan")
        out |= {
            f"{prefix}nees_mean": nees,
            f"{prefix}nees_stderr": se,
            f"{prefix}nees_band": list(band),
            f"{prefix}nees_inside_band_fraction": inside,
            f"{prefix}nees_verdict": nees_verdict(nees, se),
        }
    return out


def summarize_guarantees(
    scenario: Scenario,
    header: RunHeader,
    t: np.ndarray,
    energy: np.ndarray | None,
    feedback_error_max: np.ndarray | None,
    saturated_fraction: float,
    target_speed: np.ndarray | None,
    safety_active_fraction: float = 0.0,
    speed_limited_fraction: float | None = None,
) -> dict[str, Any]:
    """The ``guarantee_*`` keys: each condition of Proposition 3 with its
    numbers (see :mod:`mjtrack.core.guarantees`), whether the proposition
    applies, and one sentence saying why not."""
    p = scenario.potential_params()
    c = scenario.control
    n = header.n
    cstar = energy_bound(p)
    out: dict[str, Any] = {"guarantee_energy_bound": cstar}
    reasons = []
    if energy is not None and len(energy):
        e0 = float(energy[0])
        out |= {
            "guarantee_energy_initial": e0,
            "guarantee_energy_max": _late_max(energy),  # (NaN once every UAV has failed)
            "guarantee_energy_ok": bool(e0 < cstar),
        }
        if not e0 < cstar:  # (NaN: no UAV alive at t = 0, no energy to bound)
            h0 = f"{e0:.4g}" if math.isfinite(e0) else "n/a (no UAV alive)"
            reasons.append(f"the initial energy H(x0, v0) = {h0} is not below c* = {cstar:.4g}")
    complete = header.initial_i.size == n * (n - 1) // 2
    out["guarantee_initial_graph_complete"] = bool(complete)
    if not complete:
        reasons.append(f"the initial graph is not complete ({header.initial_i.size} of {n * (n - 1) // 2} links)")
    out["guarantee_bounded_noise"] = scenario.bounded_noise
    if not scenario.bounded_noise:
        unbounded = [
            w
            for w, bad in (
                ("the target's acceleration", scenario.target.accel_noise == "gaussian"),
                ("the measurement noise", scenario.sensing.noise == "gaussian"),
            )
            if bad
        ]
        reasons.append(
            " and ".join(unbounded)
            + (" are" if len(unbounded) > 1 else " is")
            + " Gaussian, not bounded (the bounded noise of Proposition 1, which bounds b')"
        )
    out["guarantee_b"] = c.b
    if feedback_error_max is not None and len(feedback_error_max):
        bp = _late_max(feedback_error_max)  # (NaN on ticks with no UAV alive)
        bp_late = _late_max(feedback_error_max, np.asarray(t) >= ERROR_SETTLE_TIME_S)
        out |= {"guarantee_b_prime": bp, "guarantee_b_prime_after_10s": bp_late}
        if not math.isnan(bp):  # (NaN: no UAV was ever alive to feed an error back; the condition is not judged)
            out["guarantee_b_ok"] = bool(c.b > 2 * bp)
            if not out["guarantee_b_ok"]:
                reasons.append(f"b = {c.b:g} m/s^2 is not above 2 b' = {2 * bp:.3g} m/s^2 (b' the largest ||C eta_i||)")
    out["guarantee_unsaturated"] = bool(saturated_fraction == 0)
    if saturated_fraction:
        reasons.append(
            f"the inputs are saturated in {percent(saturated_fraction)} % of UAV-ticks, where the "
            "analysis assumes the unconstrained double integrator of Eq. (13)"
        )
    if speed_limited_fraction is not None:
        out["guarantee_speed_limited_fraction"] = speed_limited_fraction
        if speed_limited_fraction:
            v_lo, v_hi = c.speed_limits_mps
            reasons.append(
                f"the speed limits [{v_lo:g}, {v_hi:g}] m/s cut the commanded acceleration short in "
                f"{percent(speed_limited_fraction)} % of UAV-ticks, which Eq. (13) does not have"
            )
    if target_speed is not None and len(target_speed):
        v_lo, v_hi = c.speed_limits_mps
        fast, slow = float(np.mean(target_speed > v_hi)), float(np.mean(target_speed < v_lo))
        out |= {
            "guarantee_target_speed_max_mps": float(target_speed.max()),
            "guarantee_target_faster_fraction": fast,
            "guarantee_target_slower_fraction": slow,
        }
        if fast:
            reasons.append(f"the target is faster than the UAVs' {v_hi:g} m/s in {percent(fast)} % of the run")
        if slow:
            reasons.append(
                f"the target is slower than the UAVs' minimum {v_lo:g} m/s in {percent(slow)} % of the "
                "run (a fixed-wing UAV cannot match it)"
            )
    # What the analysis does not model at all: another controller, rewritten or late commands, a lossy
    # network or failing UAVs, and an airframe or air the Eq. (10) plant does not have.
    method_ok = header.controller == "paper" and safety_active_fraction == 0 and not c.command_delay_ticks
    out["guarantee_paper_controller"] = bool(method_ok)
    out["guarantee_command_delay_ticks"] = int(c.command_delay_ticks)
    if header.controller != "paper":
        reasons.append(f"the team flies the {header.controller} controller, not the paper's Eq. (15)")
    if safety_active_fraction:
        reasons.append(f"the safety layer changed {percent(safety_active_fraction)} % of the commands")
    if c.command_delay_ticks:
        reasons.append(f"commands are applied {c.command_delay_ticks} ticks late")
    out["guarantee_perfect_network"] = not scenario.imperfect
    if scenario.imperfect:
        reasons.append("the network or the sensors are imperfect (the analysis has every message and measurement)")
    mj = scenario.mujoco
    physical = header.plant == "mujoco" and (scenario.wind.active or mj.airframe != "servo" or mj.mass_spread > 0)
    out["guarantee_ideal_airframe"] = not physical
    if physical:
        reasons.append(
            "wind, the bank-to-turn airframe or the airframes' mass spread move the UAVs off the kinematics of Eq. (10)"
        )
    out["guarantee_applies"] = not reasons
    out["guarantee_verdict"] = (
        "the paper's Proposition 3 applies to this run"
        if not reasons
        else "the paper's Proposition 3 does not apply to this run because " + "; ".join(reasons)
    )
    return out


#: The summary's keys of the closest approach to a failed UAV (None where not known).
_FAILED_KEYS = (
    "min_distance_to_failed_m",
    "min_distance_to_failed_time_s",
    "first_closer_than_r_to_failed_time_s",
    "ticks_closer_than_r_to_failed",
)


def summarize_faults(n: int, team: Any, t: np.ndarray | None = None, r: float = math.nan) -> dict[str, Any]:
    """The network's and the faults' summary keys from the per-tick team
    fields (``uavs_alive``, ``min_failed_distance``, ``detections``,
    ``delivery_ratio``, ``message_age``; a log older than them gives the
    paper's perfect values): t (K,) s the ticks' times and r the safety
    distance, m, for how close the live UAVs came to a failed one (None where
    no UAV failed, or in a log older than ``min_failed_distance``)."""
    unknown = dict.fromkeys(_FAILED_KEYS)
    alive = getattr(team, "uavs_alive", None)
    if alive is None or not len(alive):
        return {
            "message_delivery_ratio": 1.0,
            "mean_message_age_ticks": 0.0,
            "uavs_failed": 0,
            "detection_ratio": 1.0,
            **unknown,
        }
    ratio, age = np.asarray(team.delivery_ratio, float), np.asarray(team.message_age, float)
    # the packets delivered over those sent: each tick's ratio weighted by its 2 L_k packets (a plain mean of
    # the ratios gave the ticks after a UAV failure, with fewer links, as much weight as the others)
    sent = 2.0 * np.asarray(team.n_links, float)
    sending = np.isfinite(ratio) & (sent > 0)
    live = float(np.sum(alive))
    out: dict[str, Any] = {
        "message_delivery_ratio": float(np.sum(ratio[sending] * sent[sending]) / np.sum(sent[sending]))
        if sending.any()
        else float("nan"),
        # the mean over the ticks that used any message of each tick's mean age
        "mean_message_age_ticks": float(np.nanmean(age)) if np.isfinite(age).any() else float("nan"),
        "uavs_failed": int(n - alive[-1]),
        "detection_ratio": float(np.sum(team.detections) / live) if live else float("nan"),
    }
    out |= unknown
    near = getattr(team, "min_failed_distance", None)  # (a log written before it: not known)
    if near is not None and t is not None:
        # a failed UAV flies on outside G(q): the team's closest pair does not see it, this does
        near, t = np.asarray(near, float), np.asarray(t, float)
        seen = np.isfinite(near)
        k = int(np.nanargmin(near)) if seen.any() else -1
        out |= {
            "min_distance_to_failed_m": float(near[k]) if seen.any() else None,
            "min_distance_to_failed_time_s": float(t[k]) if seen.any() else None,
            "first_closer_than_r_to_failed_time_s": _first(t, seen & (near <= r)),
            "ticks_closer_than_r_to_failed": int(np.sum(near[seen] <= r)),
        }
    return out


def _extents(t: np.ndarray, within: Any, beyond: Any) -> dict[str, Any]:
    """How far each safety claim failed, where the closest pair and the longest
    link give only its worst case: the most pairs within r at one tick (and
    when) and at the end; the same of the initial links beyond R. None where
    the series are unknown (a log written before them)."""
    out: dict[str, Any] = {}
    for name, series in (("pairs_within_r", within), ("initial_links_beyond_R", beyond)):
        if series is None or not t.size:
            out |= {f"max_{name}": None, f"max_{name}_time_s": None, f"{name}_at_end": None}
            continue
        v = np.asarray(series, np.int64)
        k = int(np.argmax(v))
        out |= {f"max_{name}": int(v[k]), f"max_{name}_time_s": float(t[k]) if v[k] else None}
        out[f"{name}_at_end"] = int(v[-1])
    return out


def _first(t: np.ndarray, when: np.ndarray) -> float | None:
    """The time of the first tick where ``when`` (K,) holds; None if none (it never failed)."""
    k = np.flatnonzero(when)
    return float(t[k[0]]) if k.size else None


def summarize(
    header: RunHeader,
    end: RunEnd,
    t: np.ndarray,
    team: TeamColumns,
    saturated_count: int,
    shadows: dict[str, Any] | None = None,
    target_speed: np.ndarray | None = None,
    scenario: Scenario | None = None,
    safety_active_count: int = 0,
    speed_limited_count: int | None = None,
    safety_unresolved_count: int | None = 0,
) -> dict[str, Any]:
    """The ``summary.json`` dict of a run from its per-tick team series (and
    the shadow estimators' per-tick team means, by method: objects with
    ``mean_error``, ``mean_state_error`` and ``mean_nees``)."""
    t = np.asarray(t, float)
    err = np.asarray(team.mean_error, float)
    min_d = np.asarray(team.min_pair_distance, float)
    lam = np.asarray(team.lambda2, float)
    centre = np.asarray(team.centre_target_distance, float)
    late = t >= ERROR_SETTLE_TIME_S
    k_min = int(np.argmin(min_d))
    link = np.asarray(team.max_initial_link_distance, float)
    max_link = float(np.max(link))
    K, T, wall = t.size, header.T, end.wall_time_s
    alive = getattr(team, "uavs_alive", None)  # (K,) UAVs alive per tick (absent: a log without faults)
    live_ticks = max(float(np.sum(alive)) if alive is not None else float(header.n * K), 1.0)
    sc = scenario or header.scenario()  # (parsed from the header's text where not given: once)
    out: dict[str, Any] = {
        "scenario": header.scenario_name,
        "scenario_file": header.scenario_file,
        "scenario_sha256": sc.sha256(),  # (what ran, whatever its file says now)
        "n_uav": header.n,
        "seed": header.seed,
        "plant": header.plant,
        "n_ticks": K,
        "sensor_period_s": T,
        "sim_time_s": K * T,
        "wall_time_s": wall,
        "real_time_factor": K * T / wall if wall > 0 else float("inf"),
        "kernel_compile_s": end.compile_s,  # (of wall_time_s: numba compiling; NaN in a log from before it)
        "completed": end.completed,
        "estimator": header.estimator,
        "controller": header.controller,
        "safety": header.safety,
        **summarize_estimate(
            t, header.n, err, getattr(team, "mean_state_error", None), getattr(team, "mean_nees", None), "", alive
        ),
        "min_pair_distance_m": float(min_d[k_min]),
        # (no pair at all, one UAV alive or none: no closest pair, nor a time of it)
        "min_pair_distance_time_s": float(t[k_min]) if np.isfinite(min_d[k_min]) else float("nan"),
        "min_pair": [int(x) for x in np.asarray(team.min_pair)[k_min]] if np.isfinite(min_d[k_min]) else None,
        "max_initial_link_distance_m": max_link,
        "initial_links": int(header.initial_i.size),
        "initial_links_kept": bool(max_link <= header.R),
        "safety_distance_kept": bool(min_d[k_min] > header.r),
        # when each safety claim first failed, and for how long (the minimum's time alone hid that grid16's
        # pairs were closer than r from 5.6 s on, in 136 of 200 ticks)
        "first_closer_than_r_time_s": _first(t, min_d <= header.r),
        "ticks_closer_than_r": int(np.sum(min_d <= header.r)),
        "first_initial_link_beyond_R_time_s": _first(t, link > header.R),
        "ticks_initial_link_beyond_R": int(np.sum(link > header.R)),
        **_extents(t, getattr(team, "pairs_within_r", None), getattr(team, "initial_links_beyond_R", None)),
        "min_lambda2": float(np.nanmin(lam)) if np.isfinite(lam).any() else float("nan"),
        "lambda2_every_ticks": header.lambda2_every,
        # (over the ticks with a live UAV: NaN where the whole team has failed)
        "mean_centre_target_distance_m": _late_mean(centre),
        "mean_centre_target_distance_after_10s_m": _late_mean(centre, late),
        "max_centre_target_distance_m": _late_max(centre),
        "saturated_fraction": saturated_count / live_ticks,  # of the live UAV-ticks
        "safety_active_fraction": safety_active_count / live_ticks,  # UAV-ticks the safety layer changed
        # ... and those where it found no command keeping every barrier (it flew the least bad: no guarantee)
        "safety_unresolved_fraction": None if safety_unresolved_count is None else safety_unresolved_count / live_ticks,
        **summarize_faults(header.n, team, t, header.r),
    }
    for method, s in (shadows or {}).items():
        pre = f"shadow_{method}_"
        out |= summarize_estimate(t, header.n, s.mean_error, s.mean_state_error, s.mean_nees, pre, alive)
    out |= summarize_guarantees(
        sc,
        header,
        t,
        getattr(team, "energy", None),
        getattr(team, "feedback_error_max", None),
        out["saturated_fraction"],
        target_speed,
        out["safety_active_fraction"],
        None if speed_limited_count is None else speed_limited_count / live_ticks,
    )
    out["sigma0_m"] = sc.sensing.sigma0_m
    verdicts = claims(out, sc.sensing.sigma0_m, header.R)  # (the paper's four, as analyze judges them)
    out |= {f"claim_{k}": v for k, v in verdicts.items()}
    if end.plant_warnings is not None:
        out["mujoco_warnings"] = end.warning_count
    out.update({f"version_{k}": v for k, v in header.versions.items()})
    return out


class SummaryMetrics:
    """Streaming summary of a run (a consumer; the loop always runs one).

    Records are buffered in chunks of at most 256 ticks and ~16k UAV-ticks
    and their team metrics computed per chunk with
    :func:`~mjtrack.core.metrics.team_series`, so memory stays small at any
    team size: only the (K,) team series are kept, not the per-UAV errors
    (their ``error`` is (K, 0); a :class:`~mjtrack.sim.results.TickCollector`
    or the log has them). After ``finish``, :attr:`series` holds the per-tick
    team metrics and :attr:`result` the summary.
    """

    def start(self, header: RunHeader) -> None:
        self.header = header
        self.scenario = header.scenario()
        self._params = self.scenario.potential_params()
        self._initial = LinkSet(header.n, header.initial_i, header.initial_j)
        self._guard: list[np.ndarray] = []  # (K, 3) per chunk: energy, feedback_error_max, target speed
        self._chunk = max(1, min(256, 16384 // max(1, header.n)))  # (a chunk's cost is mostly per call at small N)
        self._buf: list[StepRecord] = []
        self._t: list[np.ndarray] = []
        self._parts: list[TeamSeries] = []
        self._shadows: dict[str, list[np.ndarray]] = {m: [] for m in header.shadows}  # (K, 3) per chunk
        self._faults: list[np.ndarray] = []  # (K, 5) per chunk: FAULT_TEAM
        self.saturated = self.safety_active = self.safety_unresolved = self.speed_limited = 0
        self._T, self._speed_limits = header.T, self.scenario.control.speed_limits_mps
        self.end: RunEnd | None = None

    def __call__(self, rec: StepRecord) -> None:
        self._buf.append(rec)
        self.saturated += int(np.count_nonzero(rec.command.saturated))
        if rec.command.filtered is not None:
            self.safety_active += int(np.count_nonzero(rec.command.filtered))
        if rec.command.unresolved is not None:
            self.safety_unresolved += int(np.count_nonzero(rec.command.unresolved))
        if len(self._buf) >= self._chunk:
            self._flush()

    def take(self, batch: TickBatch) -> None:
        """A batch of the loop's ticks (instead of their records: see
        :class:`~mjtrack.sim.batching.BatchFeed`), whose team metrics were
        computed once for every consumer; the same numbers as from the records."""
        self._flush()  # (any records before, in order)
        self.saturated += int(batch.saturated_count.sum())
        self.safety_active += int(batch.safety_active_count.sum())
        self.safety_unresolved += int(batch.safety_unresolved_count.sum())
        cols: list[Any] = [getattr(batch, f) if f in batch.fields else None for f in TeamSeries._fields]
        team = TeamSeries(*cols)
        self._keep(
            batch.t, team, {k: getattr(batch, k) for k in FAULT_TEAM}, batch.speed, batch.a_cmd, batch.energy,
            batch.feedback_error_max, batch.target, {m: batch.estimator(m) for m in self._shadows},
            batch.alive if "alive" in batch.fields else None,
        )  # fmt: skip

    def _flush(self) -> None:
        """The team metrics of the records buffered (computed here: no batch consumer in the run)."""
        b, self._buf = self._buf, []
        if not b:
            return
        alive = np.stack([r.faults.alive for r in b if r.faults is not None]) if b[0].faults else None
        q, target, x_hat = (np.stack(c) for c in zip(*((r.truth.q, r.truth.target, r.x_hat) for r in b)))
        graphs = [r.graph for r in b]
        team = team_series(
            q, target, x_hat, np.stack([r.M for r in b]), graphs, b[0].initial, [r.lambda2 for r in b], alive,
            (self.header.r, self.header.R),
        )  # fmt: skip
        prm = self._params
        shadows = {
            m: estimate_series(
                np.stack([r.shadows[m][0] for r in b if r.shadows]),
                np.stack([r.shadows[m][1] for r in b if r.shadows]),
                target,
            )
            for m in self._shadows
        }
        self._keep(
            np.array([r.t for r in b]), team, fault_columns(b, self.header.n, per_link=False, q=q),
            np.stack([r.truth.speed for r in b]), np.stack([r.command.a for r in b]),
            energy_series(q, np.stack([r.truth.p for r in b]), graphs, self._initial, prm, alive),
            feedback_error_max(x_hat, target, prm.c1, prm.c2, alive),  # b' over the live UAVs
            target, shadows, alive,
        )  # fmt: skip

    def _keep(
        self,
        t: np.ndarray,
        team: TeamSeries,
        faults: dict[str, np.ndarray],
        speed: np.ndarray,
        a_cmd: np.ndarray,
        energy: np.ndarray,
        fe_max: np.ndarray,
        target: np.ndarray,
        shadows: dict[str, Any],
        alive: np.ndarray | None,
    ) -> None:
        """Keep the (K,) series of K ticks (from records or a batch): t (K,) s; the
        team's series; the fault columns; speed, a_cmd (K, N); the energy and b'
        (K,); target (K, 4); each shadow's per-UAV error, state_error and nees
        (K, N); alive (K, N) or None."""
        none = np.empty((t.size, 0))  # O(ticks) kept, not O(ticks x N)
        self._t.append(t)
        self._parts.append(team._replace(error=none, state_error=none, nees=none))
        self._faults.append(np.stack([faults[k] for k in FAULT_TEAM], axis=1))
        self.speed_limited += int(np.count_nonzero(speed_limited(speed, a_cmd, self._T, self._speed_limits, alive)))
        self._guard.append(np.stack([energy, fe_max, np.hypot(target[:, 2], target[:, 3])], axis=1))
        for m, e in shadows.items():  # (the team means over the live UAVs)
            self._shadows[m].append(np.stack([live_mean(x, alive) for x in (e.error, e.state_error, e.nees)], axis=1))

    def finish(self, end: RunEnd) -> None:
        self._flush()
        self.end = end

    @property
    def t(self) -> np.ndarray:
        """(K,) times of the ticks seen, s."""
        self._flush()
        return np.concatenate(self._t) if self._t else np.empty(0)

    @property
    def series(self) -> TeamSeries:
        """:class:`~mjtrack.core.metrics.TeamSeries` of the ticks seen so far."""
        self._flush()
        return TeamSeries.concat(self._parts)

    @property
    def shadow_series(self) -> dict[str, Any]:
        """The shadow estimators' per-tick team means by method (mean_error,
        mean_state_error, mean_nees; (K,) each)."""
        from types import SimpleNamespace

        self._flush()
        out = {}
        for m, parts in self._shadows.items():
            a = np.concatenate(parts) if parts else np.empty((0, 3))
            out[m] = SimpleNamespace(mean_error=a[:, 0], mean_state_error=a[:, 1], mean_nees=a[:, 2])
        return out

    @property
    def result(self) -> dict[str, Any]:
        if self.end is None:
            raise RuntimeError("the run has not finished")
        from types import SimpleNamespace

        self._flush()
        g = np.concatenate(self._guard) if self._guard else np.empty((0, 3))
        fl = np.concatenate(self._faults) if self._faults else np.empty((0, len(FAULT_TEAM)))
        team = SimpleNamespace(
            **self.series._asdict(),
            energy=g[:, 0],
            feedback_error_max=g[:, 1],
            **{k: fl[:, c] for c, k in enumerate(FAULT_TEAM)},
        )
        return summarize(
            self.header,
            self.end,
            self.t,
            team,
            self.saturated,
            self.shadow_series,
            g[:, 2],
            self.scenario,
            self.safety_active,
            self.speed_limited,
            self.safety_unresolved,
        )
