"""Metrics of a logged (or in-memory) run: the summary, recomputed, and more."""

from __future__ import annotations

import os
import warnings
from types import SimpleNamespace
from typing import Any

import numpy as np

from ..core.guarantees import energy_series, feedback_error_max, speed_limited
from ..core.metrics import CLAIMS, ERROR_SETTLE_TIME_S, STATE_DIM
from ..core.network import LinkSet, proximity_graph
from ..files import json_safe
from ..sim.results import RunData
from ..sim.summary import summarize

__all__ = ["run_metrics", "convergence_time", "CONVERGENCE_THRESHOLD_SIGMA0"]

_TEAM_NEEDS = (
    "mean_error",
    "min_pair_distance",
    "min_pair",
    "max_initial_link_distance",
    "lambda2",
    "centre_target_distance",
)

#: Convergence threshold on the mean error, in units of sigma_0 (one raw
#: measurement's noise at stand-off distance): the filter has converged once
#: the team's mean error stays below it.
CONVERGENCE_THRESHOLD_SIGMA0 = 1.0


def convergence_time(t: np.ndarray, err: np.ndarray, threshold: float) -> float:
    """First time after which ``err`` stays below ``threshold`` (NaN if it never
    does), judged on the ticks where it is defined: a tick with no live UAV
    (NaN) neither breaks nor makes convergence."""
    err = np.asarray(err)
    above = np.flatnonzero(err >= threshold)
    after = np.flatnonzero(np.isfinite(err))  # the ticks that can make convergence
    if above.size:
        after = after[after > above[-1]]
    return float(t[after[0]]) if after.size else float("nan")


def _nees(e: np.ndarray, M: np.ndarray) -> np.ndarray:
    """e^T M^-1 e per tick and UAV (K, N); NaN where M is not finite or not
    positive definite (a diverged run's log), instead of failing."""
    ok = np.isfinite(M).all(axis=(2, 3)) & np.isfinite(e).all(axis=2)
    out = np.full(ok.shape, np.nan)
    if ok.any():
        Mo, eo = M[ok], e[ok]
        pd = np.linalg.eigvalsh(Mo)[:, 0] > 0
        out_ok = np.full(Mo.shape[0], np.nan)
        if pd.any():
            out_ok[pd] = np.einsum("ni,ni->n", eo[pd], np.linalg.solve(Mo[pd], eo[pd][..., None])[..., 0])
        out[ok] = out_ok
    return out


