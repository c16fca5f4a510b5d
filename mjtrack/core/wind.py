"""Air: a steady wind and Dryden turbulence, the field the UAVs fly through.

Conventions. ``wind.direction_rad`` is the direction the wind blows
*towards*, counter-clockwise from the world x axis (the UAVs' headings use the
same angle): 8 m/s at direction 0 pushes every UAV along +x. Meteorology names
the direction a wind comes *from*; add pi to convert. The target is a ground
vehicle and feels no wind.

Turbulence (``wind.turbulence = "dryden"``). Each horizontal gust component is
a frozen, homogeneous and isotropic random field (Taylor's hypothesis: it is
carried along by the steady wind), with the Dryden longitudinal correlation

    E[g(x) g(x + r)] = sigma^2 exp(-|r| / L)                         (MIL-F-8785C)

over a separation r, so a UAV flying through it at airspeed V sees a gust with
the autocorrelation exp(-V tau / L) of the Dryden u-component, the output of
the first-order shaping filter sigma sqrt(2 L / (pi V)) / (1 + (L / V) s), and
two UAVs r apart see gusts correlated by exp(-r / L). (The Dryden lateral and
vertical forms, (1 - r / 2L) exp(-r / L), are not used: the field is planar and
both components take the longitudinal form.) The field is a sum of M random
Fourier modes (the spectral method of Shinozuka and of Kraichnan):

    g(x) = sigma sqrt(2 / M) sum_m cos(kappa_m . x + phi_m),

with random phases phi_m, directions uniform, and magnitudes from the 2-D
spectrum of exp(-r / L), p(k) proportional to k / (1 + (k L)^2)^(3/2), drawn by
inverting its CDF 1 - 1 / sqrt(1 + (k L)^2) at stratified quantiles (one per
1/M of probability), which keeps a single field's correlation close to the
ensemble's. Everything is vectorised over UAVs: one (N, 2M) phase matrix
q K + phi (a matrix product), reduced to [-pi, pi] in double precision and
its cosine taken and the modes summed in single precision (SIMD: about 30x
faster than the double cosine; the gust is exact to about 1e-6 sigma).

Defaults (``mjtrack.sim.scenario``): MIL-F-8785C / MIL-HDBK-1797 low-altitude
values at the default 100 m (328 ft) for moderate turbulence (W20 = 30 kt,
15.4 m/s): sigma_w = 0.1 W20 = 1.54 m/s, sigma_u = sigma_w / (0.177 + 0.000823 h)^0.4
= 2.1 m/s and L_u = h / (0.177 + 0.000823 h)^1.2 = 262 m (h in feet), given by
:func:`dryden_low_altitude`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["WindField", "dryden_low_altitude", "KNOT", "FOOT"]

KNOT = 0.514444  # m/s
_TWO_PI = 2.0 * np.pi
FOOT = 0.3048  # m


def dryden_low_altitude(altitude_m: float, w20_mps: float) -> tuple[float, float]:
    """(sigma_u m/s, L_u m) of MIL-F-8785C's low-altitude Dryden model (h < 1000 ft)
    at height ``altitude_m`` for a wind of ``w20_mps`` at 20 ft (15 kt light,
    30 kt moderate, 45 kt severe)."""
    h = altitude_m / FOOT
    base = 0.177 + 0.000823 * h
    sigma_u = 0.1 * w20_mps / base**0.4
    L_u = h / base**1.2 * FOOT
    return float(sigma_u), float(L_u)


class WindField:
    """The wind each UAV sees, steady plus turbulence (see the module doc).

    speed_mps, direction_rad: the steady wind; turbulence: ``none`` or
    ``dryden``; intensity_mps: sigma of each horizontal gust component;
    scale_length_m: L; rng: the run's ``wind`` stream (drawn once, at
    construction: the field is frozen); modes: M, Fourier modes a component.
    """

    def __init__(
        self,
        speed_mps: float,
        direction_rad: float,
        turbulence: str = "none",
        intensity_mps: float = 2.1,
        scale_length_m: float = 262.0,
        rng: np.random.Generator | None = None,
        modes: int = 64,
    ):
        if turbulence not in ("none", "dryden"):
            raise ValueError(f"unknown turbulence {turbulence!r}: none or dryden")
        self.steady = float(speed_mps) * np.array([np.cos(direction_rad), np.sin(direction_rad)])
        self.sigma, self.L = float(intensity_mps), float(scale_length_m)
        self.turbulent = turbulence == "dryden" and self.sigma > 0
        if self.turbulent:
            if rng is None:
                raise ValueError("turbulence needs a random stream")
            # (2 components, M modes): wavevectors (rad/m) and phases
            u = (np.arange(modes) + rng.random((2, modes))) / modes  # stratified quantiles of p(k)
            k = np.sqrt(1.0 / (1.0 - u) ** 2 - 1.0) / self.L
            angle = rng.uniform(0.0, 2.0 * np.pi, (2, modes))
            self._kx, self._ky = k * np.cos(angle), k * np.sin(angle)
            self._phase = rng.uniform(0.0, 2.0 * np.pi, (2, modes))
            self._amp = self.sigma * np.sqrt(2.0 / modes)
            # both components' modes side by side: wavevectors (2, 2M) and phases (2M,)
            self._K = np.stack([self._kx.ravel(), self._ky.ravel()])
            self._phi = self._phase.ravel()
            self._bufs: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
            self._sum = np.zeros((2 * modes, 2), np.float32)  # sums a component's M modes
            self._sum[:modes, 0] = self._sum[modes:, 1] = 1.0

    @property
    def calm(self) -> bool:
        """No wind at all (the plant can skip the air)."""
        return not self.turbulent and not self.steady.any()

    def gust(self, q: np.ndarray, t: float) -> np.ndarray:
        """The turbulence alone at positions q (N, 2) m and time t s: (N, 2) m/s."""
        if not self.turbulent:
            return np.zeros_like(q, dtype=float)
        x = q - self.steady * t  # the frozen field is carried by the steady wind
        n = q.shape[0]
        if self._bufs is None or self._bufs[0].shape[0] != n:  # (fresh 1 MB arrays a call cost page faults)
            m2 = self._K.shape[1]
            self._bufs = (np.empty((n, m2)), np.empty((n, m2)), np.empty((n, m2), np.float32))
        arg, turns, c = self._bufs
        np.matmul(x, self._K, out=arg)  # (N, 2M) phases
        arg += self._phi
        np.multiply(arg, 1.0 / _TWO_PI, out=turns)  # reduced to [-pi, pi] in double
        np.rint(turns, out=turns)
        turns *= _TWO_PI
        arg -= turns
        np.copyto(c, arg, casting="same_kind")
        np.cos(c, out=c)
        out: np.ndarray = (c @ self._sum).astype(np.float64)  # (N, 2): each component's modes summed
        out *= self._amp
        return out

    def __call__(self, q: np.ndarray, t: float) -> np.ndarray:
        """The wind at positions q (N, 2) m and time t s: (N, 2) m/s."""
        out: np.ndarray = (
            np.broadcast_to(self.steady, q.shape).copy() if not self.turbulent else self.steady + self.gust(q, t)
        )
        return out
