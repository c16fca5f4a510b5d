"""Run metrics computed from step records as they stream past.

:class:`SummaryMetrics` keeps per-tick scalars only (O(ticks) memory, no
per-tick arrays) and produces the flat ``summary.json`` dict.
:class:`TrajectoryRecorder` keeps the arrays a notebook user wants.
"""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path

import numpy as np

__all__ = ["SummaryMetrics", "TrajectoryRecorder", "versions", "ERROR_SETTLE_TIME_S"]

#: Time after which the mean estimation error is averaged (the paper's Figs. 4
#: and 8 show it settling within 10 s).
ERROR_SETTLE_TIME_S = 10.0


def versions() -> dict[str, str]:
    """Versions of mjtrack and the libraries that shape its numbers."""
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


class SummaryMetrics:
    """Streaming summary of a run (the keys of ``summary.json``), aggregated
    from each record's :class:`~mjtrack.sim.TeamMetrics`; lambda_2 is sampled
    as the simulation samples it (``Simulation.lambda2_every``)."""

    def __init__(self):
        self.wall_time_s = float("nan")

    def start(self, sim) -> None:
        self.sim = sim
        self.n = sim.scenario.n_uav
        self.every = sim.lambda2_every
        self.e0 = sim.initial_graph.undirected()
        self.t, self.err, self.min_d, self.max_link, self.lam2, self.centre = [], [], [], [], [], []
        self.min_d_pair: list[tuple[int, int]] = []
        self.sat = 0

    def __call__(self, rec) -> None:
        m = rec.team
        self.t.append(rec.t)
        self.err.append(m.mean_error)
        self.min_d.append(m.min_pair_distance)
        self.min_d_pair.append(m.min_pair)
        self.max_link.append(m.max_initial_link_distance)
        if not np.isnan(m.lambda2):
            self.lam2.append(m.lambda2)
        self.centre.append(m.centre_target_distance)
        self.sat += int(rec.command.saturated.sum())

    def finish(self) -> None:
        pass

    @property
    def result(self) -> dict:
        s, sim = self.sim.scenario, self.sim
        t = np.asarray(self.t)
        err = np.asarray(self.err)
        late = t >= ERROR_SETTLE_TIME_S
        k_min = int(np.argmin(self.min_d))
        R = s.network.comm_range_m
        max_link = float(np.max(self.max_link))
        out = {
            "scenario": s.run.name,
            "scenario_file": s.source,
            "n_uav": self.n,
            "seed": sim.seed,
            "plant": sim.plant_name,
            "n_ticks": sim.n_ticks,
            "sensor_period_s": sim.T,
            "sim_time_s": sim.sim_time_s,
            "wall_time_s": self.wall_time_s,
            "real_time_factor": sim.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf"),
            "mean_error_after_10s_m": float(err[late].mean()) if late.any() else float("nan"),
            "final_mean_error_m": float(err[-1]),
            "max_mean_error_after_10s_m": float(err[late].max()) if late.any() else float("nan"),
            "min_pair_distance_m": float(self.min_d[k_min]),
            "min_pair_distance_time_s": float(t[k_min]),
            "min_pair": list(self.min_d_pair[k_min]),
            "max_initial_link_distance_m": max_link,
            "initial_links": int(self.e0[0].size),
            "initial_links_kept": bool(max_link <= R),
            "safety_distance_kept": bool(self.min_d[k_min] > s.network.safety_distance_m),
            "min_lambda2": float(np.min(self.lam2)),
            "lambda2_every_ticks": self.every,
            "mean_center_target_distance_m": float(np.mean(self.centre)),
            "max_center_target_distance_m": float(np.max(self.centre)),
            "saturated_fraction": self.sat / (self.n * len(t)),
        }
        warn = getattr(sim.plant, "warnings", None)
        if warn is not None:
            out["mujoco_warnings"] = sum(warn().values())
        out.update({f"version_{k}": v for k, v in versions().items()})
        return out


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
