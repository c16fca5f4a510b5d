"""Run metrics computed from step records as they stream past.

:class:`SummaryMetrics` keeps per-tick scalars only (O(ticks) memory, no
per-tick arrays) and produces the flat ``summary.json`` dict.
:class:`TrajectoryRecorder` keeps the arrays a notebook user wants.
"""

from __future__ import annotations

import functools
import platform
import subprocess
from pathlib import Path

import numpy as np

__all__ = ["SummaryMetrics", "TrajectoryRecorder", "versions", "summarize", "run_context", "claims", "CLAIMS",
           "ERROR_SETTLE_TIME_S"]

#: Time after which the mean estimation error is averaged (the paper's Figs. 4
#: and 8 show it settling within 10 s).
ERROR_SETTLE_TIME_S = 10.0


def versions() -> dict[str, str]:
    """Versions of mjtrack and the libraries that shape its numbers (a copy;
    looked up once per process: the git calls cost tens of milliseconds)."""
    return dict(_versions())


@functools.lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg, key in (("mjtrack", "mjtrack"), ("numpy", "numpy"), ("scipy", "scipy"),
                     ("mujoco-core", "mujoco")):
        try:
            out[key] = md.version(pkg)
        except md.PackageNotFoundError:
            out[key] = "unknown"
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=Path(__file__).parent, capture_output=True, text=True, timeout=5)
        if rev.returncode == 0:
            out["git_revision"] = rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return out


#: The paper's claims, as tests on one run's summary (and its scenario).
CLAIMS = {
    "links_kept": "every initial link stays within R",
    "no_pair_closer_than_r": "no two UAVs closer than the safety distance r",
    "bounded_error": "mean estimation error after 10 s stays below 3 sigma_0",
    "group_follows_target": "mean distance of the group centre from the target after 10 s below R",
}


def claims(summary: dict, sigma0_m: float, R: float) -> dict[str, bool]:
    """Pass/fail of each of :data:`CLAIMS` for one run's summary."""
    err = summary.get("max_mean_error_after_10s_m", float("nan"))
    return {
        "links_kept": bool(summary["initial_links_kept"]),
        "no_pair_closer_than_r": bool(summary["safety_distance_kept"]),
        "bounded_error": bool(err == err and err <= 3.0 * sigma0_m),
        "group_follows_target": bool(summary["mean_center_target_distance_after_10s_m"] <= R),
    }


def summarize(ctx: dict, t, mean_error, min_pair_distance, min_pair, max_initial_link_distance, lambda2,
              centre_target_distance, saturated_count: int) -> dict:
    """The ``summary.json`` dict from per-tick team series (all (K,); min_pair
    (K, 2); lambda2 NaN where not sampled) and the run context ``ctx``
    (scenario, scenario_file, n_uav, seed, plant, sensor_period_s,
    wall_time_s, R, r, initial_links, lambda2_every_ticks, versions and,
    optionally, mujoco_warnings). Used on a live run and on a log alike."""
    t = np.asarray(t, float)
    err = np.asarray(mean_error, float)
    min_d = np.asarray(min_pair_distance, float)
    lam = np.asarray(lambda2, float)
    centre = np.asarray(centre_target_distance, float)
    late = t >= ERROR_SETTLE_TIME_S
    k_min = int(np.argmin(min_d))
    max_link = float(np.max(max_initial_link_distance))
    K, T, wall = t.size, float(ctx["sensor_period_s"]), float(ctx["wall_time_s"])
    out = {
        "scenario": ctx["scenario"], "scenario_file": ctx["scenario_file"], "n_uav": int(ctx["n_uav"]),
        "seed": int(ctx["seed"]), "plant": ctx["plant"], "n_ticks": K, "sensor_period_s": T,
        "sim_time_s": K * T, "wall_time_s": wall,
        "real_time_factor": K * T / wall if wall > 0 else float("inf"),
        "mean_error_after_10s_m": float(err[late].mean()) if late.any() else float("nan"),
        "final_mean_error_m": float(err[-1]),
        "max_mean_error_after_10s_m": float(err[late].max()) if late.any() else float("nan"),
        "min_pair_distance_m": float(min_d[k_min]),
        "min_pair_distance_time_s": float(t[k_min]),
        "min_pair": [int(x) for x in np.asarray(min_pair)[k_min]],
        "max_initial_link_distance_m": max_link,
        "initial_links": int(ctx["initial_links"]),
        "initial_links_kept": bool(max_link <= ctx["R"]),
        "safety_distance_kept": bool(min_d[k_min] > ctx["r"]),
        "min_lambda2": float(np.nanmin(lam)),
        "lambda2_every_ticks": int(ctx["lambda2_every_ticks"]),
        "mean_center_target_distance_m": float(np.mean(centre)),
        "mean_center_target_distance_after_10s_m": float(np.mean(centre[late])) if late.any() else float("nan"),
        "max_center_target_distance_m": float(np.max(centre)),
        "saturated_fraction": saturated_count / (int(ctx["n_uav"]) * K),
    }
    if ctx.get("mujoco_warnings") is not None:
        out["mujoco_warnings"] = int(ctx["mujoco_warnings"])
    out.update({f"version_{k}": v for k, v in ctx["versions"].items()})
    return out


