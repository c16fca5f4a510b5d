"""Post-analysis of logged runs: the MCAP log is the source of truth.

    run = mjtrack.load_run("out/r/run.mcap")           # arrays, from the log alone
    run.q.shape, run.x_hat.shape, run.M.shape          # (K, N, 2), (K, N, 4), (K, N, 4, 4)
    run.frame("uavs")                                  # tidy DataFrame: one row per tick and UAV
    m = run_metrics(run)                               # summary.json's keys, recomputed, plus more

``load_run(path, topics=[...])`` reads only the topics asked for (e.g.
``["/team/metrics"]`` for the team curves of a long, large run), so memory
and time follow what is read.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .logs import DECODERS, LogError, iter_messages, read_header
from .metrics import CLAIMS, ERROR_SETTLE_TIME_S, claims, summarize
from .record.tick import RunHeader

__all__ = ["RunLog", "load_run", "run_metrics", "convergence_time", "LogError", "CONVERGENCE_THRESHOLD_SIGMA0"]

#: Convergence threshold on the mean error, in units of sigma_0 (one raw
#: measurement's noise at stand-off distance): the filter has converged once
#: the team's mean error stays below it.
CONVERGENCE_THRESHOLD_SIGMA0 = 1.0

_UAV_FIELDS = ("q", "p", "speed", "heading", "z", "rho", "x_hat", "M", "a_cmd", "w_cmd", "a", "w", "u",
               "saturated", "degree", "error")
_TEAM_FIELDS = ("mean_error", "min_pair_distance", "min_pair", "max_initial_link_distance", "lambda2",
                "n_links", "centre_target_distance", "saturated_count")


@dataclass
class RunLog:
    """A run read from its log. Leading axis K = ticks, N = UAVs.

    header: what produced it (seed, plant, scenario text, versions, ...).
    end: the log's ``mjtrack.end`` record (completed, wall_time_s, ...); {} if cut short.
    t: (K,) s. Per topic read (else absent):
      /uavs/state: q, p (K, N, 2); speed, heading, rho, a_cmd, w_cmd, a, w,
        error (K, N); z, u (K, N, 2); x_hat (K, N, 4); M (K, N, 4, 4);
        saturated (K, N) bool; degree (K, N).
      /target/state: target (K, 4); target_accel (K, 2).
      /team/metrics: mean_error, min_pair_distance, max_initial_link_distance,
        lambda2 (NaN where not sampled), n_links, centre_target_distance,
        saturated_count (K,); min_pair (K, 2).
      /uavs/links: links, a list of K (i, j, distance, initial) array tuples.
    """

    path: Path
    header: RunHeader
    end: dict
    t: np.ndarray
    topics: tuple
    arrays: dict = field(default_factory=dict)
    links: list | None = None

    def __getattr__(self, name):
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(f"{name!r} is not in this RunLog (topics read: {', '.join(self.topics)})")

    @property
    def n(self) -> int:
        return self.header.n

    @property
    def scenario(self):
        import tomllib

        from .config import parse_scenario

        return parse_scenario(tomllib.loads(self.header.scenario_toml), source=str(self.path))

    def frame(self, table: str):
        """Tidy pandas DataFrame: ``uavs`` (t, uav, x, y, vx, vy, speed, heading,
        a_cmd, w_cmd, a, w, est_x, est_y, est_vx, est_vy, cov_trace, z_x, z_y, r,
        error, degree, saturated), ``target``, ``team`` or ``links`` (t, i, j,
        distance, initial)."""
        import pandas as pd

        K, t = self.t.size, self.t
        if table == "uavs":
            n = self.n
            cols = {"t": np.repeat(t, n), "uav": np.tile(np.arange(n), K)}
            flat = lambda a: a.reshape(K * n, *a.shape[2:])  # noqa: E731
            q, p, x = flat(self.q), flat(self.p), flat(self.x_hat)
            cols |= {"x": q[:, 0], "y": q[:, 1], "vx": p[:, 0], "vy": p[:, 1], "speed": flat(self.speed),
                     "heading": flat(self.heading), "a_cmd": flat(self.a_cmd), "w_cmd": flat(self.w_cmd),
                     "a": flat(self.a), "w": flat(self.w), "est_x": x[:, 0], "est_y": x[:, 1],
                     "est_vx": x[:, 2], "est_vy": x[:, 3],
                     "cov_trace": np.trace(flat(self.M), axis1=1, axis2=2), "z_x": flat(self.z)[:, 0],
                     "z_y": flat(self.z)[:, 1], "r": flat(self.rho), "error": flat(self.error),
                     "degree": flat(self.degree), "saturated": flat(self.saturated)}
            return pd.DataFrame(cols)
        if table == "target":
            tg, wa = self.target, self.target_accel
            return pd.DataFrame({"t": t, "x": tg[:, 0], "y": tg[:, 1], "vx": tg[:, 2], "vy": tg[:, 3],
                                 "ax": wa[:, 0], "ay": wa[:, 1]})
        if table == "team":
            cols = {"t": t} | {f: getattr(self, f) for f in _TEAM_FIELDS if f != "min_pair"}
            cols |= {"min_pair_i": self.min_pair[:, 0], "min_pair_j": self.min_pair[:, 1]}
            return pd.DataFrame(cols)
        if table == "links":
            if self.links is None:
                raise AttributeError("links were not read (topic /uavs/links)")
            sizes = [lk[0].size for lk in self.links]
            return pd.DataFrame({"t": np.repeat(t, sizes), **{
                k: np.concatenate([lk[c] for lk in self.links]) if self.links else np.empty(0)
                for c, k in enumerate(("i", "j", "distance", "initial"))}})
        raise ValueError(f"unknown table {table!r}: choose uavs, target, team or links")


def load_run(path, topics=None) -> RunLog:
    """Read a ``run.mcap`` into a :class:`RunLog` (default: every numeric topic).

    A log cut short (no index) is read up to its last complete chunk, with a
    warning; ticks missing a topic at the end are dropped so that every array
    has the same K.
    """
    path = Path(path)
    header = read_header(path)
    topics = tuple(topics or DECODERS)
    bad = [t for t in topics if t not in DECODERS]
    if bad:
        raise LogError(f"{path}: unknown topic(s) {', '.join(bad)}; choose from {', '.join(DECODERS)}")
    per: dict[str, tuple[list, list]] = {tp: ([], []) for tp in topics}
    for topic, t, dec in iter_messages(path, topics):
        ts, vals = per[topic]
        ts.append(t)
        vals.append(DECODERS[topic](dec))
    K = min(len(v[0]) for v in per.values())
    if K == 0:
        raise LogError(f"{path}: no complete tick in the log")
    if any(len(v[0]) != K for v in per.values()):
        warnings.warn(f"{path}: topics end at different ticks (cut short?): keeping the first {K}", stacklevel=2)
    t = np.asarray(per[topics[0]][0][:K])
    arrays: dict = {}
    links = None
    for topic, (_, vals) in per.items():
        vals = vals[:K]
        if topic == "/uavs/links":
            links = [(v["link_i"], v["link_j"], v["link_dist"], v["link_initial"]) for v in vals]
            continue
        for name in vals[0]:
            arrays[name] = np.stack([np.asarray(v[name]) for v in vals])
    end = json.loads(header.metadata.get("end", "{}"))
    return RunLog(path, header, end, t, topics, arrays, links)


def convergence_time(t: np.ndarray, err: np.ndarray, threshold: float) -> float:
    """First time after which ``err`` stays below ``threshold`` (NaN if it never does)."""
    above = np.flatnonzero(np.asarray(err) >= threshold)
    if above.size == 0:
        return float(t[0])
    k = above[-1] + 1
    return float(t[k]) if k < t.size else float("nan")


def run_metrics(run: RunLog) -> dict:
    """Everything ``summary.json`` reports, recomputed from the log, plus the
    analysis metrics (convergence, RMS error, NEES, link counts, claims).

    Needs the topics /team/metrics (the summary), /uavs/state and /target/state
    (per-UAV error, NEES); what is missing is left out.
    """
    h, md = run.header, run.header.metadata
    s = run.scenario
    ctx = {"scenario": md["scenario"], "scenario_file": md["scenario_file"], "n_uav": h.n, "seed": md["seed"],
           "plant": md["plant"], "sensor_period_s": h.T,
           "wall_time_s": float(run.end.get("wall_time_s", "nan")), "R": h.R, "r": h.r,
           "initial_links": h.initial_i.size, "lambda2_every_ticks": md["lambda2_every_ticks"],
           "mujoco_warnings": json.loads(run.end.get("mujoco_warnings", "null")),
           "versions": json.loads(md["versions"])}
    out = summarize(ctx, run.t, run.mean_error, run.min_pair_distance, run.min_pair, run.max_initial_link_distance,
                    run.lambda2, run.centre_target_distance, int(run.saturated_count.sum()))
    out["completed"] = run.end.get("completed") == "true"
    sigma0 = s.sensing.sigma0_m
    thr = CONVERGENCE_THRESHOLD_SIGMA0 * sigma0
    tc = convergence_time(run.t, run.mean_error, thr)
    after = run.t >= tc if tc == tc else np.zeros_like(run.t, bool)
    out |= {
        "convergence_threshold_m": thr,
        "convergence_time_s": tc,
        "rms_mean_error_after_convergence_m": float(np.sqrt(np.mean(run.mean_error[after] ** 2)))
        if after.any() else float("nan"),
        "mean_lambda2": float(np.nanmean(run.lambda2)),
        "min_links": int(run.n_links.min()), "max_links": int(run.n_links.max()),
        "saturated_tick_fraction": float(np.mean(run.saturated_count > 0)),
    }
    if "x_hat" in run.arrays and "target" in run.arrays:
        e = run.x_hat - run.target[:, None, :]                       # (K, N, 4)
        nees = np.einsum("kni,kni->kn", e, np.linalg.solve(run.M, e[..., None])[..., 0])
        late = run.t >= ERROR_SETTLE_TIME_S
        rms_uav = np.sqrt(np.mean(run.error[after] ** 2, axis=0)) if after.any() else np.full(h.n, np.nan)
        out |= {
            "nees_mean": float(nees[late].mean()) if late.any() else float("nan"),
            "nees_expected": 4.0,
            "rms_error_after_convergence_per_uav_m": [float(x) for x in rms_uav],
            "max_uav_error_after_10s_m": float(run.error[late].max()) if late.any() else float("nan"),
        }
    ok = claims(out, sigma0, h.R)
    out |= {f"claim_{k}": v for k, v in ok.items()}
    out["claims"] = {k: {"holds": ok[k], "claim": CLAIMS[k]} for k in CLAIMS}
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}
