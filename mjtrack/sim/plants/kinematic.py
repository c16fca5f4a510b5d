"""The ideal plant: Eq. (10) integrated in closed form under the limits.

Over a sensor period the inputs are constant (zero-order hold), so the
unicycle has an exact solution: speed and heading linear in time, position
the integral of v(t) [cos theta(t), sin theta(t)]. The speed limit splits
the period in two exact segments: accelerate until p_v reaches its bound,
then hold it. No time stepping, so no discretisation error. The target follows the
discrete constant-velocity model exactly. This is the reference the MuJoCo
plant is measured against; it has no air and no airframe, so it ignores the
``[wind]`` section, ``mujoco.airframe`` and ``mujoco.mass_spread`` (and warns once
that it does).
"""

from __future__ import annotations

import warnings

import numpy as np

from ...core.motion import cv_matrices
from . import PlantState

__all__ = ["KinematicPlant", "unicycle_step"]


def unicycle_step(q, v, theta, a, w, dt):
    """Exact Eq. (10) over dt (scalar or (N,), s) for constant a (N,) and w (N,).

    q: (N, 2) m; v, theta: (N,). Returns (q, v, theta) after dt.
    """
    th1 = theta + w * dt
    v1 = v + a * dt
    small = np.abs(w * dt) < 1e-6
    w_safe = np.where(small, 1.0, w)
    # int_0^dt (v + a s) cos(theta + w s) ds and the sine counterpart.
    dx = (v1 * np.sin(th1) - v * np.sin(theta)) / w_safe + a * (np.cos(th1) - np.cos(theta)) / w_safe**2
    dy = (-v1 * np.cos(th1) + v * np.cos(theta)) / w_safe + a * (np.sin(th1) - np.sin(theta)) / w_safe**2
    # Second-order series where w dt is tiny (the closed form cancels badly).
    thm = theta + 0.5 * w * dt
    vm = v + 0.5 * a * dt
    dx = np.where(small, vm * np.cos(thm) * dt, dx)
    dy = np.where(small, vm * np.sin(thm) * dt, dy)
    return q + np.stack([dx, dy], axis=1), v1, th1


class IdealPlantWarning(UserWarning):
    """The kinematic plant was asked for physics it does not have (wind, airframe, mass spread).
    Where it is the reference on purpose (``mjtrack fidelity``) this is filtered out."""


class KinematicPlant:
    """Ideal Eq. (10) plant for a scenario (see module docstring)."""

    name = "kinematic"

    def __init__(self, scenario):
        self.scenario = scenario
        self.T = scenario.timing.sensor_period_s
        self.v_min, self.v_max = scenario.control.speed_limits_mps
        self.A, self.B = cv_matrices(self.T)
        ignored = [
            what
            for what, on in (
                ("wind", scenario.wind.active),
                ("the bank-to-turn airframe", scenario.mujoco.airframe == "bank_to_turn"),
                ("the mass spread", scenario.mujoco.mass_spread > 0),
            )
            if on
        ]
        if ignored:  # (a warning is shown once per message: once in a sweep of many runs)
            warnings.warn(
                f"{scenario.source}: the kinematic plant is the ideal Eq. (10) and ignores "
                f"{' and '.join(ignored)} (use the mujoco plant)",
                IdealPlantWarning,
                stacklevel=2,
            )

    def reset(self, rng=None) -> PlantState:
        s = self.scenario
        self.q = s.uav_positions().copy()
        self.theta = s.uav_headings().copy()
        self.v = np.full(s.n_uav, s.uavs.initial_speed_mps)
        self.x = np.array([*s.target.initial_position_m, *s.target.initial_velocity_mps], dtype=float)
        return self.state()

    def state(self) -> PlantState:
        p = self.v[:, None] * np.stack([np.cos(self.theta), np.sin(self.theta)], axis=1)
        return PlantState(self.q.copy(), p, self.v.copy(), self.theta.copy(), self.x.copy())

    def description(self) -> str:
        return ""

    def diagnostics(self) -> None:
        return None

    def step(self, a, w, target_accel) -> PlantState:
        T, v = self.T, self.v
        # Saturating integrator for p_v in [v_min, v_max]: accelerate for t1,
        # the time p_v takes to reach its bound (T if it does not), then coast.
        v_end = np.clip(v + a * T, self.v_min, self.v_max)
        moving = a != 0.0
        t1 = np.where(moving, (v_end - v) / np.where(moving, a, 1.0), T)
        t1 = np.clip(t1, 0.0, T)
        q, v, th = unicycle_step(self.q, v, self.theta, a, w, t1)
        q, v, th = unicycle_step(q, v, th, np.zeros_like(a), w, T - t1)
        self.q, self.v, self.theta = q, np.clip(v, self.v_min, self.v_max), th
        self.x = self.A @ self.x + self.B @ np.asarray(target_accel, float)
        return self.state()
