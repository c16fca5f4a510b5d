"""Fidelity experiments: how far the MuJoCo plant departs from ideal Eq. (10).

Open loop: the closed loop is run once on the kinematic plant to get a
realistic command sequence (a_i(k), w_i(k)) and target accelerations w(k);
both plants are then driven by exactly that sequence and their states are
compared tick by tick. Closed loop: the whole method is run on both plants
with the same seed and the summaries are compared.

A fidelity study (``mjtrack fidelity SCENARIO --grid KEY=V1,V2 --seeds S``)
does both for every grid point and seed. It is a sweep of kind
``fidelity`` (:class:`mjtrack.experiments.sweep.Sweep`): the same grid
parsing, seeds (:func:`~mjtrack.experiments.sweep.run_seed`), engines,
resume and progress; a worker runs :func:`study_metrics` and
:func:`write_study` writes ``study.csv``, ``study.json`` and ``study.png``.
"""

from __future__ import annotations

import csv
import functools
import io
import math
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..files import atomic_write, to_json
from ..sim.loop import Simulation, spawn_streams
from ..sim.plants import make_plant
from ..sim.plants.kinematic import IdealPlantWarning
from ..sim.records import RunEnd, RunHeader, StepRecord
from ..style import save_figure

if TYPE_CHECKING:
    from .sweep import Sweep

__all__ = [
    "FIDELITY_GOAL",
    "FIDELITY_RUNS",
    "STUDY_METRICS",
    "open_loop",
    "fidelity_report",
    "plot_fidelity",
    "study_metrics",
    "study_rows",
    "study_aggregates",
    "write_study",
    "plot_study",
    "format_study",
]

#: Goals on paper Example 1 with default parameters (issue #3).
FIDELITY_GOAL = {"speed_rms_error_mps": 0.5, "heading_rms_error_rad": 0.02, "limit_overshoot": 0.02}


class _CommandLog:
    """A consumer keeping the commands (a, w) and target accelerations w(k) of a run."""

    def start(self, header: RunHeader) -> None:
        self._a: list[np.ndarray] = []
        self._w: list[np.ndarray] = []
        self._wt: list[np.ndarray] = []

    def __call__(self, rec: StepRecord) -> None:
        self._a.append(rec.command.a)
        self._w.append(rec.command.w)
        self._wt.append(rec.target_accel)

    def finish(self, end: RunEnd) -> None:
        self.a, self.w, self.wt = np.asarray(self._a), np.asarray(self._w), np.asarray(self._wt)


def _replay(plant, a, w, wt, streams) -> dict[str, np.ndarray]:
    st = plant.reset(streams)  # (the run's: its wind field and airframe spread, as in the closed loop)
    q, speed, heading, target = [st.q], [st.speed], [st.heading], [st.target]
    for k in range(a.shape[0]):
        st = plant.step(a[k], w[k], wt[k])
        q.append(st.q)
        speed.append(st.speed)
        heading.append(st.heading)
        target.append(st.target)
    return {
        "q": np.asarray(q),
        "speed": np.asarray(speed),
        "heading": np.asarray(heading),
        "target": np.asarray(target),
    }


#: The runs of a fidelity study, in order (what ``progress`` is told after each).
FIDELITY_RUNS = (
    "closed loop, kinematic (the commands)",
    "open loop, kinematic",
    "open loop, mujoco",
    "closed loop, kinematic",
    "closed loop, mujoco",
)


def _done(progress: Callable[[str], None] | None, k: int) -> None:
    if progress is not None:
        progress(FIDELITY_RUNS[k])