def run_metrics(run: RunData | str | os.PathLike[str]) -> dict[str, Any]:
    """Everything ``summary.json`` reports, recomputed from the run's data
    (a :class:`RunData`, or a log's path, read whole), plus the analysis
    metrics (convergence, RMS error, NEES, link counts, claims). JSON-safe:
    non-finite numbers are None.

    Needs the topic /team/metrics (the summary); /uavs/state and
    /target/state add the per-UAV error and the NEES, and /target/state the
    guarantee's target-speed conditions (``guarantee_target_*``, and their
    reasons in the verdict: without it they are left out, with a warning).
    """
    if isinstance(run, (str, os.PathLike)):
        from .runlog import load_run

        run = load_run(os.fspath(run))
    if not isinstance(run, RunData):
        raise TypeError(f"run_metrics needs a RunData (mjtrack.run, mjtrack.load_run) or a log's path, got {run!r}")
    h = run.header
    s = run.scenario
    team: Any = run.ticks
    if "mean_nees" not in run.fields and {"x_hat", "M", "target"} <= set(run.fields):
        # a log of mjtrack 0.1 has no state error or NEES: compute them (a diverged log's NEES is NaN)
        eta = run.x_hat - run.target[:, None, :]
        team = SimpleNamespace(
            **{n: getattr(run.ticks, n) for n in _TEAM_NEEDS},
            mean_state_error=np.sqrt(np.einsum("kni,kni->kn", eta, eta)).mean(axis=1),
            mean_nees=np.nanmean(_nees(eta, run.M), axis=1),
        )
    if "energy" not in run.fields and {"q", "p", "x_hat", "target"} <= set(run.fields):
        # a log of mjtrack 0.1: the guarantee monitor's series, from the logged states
        prm = s.potential_params()
        graphs = [proximity_graph(q, h.R) for q in run.q]
        extra = {
            "energy": energy_series(run.q, run.p, graphs, LinkSet(h.n, h.initial_i, h.initial_j), prm),
            "feedback_error_max": feedback_error_max(run.x_hat, run.target, prm.c1, prm.c2),
        }
        team = SimpleNamespace(
            **{n: getattr(team, n) for n in (*_TEAM_NEEDS, "mean_state_error", "mean_nees") if hasattr(team, n)},
            **extra,
        )
    shadows = {m: run.ticks.estimator(m) for m in run.ticks.methods}
    speed = np.hypot(run.target[:, 2], run.target[:, 3]) if "target" in run.fields else None
    if speed is None:
        warnings.warn(
            "the guarantee's target-speed conditions need topic /target/state, which was not read: "
            "guarantee_target_* and their part of the verdict are left out",
            stacklevel=2,
        )
    filtered = int(run.safety_active_count.sum()) if "safety_active_count" in run.fields else 0  # (0.2)
    # (a log written before it: not known, where a layer flew; without one, none)
    unresolved: int | None = int(run.safety_unresolved_count.sum()) if "safety_unresolved_count" in run.fields else None
    if unresolved is None and h.safety == "none":
        unresolved = 0
    limited = None
    if {"speed", "a_cmd"} <= set(run.fields):
        alive = run.alive if "alive" in run.fields else None
        limited = int(np.count_nonzero(speed_limited(run.speed, run.a_cmd, h.T, s.control.speed_limits_mps, alive)))
    else:
        warnings.warn(
            "the guarantee's speed-limit condition needs topic /uavs/state, which was not read: "
            "guarantee_speed_limited_fraction and its part of the verdict are left out",
            stacklevel=2,
        )
    out = summarize(
        h, run.end, run.t, team, int(run.saturated_count.sum()), shadows, speed, s, filtered, limited, unresolved
    )
    sigma0 = s.sensing.sigma0_m
    thr = CONVERGENCE_THRESHOLD_SIGMA0 * sigma0
    tc = convergence_time(run.t, run.mean_error, thr)
    after = run.t >= tc if tc == tc else np.zeros_like(run.t, bool)
    out |= {
        "convergence_threshold_m": thr,
        "convergence_time_s": tc,
        "rms_mean_error_after_convergence_m": float(np.sqrt(np.nanmean(run.mean_error[after] ** 2)))
        if np.isfinite(run.mean_error[after]).any()
        else float("nan"),  # (over the ticks with a live UAV, as the convergence is judged)
        "mean_lambda2": float(np.nanmean(run.lambda2)) if np.isfinite(run.lambda2).any() else float("nan"),
        "min_links": int(run.n_links.min()),
        "max_links": int(run.n_links.max()),
        "saturated_tick_fraction": float(np.mean(run.saturated_count > 0)),
    }
    if "error" in run.fields:
        late = run.t >= ERROR_SETTLE_TIME_S
        # each UAV's error while it is alive (a failed UAV's estimate goes stale: not the filter's error),
        # and not where it has none (a missed detection's tick is still its estimate's: only NaN drops)
        err = np.where(run.alive, run.error, np.nan) if "alive" in run.fields else run.error
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # (a UAV dead throughout: NaN, said as null)
            rms_uav = np.sqrt(np.nanmean(err[after] ** 2, axis=0)) if after.any() else np.full(h.n, np.nan)
        late_err = err[late]
        out |= {
            "nees_expected": float(STATE_DIM),
            "rms_error_after_convergence_per_uav_m": [float(x) for x in rms_uav],
            "max_uav_error_after_10s_m": float(np.nanmax(late_err)) if np.isfinite(late_err).any() else float("nan"),
        }
        if "nees" in run.fields:  # (also while alive only, as the team's mean_nees is)
            live_late = late[:, None] & run.alive if "alive" in run.fields else late[:, None]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # (a UAV dead from 10 s on: NaN, said as null)
                per_uav = (
                    np.nanmean(np.where(live_late, run.nees, np.nan), axis=0) if late.any() else np.full(h.n, np.nan)
                )
            out["nees_mean_per_uav"] = [float(x) for x in per_uav]
    # (summarize judged the claims, on keys that the lines above leave as they were)
    out["claims"] = {k: {"holds": out[f"claim_{k}"], "claim": CLAIMS[k]} for k in CLAIMS}
    return json_safe(out)
