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
from scipy.spatial import cKDTree

from .network import algebraic_connectivity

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
    """Streaming summary of a run (the keys of ``summary.json``).

    lambda_2 is computed every tick up to 64 UAVs and every
    ``lambda2_every`` ticks (default 20, i.e. every 2 s at T = 0.1 s)
    beyond: an eigen-solve is the one per-tick cost that grows faster than N
    (about 15 ms at N = 1024), so large teams sample it.
    """

    def __init__(self, lambda2_every: int | None = None):
        self.lambda2_every = lambda2_every
        self.wall_time_s = float("nan")

    def start(self, sim) -> None:
        self.sim = sim
        n = sim.scenario.n_uav
        self.every = self.lambda2_every or (1 if n <= 64 else 20)
        g0 = sim.initial_graph
        self.e0 = g0.undirected()
        self.t, self.err, self.min_d, self.max_link, self.lam2, self.centre = [], [], [], [], [], []
        self.min_d_pair: list[tuple[int, int]] = []
        self.sat = 0
        self.n = n

    def __call__(self, rec) -> None:
        q, xt = rec.truth.q, rec.truth.target
        self.t.append(rec.t)
        self.err.append(float(np.mean(np.linalg.norm(rec.x_hat[:, :2] - xt[:2], axis=1))))
        g = rec.graph
        if g.dist.size:
            e = int(np.argmin(g.dist))
            self.min_d.append(float(g.dist[e]))
            self.min_d_pair.append((int(g.i[e]), int(g.j[e])))
        elif self.n > 1:
            dist, idx = cKDTree(q).query(q, k=2)
            i = int(np.argmin(dist[:, 1]))
            self.min_d.append(float(dist[i, 1]))
            self.min_d_pair.append((i, int(idx[i, 1])))
        else:
            self.min_d.append(float("inf"))
            self.min_d_pair.append((0, 0))
        a, b = self.e0
        self.max_link.append(float(np.max(np.linalg.norm(q[a] - q[b], axis=1))) if a.size else 0.0)
        if rec.k % self.every == 0:
            self.lam2.append(algebraic_connectivity(g))
        self.centre.append(float(np.linalg.norm(q.mean(axis=0) - xt[:2])))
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
