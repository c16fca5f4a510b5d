"""Fidelity experiments: how far the MuJoCo plant departs from ideal Eq. (10).

Open loop: the closed loop is run once on the kinematic plant to get a
realistic command sequence (a_i(k), w_i(k)) and target accelerations w(k);
both plants are then driven by exactly that sequence and their states are
compared tick by tick. Closed loop: the whole method is run on both plants
with the same seed and the summaries are compared.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..files import atomic_output
from ..sim.loop import Simulation
from ..sim.plants import make_plant
from ..sim.records import RunEnd, RunHeader, StepRecord

__all__ = ["FIDELITY_GOAL", "FIDELITY_RUNS", "open_loop", "fidelity_report", "plot_fidelity"]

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


def _replay(plant, a, w, wt) -> dict[str, np.ndarray]:
    st = plant.reset()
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


def open_loop(scenario, seed: int | None = None, progress: Callable[[str], None] | None = None) -> dict:
    """Drive both plants with one command sequence; returns arrays and metrics.

    Arrays (K+1 ticks including t = 0): ``t``, and per plant ``q`` (K+1, N, 2),
    ``speed``, ``heading`` (K+1, N), ``target`` (K+1, 4). ``progress(name)``
    is called after each of the first three :data:`FIDELITY_RUNS`.
    """
    log = _CommandLog()
    sim = Simulation(scenario, "kinematic", seed=seed)
    sim.run([log])
    _done(progress, 0)
    T = scenario.timing.sensor_period_s
    runs = {}
    for j, name in enumerate(("kinematic", "mujoco")):
        runs[name] = _replay(make_plant(name, scenario), log.a, log.w, log.wt)
        _done(progress, 1 + j)
    ref, mj = runs["kinematic"], runs["mujoco"]
    t = np.arange(log.a.shape[0] + 1) * T
    dtheta = np.angle(np.exp(1j * (mj["heading"] - ref["heading"])))
    div = np.linalg.norm(mj["q"] - ref["q"], axis=2)  # (K+1, N)

    def at(ts):
        k = min(round(ts / T), len(t) - 1)
        return float(div[k].max())

    a_real = np.diff(mj["speed"], axis=0) / T
    w_real = np.diff(np.unwrap(mj["heading"], axis=0), axis=0) / T
    ctl = scenario.control
    a_max = max(abs(x) for x in ctl.accel_limits_mps2)
    w_max = max(abs(x) for x in ctl.turn_rate_limits_rps)
    metrics = {
        "duration_s": float(t[-1]),
        "speed_rms_error_mps": float(np.sqrt(np.mean((mj["speed"] - ref["speed"]) ** 2))),
        "heading_rms_error_rad": float(np.sqrt(np.mean(dtheta**2))),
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
    return {"t": t, "runs": runs, "metrics": metrics, "commands": {"a": log.a, "w": log.w}}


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
    out = {
        "scenario": scenario.run.name,
        "scenario_file": scenario.source,
        "seed": closed["mujoco"]["seed"],
        **m,
        "goal": FIDELITY_GOAL,
        "meets_goal": bool(
            m["speed_rms_error_mps"] < FIDELITY_GOAL["speed_rms_error_mps"]
            and m["heading_rms_error_rad"] < FIDELITY_GOAL["heading_rms_error_rad"]
            and m["accel_limit_ratio"] <= 1 + FIDELITY_GOAL["limit_overshoot"]
            and m["turn_rate_limit_ratio"] <= 1 + FIDELITY_GOAL["limit_overshoot"]
        ),
    }
    for name, summ in closed.items():
        for k in keys:
            out[f"closed_loop_{name}_{k}"] = summ[k]
    out.update({k: v for k, v in closed["mujoco"].items() if k.startswith("version_")})
    return out, ol


def plot_fidelity(ol: dict, path: str | Path) -> Path:
    """Figure comparing the plants under the same commands, written atomically (PNG/SVG by suffix)."""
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
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)
    return Path(path)