class SummaryMetrics:
    """Streaming summary of a run (the keys of ``summary.json``).

    Records are buffered in chunks and their team metrics computed with
    :func:`mjtrack.sim.team_series`, vectorised over the chunk's ticks; the
    chunk is at most 64 ticks and at most ~16k UAV-ticks, so memory stays
    small at any team size and only O(ticks) scalars are kept. lambda_2 is
    sampled as the simulation samples it. After ``finish``, :attr:`series`
    holds the per-tick team metrics.
    """

    def __init__(self):
        self.wall_time_s = float("nan")

    def start(self, sim) -> None:
        self.sim = sim
        self._chunk = max(1, min(64, 16384 // max(1, sim.scenario.n_uav)))
        self._buf: list = []
        self._parts: list = []
        self.sat = 0

    def __call__(self, rec) -> None:
        self._buf.append(rec)
        self.sat += int(np.count_nonzero(rec.command.saturated))
        if len(self._buf) >= self._chunk:
            self._flush()

    def _flush(self) -> None:
        from .sim import records_team_series

        b, self._buf = self._buf, []
        if b:
            self._parts.append((np.array([r.t for r in b]), records_team_series(b)))

    def finish(self) -> None:
        self._flush()

    @property
    def series(self):
        """(t (K,), :class:`~mjtrack.sim.TeamMetrics` of (K,)-arrays) of the ticks seen so far."""
        from .sim import TeamMetrics

        self._flush()
        if not self._parts:
            return np.empty(0), TeamMetrics(*(np.empty(0) for _ in TeamMetrics._fields))
        t = np.concatenate([p[0] for p in self._parts])
        return t, TeamMetrics(*(np.concatenate([p[1][f] for p in self._parts]) for f in range(len(TeamMetrics._fields))))

    @property
    def result(self) -> dict:
        t, m = self.series
        return summarize(run_context(self.sim, self.wall_time_s), t, m.mean_error, m.min_pair_distance, m.min_pair,
                         m.max_initial_link_distance, m.lambda2, m.centre_target_distance, self.sat)


def run_context(sim, wall_time_s: float) -> dict:
    """The context :func:`summarize` needs, from a simulation."""
    s = sim.scenario
    warn = getattr(sim.plant, "warnings", None)
    return {"scenario": s.run.name, "scenario_file": s.source, "n_uav": s.n_uav, "seed": sim.seed,
            "plant": sim.plant_name, "sensor_period_s": sim.T, "wall_time_s": wall_time_s,
            "R": s.network.comm_range_m, "r": s.network.safety_distance_m,
            "initial_links": sim.initial_graph.n_links, "lambda2_every_ticks": sim.lambda2_every,
            "mujoco_warnings": sum(warn().values()) if warn is not None else None, "versions": versions()}


class TrajectoryRecorder:
    """Keeps per-tick arrays in memory, stacked on a leading time axis.

    After the run: ``t`` (K,), ``target`` (K, 4), ``q`` (K, N, 2), ``p``
    (K, N, 2), ``speed`` (K, N), ``heading`` (K, N), ``z`` (K, N, 2), ``rho``
    (K, N), ``x_hat`` (K, N, 4), ``P_trace`` (K, N), ``a``/``w`` (K, N),
    ``u`` (K, N, 2), ``degree`` (K, N), ``n_links`` (K,); ``M`` (K, N, 4, 4)
    only with ``covariances=True``.
    """

    FIELDS = ("t", "target", "q", "p", "speed", "heading", "z", "rho", "x_hat", "P_trace", "a", "w",
              "u", "saturated", "degree", "n_links")

    def __init__(self, covariances: bool = False):
        self.covariances = covariances

    def start(self, sim) -> None:
        self._rows: dict[str, list] = {f: [] for f in self.FIELDS + (("M",) if self.covariances else ())}

    def __call__(self, rec) -> None:
        r = self._rows
        r["t"].append(rec.t)
        r["target"].append(rec.truth.target)
        r["q"].append(rec.truth.q)
        r["p"].append(rec.truth.p)
        r["speed"].append(rec.truth.speed)
        r["heading"].append(rec.truth.heading)
        r["z"].append(rec.z)
        r["rho"].append(rec.rho)
        r["x_hat"].append(rec.x_hat)
        r["P_trace"].append(np.trace(rec.M, axis1=1, axis2=2))
        r["a"].append(rec.command.a)
        r["w"].append(rec.command.w)
        r["u"].append(rec.command.u)
        r["saturated"].append(rec.command.saturated)
        r["degree"].append(rec.graph.degree)
        r["n_links"].append(rec.graph.n_links)
        if self.covariances:
            r["M"].append(rec.M)

    def finish(self) -> None:
        for k, v in self._rows.items():
            setattr(self, k, np.asarray(v))
        del self._rows