def _as_reference(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Run ``fn`` with the kinematic plant as the ideal reference: its warning that it
    ignores wind and the airframe is the point of the comparison, not news."""

    @functools.wraps(fn)
    def wrapped(*args: Any, **kw: Any) -> Any:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IdealPlantWarning)
            return fn(*args, **kw)

    return wrapped


@_as_reference
def open_loop(scenario, seed: int | None = None, progress: Callable[[str], None] | None = None) -> dict:
    """Drive both plants with one command sequence; returns arrays and metrics.

    Arrays (K+1 ticks including t = 0): ``t``, and per plant ``q`` (K+1, N, 2),
    ``speed``, ``heading`` (K+1, N), ``target`` (K+1, 4). Metrics: RMS over
    ticks and UAVs of the state's speed and heading errors, and of the ground
    speed and track errors from the positions ((q(k+1) - q(k)) / T: under
    wind the MuJoCo state's speed and heading are air-relative, these are
    not); the largest position divergence over the UAVs at 10 s, 60 s (NaN
    for a shorter run) and the end; realised limits. ``progress(name)``
    is called after each of the first three :data:`FIDELITY_RUNS`.
    """
    log = _CommandLog()
    sim = Simulation(scenario, "kinematic", seed=seed)
    sim.run([log])
    _done(progress, 0)
    scenario = sim.scenario  # (with the seed: a random layout follows it)
    T = scenario.timing.sensor_period_s
    a_cmd, w_cmd = log.a, log.w
    d = min(scenario.control.command_delay_ticks, a_cmd.shape[0])
    if d:  # the commands as the closed loop applied them: d ticks late, holding (a = w = 0) until the first
        a_cmd = np.concatenate([np.zeros((d, a_cmd.shape[1])), a_cmd[: a_cmd.shape[0] - d]])
        w_cmd = np.concatenate([np.zeros((d, w_cmd.shape[1])), w_cmd[: w_cmd.shape[0] - d]])
    runs = {}
    for j, name in enumerate(("kinematic", "mujoco")):
        runs[name] = _replay(make_plant(name, scenario), a_cmd, w_cmd, log.wt, spawn_streams(sim.seed))
        _done(progress, 1 + j)
    ref, mj = runs["kinematic"], runs["mujoco"]
    t = np.arange(log.a.shape[0] + 1) * T
    dtheta = np.angle(np.exp(1j * (mj["heading"] - ref["heading"])))
    div = np.linalg.norm(mj["q"] - ref["q"], axis=2)  # (K+1, N)

    def at(ts):  # the largest divergence at time ts; NaN if the run is shorter
        k = round(ts / T)
        return float(div[k].max()) if k < len(t) else float("nan")

    # Ground velocity over each tick from the positions, (K, N) complex: what the state's
    # speed and heading are not when the air moves (a plant in wind reports airspeed and air heading).
    v_ref, v_mj = (np.diff(r["q"][..., 0] + 1j * r["q"][..., 1], axis=0) / T for r in (ref, mj))
    dtrack = np.angle(v_mj * np.conj(v_ref))
    a_real = np.diff(mj["speed"], axis=0) / T
    w_real = np.diff(np.unwrap(mj["heading"], axis=0), axis=0) / T
    ctl = scenario.control
    a_max = max(abs(x) for x in ctl.accel_limits_mps2)
    w_max = max(abs(x) for x in ctl.turn_rate_limits_rps)
    metrics = {
        "duration_s": float(t[-1]),
        "speed_rms_error_mps": float(np.sqrt(np.mean((mj["speed"] - ref["speed"]) ** 2))),
        "heading_rms_error_rad": float(np.sqrt(np.mean(dtheta**2))),
        "ground_speed_rms_error_mps": float(np.sqrt(np.mean((np.abs(v_mj) - np.abs(v_ref)) ** 2))),
        "track_rms_error_rad": float(np.sqrt(np.mean(dtrack**2))),
        "max_heading_error_rad": float(np.abs(dtheta).max()),
        "position_divergence_10s_m": at(10.0),
        "position_divergence_60s_m": at(60.0),
        "position_divergence_final_m": float(div[-1].max()),
        "target_divergence_final_m": float(np.linalg.norm(mj["target"][-1, :2] - ref["target"][-1, :2])),
        "max_accel_mps2": float(np.abs(a_real).max()),
        "accel_limit_mps2": a_max,
        "max_turn_rate_rps": float(np.abs(w_real).max()),
        "turn_rate_limit_rps": w_max,
    }
    metrics["accel_limit_ratio"] = metrics["max_accel_mps2"] / a_max
    metrics["turn_rate_limit_ratio"] = metrics["max_turn_rate_rps"] / w_max
    return {"t": t, "runs": runs, "metrics": metrics, "commands": {"a": a_cmd, "w": w_cmd}}


@_as_reference
def fidelity_report(
    scenario, seed: int | None = None, progress: Callable[[str], None] | None = None
) -> tuple[dict, dict]:
    """Open- and closed-loop comparison. Returns (fidelity.json dict, open-loop
    arrays); ``progress(name)`` is called after each of the :data:`FIDELITY_RUNS`."""
    ol = open_loop(scenario, seed, progress)
    m = ol["metrics"]
    closed = {}
    for j, name in enumerate(("kinematic", "mujoco")):
        closed[name] = Simulation(scenario, name, seed=seed).run()
        _done(progress, 3 + j)
    keys = (
        "mean_error_after_10s_m",
        "min_pair_distance_m",
        "max_initial_link_distance_m",
        "initial_links_kept",
        "mean_centre_target_distance_m",
        "real_time_factor",
    )
    # In turbulence a gust changes the airspeed with no thrust at all (a held command: up to 2.9 m/s^2 at
    # sigma_u = 2.1 m/s), so the realised rate of airspeed is not the airframe's acceleration: not judged.
    gusts = scenario.wind.turbulence == "dryden" and scenario.wind.turbulence_intensity_mps > 0
    out = {
        "scenario": scenario.run.name,
        "scenario_file": scenario.source,
        "seed": closed["mujoco"]["seed"],
        **m,
        "goal": FIDELITY_GOAL,
        "accel_limit_judged": not gusts,
        "meets_goal": bool(
            m["speed_rms_error_mps"] < FIDELITY_GOAL["speed_rms_error_mps"]
            and m["heading_rms_error_rad"] < FIDELITY_GOAL["heading_rms_error_rad"]
            and (gusts or m["accel_limit_ratio"] <= 1 + FIDELITY_GOAL["limit_overshoot"])
            and m["turn_rate_limit_ratio"] <= 1 + FIDELITY_GOAL["limit_overshoot"]
        ),
    }
    for name, summ in closed.items():
        for k in keys:
            out[f"closed_loop_{name}_{k}"] = summ[k]
    out.update({k: v for k, v in closed["mujoco"].items() if k.startswith("version_")})
    return out, ol


def plot_fidelity(ol: dict, path: str | Path, about: str) -> Path:
    """Figure comparing the plants under the same commands, written atomically (PNG/SVG by suffix);
    ``about``: what produced it, for its metadata (:func:`~mjtrack.sim.provenance.about`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, ref, mj = ol["t"], ol["runs"]["kinematic"], ol["runs"]["mujoco"]
    fig, ax = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    n = ref["q"].shape[1]
    for i in range(n):
        (l,) = ax[0, 0].plot(ref["q"][:, i, 0], ref["q"][:, i, 1], lw=1.2, label="kinematic" if i == 0 else None)
        ax[0, 0].plot(
            mj["q"][:, i, 0], mj["q"][:, i, 1], "--", color=l.get_color(), lw=1.2, label="MuJoCo" if i == 0 else None
        )
    ax[0, 0].plot(ref["target"][:, 0], ref["target"][:, 1], "k", lw=1.5, label="target")
    ax[0, 0].set(xlabel="x [m]", ylabel="y [m]", title="Open loop: same commands, both plants", aspect="equal")
    ax[0, 0].legend(loc="best", fontsize=8)
    ax[0, 1].plot(t, mj["speed"] - ref["speed"], lw=0.8)
    ax[0, 1].set(xlabel="t [s]", ylabel="speed error [m/s]", title="MuJoCo - kinematic speed")
    ax[1, 0].plot(t, np.angle(np.exp(1j * (mj["heading"] - ref["heading"]))), lw=0.8)
    ax[1, 0].set(xlabel="t [s]", ylabel="heading error [rad]", title="MuJoCo - kinematic heading")
    ax[1, 1].plot(t, np.linalg.norm(mj["q"] - ref["q"], axis=2), lw=0.8)
    ax[1, 1].set(xlabel="t [s]", ylabel="position divergence [m]", title="Position divergence per UAV")
    for a in ax.flat:
        a.grid(alpha=0.3)
    return save_figure(fig, Path(path), about, dpi=110)


# ---------------------------------------------------------------- fidelity studies
#: The metrics of a study, as in fidelity.json: key -> what it is (unit in brackets).
#: The first six are open loop (MuJoCo against the kinematic plant on the same
#: commands), the rest closed loop on each plant.
STUDY_METRICS = {
    "speed_rms_error_mps": "speed RMS error [m/s]",
    "heading_rms_error_rad": "heading RMS error [rad]",
    "ground_speed_rms_error_mps": "ground speed RMS error [m/s]",
    "track_rms_error_rad": "ground track RMS error [rad]",
    "position_divergence_10s_m": "position divergence at 10 s [m]",
    "position_divergence_60s_m": "position divergence at 60 s [m]",
    "closed_loop_kinematic_mean_error_after_10s_m": "closed loop, kinematic: mean error after 10 s [m]",
    "closed_loop_mujoco_mean_error_after_10s_m": "closed loop, MuJoCo: mean error after 10 s [m]",
    "closed_loop_kinematic_min_pair_distance_m": "closed loop, kinematic: min pair distance [m]",
    "closed_loop_mujoco_min_pair_distance_m": "closed loop, MuJoCo: min pair distance [m]",
    "closed_loop_kinematic_initial_links_kept": "closed loop, kinematic: initial links kept",
    "closed_loop_mujoco_initial_links_kept": "closed loop, MuJoCo: initial links kept",
}

#: study.png's panels: (title, y label, {metric: series label}, the run length its metric needs in s or None).
_PANELS = (
    (
        "Open loop: speed",
        "RMS error [m/s]",
        {"speed_rms_error_mps": "speed (plant state)", "ground_speed_rms_error_mps": "ground speed (positions)"},
        None,
    ),
    (
        "Open loop: heading",
        "RMS error [rad]",
        {"heading_rms_error_rad": "heading (plant state)", "track_rms_error_rad": "ground track (positions)"},
        None,
    ),
    (
        "Open loop: divergence at 10 s",
        "max position divergence [m]",
        {"position_divergence_10s_m": "MuJoCo vs kinematic"},
        10.0,
    ),
    (
        "Open loop: divergence at 60 s",
        "max position divergence [m]",
        {"position_divergence_60s_m": "MuJoCo vs kinematic"},
        60.0,
    ),
    (
        "Closed loop: estimation",
        "mean error after 10 s [m]",
        {
            "closed_loop_kinematic_mean_error_after_10s_m": "kinematic",
            "closed_loop_mujoco_mean_error_after_10s_m": "MuJoCo",
        },
        10.0,
    ),
    (
        "Closed loop: safety",
        "min pair distance [m]",
        {"closed_loop_kinematic_min_pair_distance_m": "kinematic", "closed_loop_mujoco_min_pair_distance_m": "MuJoCo"},
        None,
    ),
    (
        "Closed loop: connectivity",
        "initial links kept [fraction of seeds]",
        {"closed_loop_kinematic_initial_links_kept": "kinematic", "closed_loop_mujoco_initial_links_kept": "MuJoCo"},
        None,
    ),
)


#: study.png's line style and marker by (kinematic?, from the positions?).
_STYLES: dict[tuple[bool, bool], tuple[str, dict]] = {
    (True, False): ("--", {"marker": "s", "mfc": "white"}),
    (False, True): (":", {"marker": "^"}),
    (False, False): ("-", {"marker": "o"}),
}


def study_metrics(scenario, seed: int) -> dict:
    """One job of a fidelity study: :func:`fidelity_report` of ``scenario``
    with ``seed``, as a flat row (every metric of fidelity.json and the
    ``version_*`` keys; not the goal, which a study does not judge)."""
    report, _ = fidelity_report(scenario, seed)
    return {k: v for k, v in report.items() if k not in ("goal", "scenario", "scenario_file", "seed")}


def _number(v: Any) -> float | bool:
    """A metric's value as stored: a bool stays one, anything missing (None, a failed run) is NaN."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def study_rows(rows, sweep: Sweep) -> list[dict]:
    """study.csv's rows, one per grid point and seed in run-id order: ``point``,
    the grid keys' values, ``seed_index``, ``seed``, the :data:`STUDY_METRICS`
    (NaN where a run failed or is too short), ``status``, ``error``, ``repeat``.
    ``rows``: the sweep's per-run table (:func:`~mjtrack.experiments.sweep.load_rows`)."""
    out = []
    for r in rows.to_dict("records"):
        j = int(r["point"])
        rec: dict[str, Any] = {"point": j, **sweep.points[j][1]}  # (a lost worker's row holds no parameters)
        rec.update({"seed_index": int(r["seed_index"]), "seed": int(r["seed"])})
        rec.update({m: _number(r.get(m)) for m in STUDY_METRICS})
        rec["status"] = r["status"]
        for k in ("error", "repeat"):
            rec[k] = r[k] if isinstance(r.get(k), str) else ""
        out.append(rec)
    return out


def _quantiles(values: list) -> dict[str, float]:
    """median, q10, q90 and mean of the finite values (bools as 0/1: the mean is the fraction true)."""
    v = np.asarray([float(x) for x in values], float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return dict.fromkeys(("median", "q10", "q90", "mean"), float("nan"))
    q10, med, q90 = np.quantile(v, [0.1, 0.5, 0.9])
    return {"median": float(med), "q10": float(q10), "q90": float(q90), "mean": float(v.mean())}


def study_aggregates(records: list[dict], sweep: Sweep) -> list[dict]:
    """Per grid point (in order): its parameters, runs, failed, and for each of
    the :data:`STUDY_METRICS` the median, q10, q90 and mean over its seeds
    (finished runs only; NaN where no run has a value)."""
    out = []
    for j, (_variant, params) in enumerate(sweep.points):
        g = [r for r in records if r["point"] == j]
        ok = [r for r in g if r["status"] == "ok"]
        out.append(
            {
                "point": j,
                "params": params,
                "duration_s": sweep.point_scenarios[j].run.duration_s,  # (what ran: --duration, or the scenario's)
                "runs": len(g),
                "failed": len(g) - len(ok),
                "metrics": {m: _quantiles([r[m] for r in ok]) for m in STUDY_METRICS},
            }
        )
    return out


def write_study(rows, out: Path, sweep: Sweep) -> None:
    """study.csv, study.json and study.png of a fidelity study, each atomically.

    study.json: what produced it (the sweep's key: scenario file and SHA-256,
    grid, seeds, base seed, duration; the scenario's name, each seed index's
    seed, the package versions of the first finished run) and, per grid point,
    :func:`study_aggregates`."""
    from .sweep import run_seed

    if rows.empty:
        return
    records = study_rows(rows, sweep)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(records[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(records)
    atomic_write(out / "study.csv", buf.getvalue())
    versions = next(
        (
            {k: v for k, v in r.items() if k.startswith("version_")}
            for r in rows.to_dict("records")
            if r["status"] == "ok"
        ),
        {},
    )
    agg = study_aggregates(records, sweep)
    meta = {
        "study": "fidelity: the MuJoCo plant against the kinematic reference (Eq. 10)",
        "scenario": sweep.scenario.run.name,
        **sweep.key(),
        "seed_of_index": [run_seed(sweep.base_seed, i) for i in range(sweep.seeds)],
        **versions,
        "runs": len(records),
        "failed": sum(r["status"] != "ok" for r in records),
        "metrics": STUDY_METRICS,
        "points": agg,
    }
    atomic_write(out / "study.json", to_json(meta))
    plot_study(agg, sweep, out / "study.png")


def _axis(sweep: Sweep) -> tuple[str, list, list[str], bool]:
    """The x axis of study.png: (label, positions per grid value, tick labels,
    numeric?). The first grid key is x; a key with non-numeric values gets
    one evenly spaced position per value."""
    if not sweep.grid:
        return ("base scenario", [0.0], ["base"], False)
    key, values = sweep.grid[0]
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    pos = [float(v) for v in values] if numeric else [float(i) for i in range(len(values))]
    return (key, pos, [str(v) for v in values], numeric)


def plot_study(agg: list[dict], sweep: Sweep, path: str | Path) -> Path:
    """study.png: each metric against the first grid key, median line and
    10-90 % band over the seeds, one line per combination of the other grid
    keys (closed-loop metrics: kinematic dashed with open squares, MuJoCo
    solid with dots; ground speed and track from the positions dotted with
    triangles); a key with
    non-numeric values (e.g. an airframe) gets median points with 10-90 %
    bars per value instead. Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xlabel, pos, ticks, numeric = _axis(sweep)
    first = sweep.grid[0][0] if sweep.grid else None
    x_of = dict(zip(ticks, pos))
    # Series: one per combination of the other grid keys, each over the first key's values.
    groups: dict[str, list[tuple[float, dict]]] = {}
    for a in agg:
        rest = ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in a["params"].items() if k != first)
        x = x_of[str(a["params"][first])] if first else 0.0
        groups.setdefault(rest, []).append((x, a))
    fig, axes = plt.subplots(2, 4, figsize=(16, 7.5), constrained_layout=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (title, ylabel, series, needs_s) in zip(axes.flat, _PANELS):
        drawn = False
        for gi, (rest, pts) in enumerate(groups.items()):
            pts = sorted(pts, key=lambda p: p[0])
            xs = np.array([p[0] for p in pts])
            for m, label in series.items():
                q = [p[1]["metrics"][m] for p in pts]
                kin, ground = label == "kinematic", "(positions)" in label
                style, mark = _STYLES[(kin, ground)]
                # One group: a colour per plant (kinematic grey); several: a colour per group.
                color = ("C7" if kin else "C1" if ground else "C0") if len(groups) == 1 else colors[gi % len(colors)]
                name = label + (f" ({rest})" if rest else "")
                key = "mean" if m.endswith("_kept") else "median"  # a yes/no per seed: the fraction of seeds
                y = np.array([d[key] for d in q], float)
                drawn |= bool(np.isfinite(y).any())
                lo, hi = np.array([d["q10"] for d in q], float), np.array([d["q90"] for d in q], float)
                if numeric:  # a line over the values, its band around it
                    ax.plot(xs, y, style, color=color, label=name, **mark)
                    if key == "median":
                        ax.fill_between(xs, lo, hi, color=color, alpha=0.18, lw=0)
                else:  # categories: nothing between them to draw a line through; the band as a bar
                    k = list(series).index(m) + gi * len(series)
                    dx = 0.08 * (k - (len(series) * len(groups) - 1) / 2)  # side by side
                    yerr = np.abs(np.stack([y - lo, hi - y])) if key == "median" else None
                    ax.errorbar(xs + dx, y, yerr=yerr, ls="none", capsize=4, color=color, label=name, **mark)
                if key == "mean":
                    ax.set_ylim(-0.05, 1.05)
        if not drawn:
            why = f"runs shorter than {needs_s:g} s" if needs_s else "no finished run"
            ax.text(0.5, 0.5, f"no values: {why}", ha="center", va="center", transform=ax.transAxes, color="0.4")
        ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
        if not numeric:
            ax.set_xticks(pos, ticks)
            ax.set_xlim(pos[0] - 0.5, pos[-1] + 0.5)
        ax.grid(alpha=0.3)
        if drawn and len(series) * len(groups) > 1:
            ax.legend(fontsize=8, loc="best")
    info = axes.flat[-1]
    info.axis("off")
    runs = sum(a["runs"] for a in agg)
    failed = sum(a["failed"] for a in agg)
    s = sweep.scenario
    dur = sweep.duration_s if sweep.duration_s is not None else s.run.duration_s
    info.text(
        0.0,
        1.0,
        "\n".join(
            [
                f"Fidelity study: {s.run.name}",
                f"{len(agg)} grid point{'s' * (len(agg) != 1)} x {sweep.seeds} seed{'s' * (sweep.seeds != 1)}"
                f" = {runs} comparison{'s' * (runs != 1)}" + (f" ({failed} failed)" if failed else ""),
                f"{dur:g} s each, base seed {sweep.base_seed}",
                "",
                "Open loop: the kinematic closed loop's commands",
                "replayed on both plants; errors of MuJoCo",
                "against the kinematic plant (max over UAVs",
                "for the divergence).",
                "Closed loop: the whole method on each plant.",
                "",
                "Lines: median over seeds; bands: 10-90 %." if numeric else "Points: median over seeds; bars: 10-90 %.",
            ]
        ),
        va="top",
        fontsize=10,
        transform=info.transAxes,
    )
    return save_figure(fig, Path(path), sweep.about(), dpi=100)


def format_study(agg: list[dict], sweep: Sweep) -> list[str]:
    """Lines of text: per grid point, the medians of the main metrics."""

    def f(x: float, spec: str) -> str:
        return "nan" if not math.isfinite(x) else format(x, spec)

    keys = [k for k, _ in sweep.grid]
    head = "  ".join(keys) or "point"
    lines = [
        f"  {head}  |  medians: speed RMS [m/s], heading RMS [rad], divergence 10 s / 60 s [m], "
        "closed-loop mean error kinematic / MuJoCo [m]"
    ]
    for a in agg:
        m = {k: v["median"] for k, v in a["metrics"].items()}
        vals = "  ".join(f"{a['params'][k]!s:>{len(k)}}" for k in keys) or "base "
        lines.append(
            f"  {vals}  |  {f(m['speed_rms_error_mps'], '.4f')}, {f(m['heading_rms_error_rad'], '.5f')}, "
            f"{f(m['position_divergence_10s_m'], '.2f')} / {f(m['position_divergence_60s_m'], '.2f')}, "
            f"{f(m['closed_loop_kinematic_mean_error_after_10s_m'], '.2f')} / "
            f"{f(m['closed_loop_mujoco_mean_error_after_10s_m'], '.2f')}"
            + (f"  ({a['failed']} of {a['runs']} failed)" if a["failed"] else "")
        )
    return lines
