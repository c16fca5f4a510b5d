"""Distance-dependent position sensing (Section 7).

    z_i = H x + v_i,  H = [I_2, 0],  v_i ~ N(0, R_i)
    R_i = (alpha (d_i - r_s)^2 + sigma_0^2) I_2

d_i is the distance from UAV i to the target (m); R_i is smallest at the
stand-off range d_i = r_s.
"""

from __future__ import annotations

import numpy as np

__all__ = ["H", "measurement_variance", "PositionSensor", "Detector"]

#: Measurement matrix H (2, 4): the UAVs measure target position only.
H = np.hstack([np.eye(2), np.zeros((2, 2))])


def measurement_variance(d: np.ndarray, alpha: float, r_s: float, sigma0: float) -> np.ndarray:
    """Per-axis variance rho_i of R_i = rho_i I_2 (m^2), shape like ``d`` (m)."""
    return alpha * (d - r_s) ** 2 + sigma0**2


class PositionSensor:
    """All N UAVs' position sensors at once.

    ``noise='truncated_gaussian'`` redraws each component of v_i until it lies
    within ``bound_sigma`` standard deviations (bounded noise b_v).
    """

    def __init__(
        self,
        alpha: float,
        r_s: float,
        sigma0: float,
        rng: np.random.Generator,
        noise: str = "gaussian",
        bound_sigma: float = 3.0,
    ):
        self.alpha, self.r_s, self.sigma0 = float(alpha), float(r_s), float(sigma0)
        self.rng, self.noise, self.bound_sigma = rng, noise, float(bound_sigma)

    def measure(self, q_uav: np.ndarray, x_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measurements of the target from every UAV.

        Args:
            q_uav: UAV positions q_i, (N, 2), m.
            x_target: true target state x = [q, p], (4,).
        Returns:
            z: (N, 2) measured target positions, m; rho: (N,) variances with
            R_i = rho_i I_2, m^2.

        rho is that of the true UAV-target distance d_i, and the filter is
        given it: the noise model the paper states, with R_i known to each
        UAV. A real UAV knows only its estimated distance; after the filter
        converges the two differ by a few per cent of rho (about 13 % at t = 0
        on Example 1, measured by an audit on 2026-12-21).
        """
        q_t = x_target[:2]
        d = np.hypot(q_uav[:, 0] - q_t[0], q_uav[:, 1] - q_t[1])
        rho = measurement_variance(d, self.alpha, self.r_s, self.sigma0)
        e = self.rng.standard_normal((q_uav.shape[0], 2))
        if self.noise == "truncated_gaussian":
            bad = np.abs(e) > self.bound_sigma
            while bad.any():  # redraw only the out-of-bound components
                e[bad] = self.rng.standard_normal(int(bad.sum()))
                bad = np.abs(e) > self.bound_sigma
        z = q_t + np.sqrt(rho)[:, None] * e
        return z, rho


class Detector:
    """Which UAVs measure the target this tick (all, in the paper).

    Each UAV detects it with probability ``probability`` (independently, from
    its own random stream: the measurement noise draws are not shifted) and
    never beyond ``max_range_m`` from it (None: any range); a UAV that has
    failed senses nothing. A UAV without a detection updates by prediction alone.
    """

    def __init__(self, probability: float, max_range_m: float | None, rng: np.random.Generator):
        self.p, self.max_range, self.rng = float(probability), max_range_m, rng

    def __call__(self, q_uav: np.ndarray, x_target: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool; q_uav: (N, 2) m; x_target: (4,)."""
        n = q_uav.shape[0]
        seen: np.ndarray = np.less(self.rng.random(n), self.p) if self.p < 1.0 else np.ones(n, bool)
        if self.max_range is not None:
            seen &= np.hypot(q_uav[:, 0] - x_target[0], q_uav[:, 1] - x_target[1]) <= self.max_range
        if alive is not None:
            seen &= alive
        return seen
