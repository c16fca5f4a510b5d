"""mjtrack: multi-UAV cooperative target tracking on MuJoCo physics.

Quick use::

    import mjtrack
    s = mjtrack.load_scenario("scenarios/paper_example1.toml")
    s = s.with_overrides({"estimation.consensus_gain": 0.0})
    res = mjtrack.run(s, plant="kinematic")
    res.summary["mean_error_after_10s_m"], res.x_hat.shape   # (K, N, 4)

Modules, one per domain: ``config`` (scenarios), ``motion`` (target model),
``sensing``, ``network`` (proximity graph), ``estimation`` (KCF),
``control`` (potential controller), ``plant`` (kinematic and MuJoCo),
``scene`` (MJCF composition), ``sim`` (the loop), ``metrics``, ``fidelity``,
``record`` (MCAP, Rerun and video recorders), ``logs`` (reading runs back).
"""

from __future__ import annotations

import os as _os
import sys as _sys

# MuJoCo chooses its OpenGL backend when it is first imported; headless Linux
# renders offscreen through EGL (Mesa llvmpipe on a CPU, the driver on a GPU).
if _sys.platform.startswith("linux") and "mujoco" not in _sys.modules:
    _os.environ.setdefault("MUJOCO_GL", "egl")
    _os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])

from .analysis import RunLog, load_run
from .config import Scenario, ScenarioError, load_scenario, parse_scenario
from .metrics import TrajectoryRecorder
from .sim import Simulation, StepRecord

__version__ = "0.1.0"
__all__ = ["Scenario", "ScenarioError", "load_scenario", "parse_scenario", "Simulation", "StepRecord",
           "TrajectoryRecorder", "RunResult", "run", "load_run", "RunLog"]


class RunResult:
    """A finished run: ``summary`` (dict) plus the trajectory arrays as attributes.

    Arrays have a leading tick axis K: ``t`` (K,), ``target`` (K, 4), ``q``
    (K, N, 2), ``p`` (K, N, 2), ``speed``/``heading`` (K, N), ``z`` (K, N, 2),
    ``rho`` (K, N), ``x_hat`` (K, N, 4), ``P_trace`` (K, N), ``a``/``w``
    (K, N), ``u`` (K, N, 2), ``degree`` (K, N), ``n_links`` (K,), and ``M``
    (K, N, 4, 4) when run with ``covariances=True``.
    """

    def __init__(self, summary: dict, traj: TrajectoryRecorder):
        self.summary = summary
        for f in traj.FIELDS + (("M",) if traj.covariances else ()):
            setattr(self, f, getattr(traj, f))

    @property
    def error(self):
        """(K, N) position estimation error ||q_xi - q_hat_i||, m."""
        import numpy as np

        return np.linalg.norm(self.x_hat[:, :, :2] - self.target[:, None, :2], axis=2)

    def __repr__(self) -> str:
        s = self.summary
        return (f"RunResult({s['scenario']!r}, plant={s['plant']!r}, seed={s['seed']}, "
                f"ticks={s['n_ticks']}, mean_error_after_10s_m={s['mean_error_after_10s_m']:.3f})")


def run(scenario: Scenario | str, plant: str = "mujoco", seed: int | None = None,
        duration_s: float | None = None, covariances: bool = False, consumers=()) -> RunResult:
    """Run a scenario (object or file path) and return its summary and arrays."""
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    traj = TrajectoryRecorder(covariances=covariances)
    summary = Simulation(scenario, plant, seed=seed, duration_s=duration_s).run([traj, *consumers])
    return RunResult(summary, traj)
