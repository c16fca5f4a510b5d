"""The potential-function tracking controller of Section 5 (Eqs. 12, 14-16).

For every UAV i at once, with q_ij = q_j - q_i over the edges of the current
graph:

  u_i = sum_{j in N_i}         phi_a(||q_ij||_s) sigma_eps(q_ij)        (Eq. 15)
      + sum_{j in N_i ^ N_i^0} phi_c(||q_ij||_s) sigma_eps(q_ij)
      + b sgn( sum_{j in N_i ^ N_i^0} (p_j - p_i) )
      - c1 (q_i - q_hat_i) - c2 (p_i - p_hat_i)                         (Eq. 16)

(q_hat_i, p_hat_i) is UAV i's *own* estimate of the target, so estimation
and control are coupled. Attraction acts only on links that existed at t = 0
(N_i^0). The planar acceleration u_i is mapped to the unicycle inputs by
Eq. (12) and clipped to the input limits; the speed limits are enforced by
the plant, which integrates Eq. (10).

phi_a, phi_c are the sine bumps of Section 7 (Wang et al. 2015):
  phi_a(z) = -alpha_1 sin(pi (z - ||r||_s) / (||r_a||_s - ||r||_s))  on (||r||_s, ||r_a||_s)
  phi_c(z) =  alpha_2 sin(pi (z - ||r_c||_s) / (||R||_s - ||r_c||_s)) on (||r_c||_s, ||R||_s)
and 0 elsewhere. The potential part of u is minus the gradient of
V(q) = 1/2 sum_i [sum_{N_i} varphi_a + sum_{N_i ^ N_i^0} varphi_c] (Section 6).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from .comms import Inbox
from .network import Graph, LinkSet, link_diff, link_sum

__all__ = [
    "sigma_of_distance",
    "sigma_norm",
    "sigma_grad",
    "phi_a",
    "phi_c",
    "varphi_a",
    "varphi_c",
    "ControlCommand",
    "PotentialController",
    "accel_to_unicycle",
]


def sigma_of_distance(d: np.ndarray | float, eps: float) -> np.ndarray:
    """||z||_sigma = (sqrt(1 + eps ||z||^2) - 1) / eps as a function of d = ||z|| (m)."""
    d = np.asarray(d, dtype=float)
    s: np.ndarray = (np.sqrt(1.0 + eps * d * d) - 1.0) / eps
    return s


def sigma_norm(z: np.ndarray, eps: float) -> np.ndarray:
    """||z||_sigma of vectors z: (..., 2) -> (...)."""
    return sigma_of_distance(np.linalg.norm(z, axis=-1), eps)


def sigma_grad(z: np.ndarray, eps: float) -> np.ndarray:
    """sigma_eps(z) = z / sqrt(1 + eps ||z||^2), the gradient of ||z||_sigma; z: (..., 2)."""
    g: np.ndarray = z / np.sqrt(1.0 + eps * np.sum(z * z, axis=-1, keepdims=True))
    return g


def _bump(z: np.ndarray, lo: float, hi: float) -> np.ndarray:
    inside = (z > lo) & (z < hi)
    return np.where(inside, np.sin(np.pi * (z - lo) / (hi - lo)), 0.0)


def phi_a(z: np.ndarray | float, r: float, r_a: float, alpha1: float, eps: float) -> np.ndarray:
    """Repulsive force profile (Eq. 14a) at sigma-distance z; <= 0."""
    return -alpha1 * _bump(np.asarray(z, float), float(sigma_of_distance(r, eps)), float(sigma_of_distance(r_a, eps)))


def phi_c(z: np.ndarray | float, r_c: float, R: float, alpha2: float, eps: float) -> np.ndarray:
    """Attractive force profile (Eq. 14b) at sigma-distance z; >= 0."""
    return alpha2 * _bump(np.asarray(z, float), float(sigma_of_distance(r_c, eps)), float(sigma_of_distance(R, eps)))


def varphi_a(h: np.ndarray | float, r: float, r_a: float, alpha1: float, eps: float) -> np.ndarray:
    """Repulsive potential varphi_a(h) = int_{||r_a||_s}^h phi_a(z) dz (closed form)."""
    lo, hi = sigma_of_distance(r, eps), sigma_of_distance(r_a, eps)
    L = hi - lo
    hc = np.clip(np.asarray(h, float), lo, hi)
    v: np.ndarray = alpha1 * L / np.pi * (np.cos(np.pi * (hc - lo) / L) + 1.0)
    return v


def varphi_c(h: np.ndarray | float, r_c: float, R: float, alpha2: float, eps: float) -> np.ndarray:
    """Attractive potential varphi_c(h) = int_{||r_c||_s}^h phi_c(z) dz (closed form)."""
    lo, hi = sigma_of_distance(r_c, eps), sigma_of_distance(R, eps)
    L = hi - lo
    hc = np.clip(np.asarray(h, float), lo, hi)
    v: np.ndarray = alpha2 * L / np.pi * (1.0 - np.cos(np.pi * (hc - lo) / L))
    return v


def accel_to_unicycle(u: np.ndarray, speed: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (12): planar acceleration u (N, 2) -> (a, w) for speed p_v (N,), heading theta (N,).

    u rotated into the body frame, written with complex numbers
    (u_x + i u_y) e^{-i theta} = a + i p_v w: the along-track part is the
    speed rate a, the cross-track part p_v w.
    """
    body = np.ascontiguousarray(u, dtype=float).view(np.complex128)[:, 0] * np.exp(-1j * theta)
    return body.real, body.imag / speed


class ControlCommand(NamedTuple):
    """One tick's controller output for all N UAVs.

    u: (N, 2) desired planar acceleration of Eq. (15), m/s^2 (unclipped).
    a: (N,) commanded acceleration, clipped to [a_min, a_max], m/s^2.
    w: (N,) commanded turn rate, clipped to [w_min, w_max], rad/s.
    saturated: (N,) True where a or w was clipped.
    filtered: (N,) True where a safety layer replaced the command (None without one).
    unresolved: (N,) True where the safety layer found no command that keeps
    every barrier, and flew the least bad one (None: none such, or no layer).
    """

    u: np.ndarray
    a: np.ndarray
    w: np.ndarray
    saturated: np.ndarray
    filtered: np.ndarray | None = None
    unresolved: np.ndarray | None = None


class PotentialController:
    """Eqs. (15)-(16) and (12) with input limits, vectorised over UAVs.

    ``initial_graph`` fixes N_i^0, the links attraction keeps alive.
    Distances in m, gains as in :class:`mjtrack.config.ControlSection`.
    """

    def __init__(
        self,
        initial_graph: Graph,
        *,
        r: float,
        r_a: float,
        r_c: float,
        R: float,
        eps: float,
        alpha1: float,
        alpha2: float,
        c1: float,
        c2: float,
        b: float,
        accel_limits: tuple[float, float],
        turn_rate_limits: tuple[float, float],
        method: str = "paper",
    ):
        if method not in ("paper", "flocking"):
            raise ValueError(f"unknown controller {method!r}: choose paper or flocking")
        self.method = method
        self.n = initial_graph.n
        self.initial_links = LinkSet(self.n, *initial_graph.undirected())
        self.r, self.r_a, self.r_c, self.R, self.eps = r, r_a, r_c, R, eps
        self.alpha1, self.alpha2, self.c1, self.c2, self.b = alpha1, alpha2, c1, c2, b
        self.a_lim, self.w_lim = accel_limits, turn_rate_limits
        self._sr, self._sra, self._src, self._sR = (float(sigma_of_distance(d, eps)) for d in (r, r_a, r_c, R))
        self._k_rep = np.pi / (self._sra - self._sr)  # phase per sigma-metre of the bumps
        self._k_att = np.pi / (self._sR - self._src)
        self._messages: Any = None  # (the compiled message pass, bound at its first use: _message_terms)

    def initial_link_mask(self, graph: Graph) -> np.ndarray:
        """(L,) True for the links (a, b) of ``graph`` that were links at t = 0,
        i.e. b in N_a ^ N_a^0 (and a in N_b ^ N_b^0)."""
        return self.initial_links.contains(graph.a, graph.b)

    def potential_force(self, graph: Graph, initial_mask: np.ndarray | None = None) -> np.ndarray:
        """The potential part of Eq. (15), -grad V(q): (N, 2), m/s^2.

        Computed once per link (a, b) and mirrored: the pair force on b is
        minus the force on a, since phi(.) sigma_eps(q_b - q_a) is odd in
        q_b - q_a (the graph's pair vectors ``dq``).
        """
        if initial_mask is None:
            initial_mask = self.initial_link_mask(graph)
        # phi(||q_ab||_s) sigma_eps(q_ab): the force on a
        return link_sum(graph, self._pair_coefficient(graph.dist, initial_mask)[:, None] * graph.dq)

    def _pair_coefficient(self, d: np.ndarray, initial_mask: np.ndarray) -> np.ndarray:
        """phi(||q_ij||_s) / sqrt(1 + eps ||q_ij||^2) per pair at distance d (m), so
        that times q_ij it is the pair's force phi sigma_eps(q_ij) of Eq. (15):
        repulsion (14a) on every pair, attraction (14b) where ``initial_mask``."""
        root = np.sqrt(1.0 + self.eps * (d * d))  # sqrt(1 + eps ||q_ab||^2)
        s = (root - 1.0) / self.eps  # ||q_ab||_sigma
        coef = np.zeros(d.size)
        rep = ((s > self._sr) & (s < self._sra)).nonzero()[0]  # repulsion band, all neighbours (14a)
        if rep.size:
            coef[rep] = -self.alpha1 * np.sin(self._k_rep * (s[rep] - self._sr))
        att = (initial_mask & (s > self._src) & (s < self._sR)).nonzero()[0]  # attraction, initial links (14b)
        if att.size:
            coef[att] += self.alpha2 * np.sin(self._k_att * (s[att] - self._src))
        out: np.ndarray = coef / root  # sigma_eps(z) = z / root
        return out

    def _neighbour_terms(self, q: np.ndarray, p: np.ndarray, inbox: Inbox) -> np.ndarray:
        """The neighbour part of Eq. (15) from the state messages each UAV
        received (q_j, p_j as it knows them): (N, 2), m/s^2. One entry per
        message, summed at its receiver (the two ends of a link may know
        different things of each other). The numpy reference of
        :meth:`_message_terms`, which the loop uses (the tests compare them)."""
        i, j = inbox.i, inbox.j
        dq = inbox.x[:, :2] - q.take(i, axis=0)  # q_ij as UAV i knows it
        if self.method == "flocking":
            initial = np.zeros(i.size, bool)
        else:
            initial = self.initial_links.contains(i, j)
        u = inbox.sum(self._pair_coefficient(np.hypot(dq[:, 0], dq[:, 1]), initial)[:, None] * dq)
        if self.b:  # b sgn(sum (p_j - p_i)): initial neighbours (paper), every neighbour (flocking)
            dp = inbox.x[:, 2:] - p.take(i, axis=0)
            if self.method != "flocking":
                dp = dp * initial[:, None]
            u += self.b * np.sign(inbox.sum(dp))
        return u

    def _message_terms(self, q: np.ndarray, p: np.ndarray, inbox: Inbox) -> np.ndarray:
        """:meth:`_neighbour_terms` in one compiled pass over the messages
        (:class:`.kernels.MessagePass`), for every team size: a run with an
        imperfect network has loaded numba for its exchange already, and the
        one call costs less than the numpy steps even at N = 4 (which stay
        as the tests' reference)."""
        if self._messages is None:  # (numba: loaded by runs with an imperfect network, or large teams)
            from . import kernels

            self._messages = kernels.MessagePass(self.initial_links.table, self.n, self._pair_params(kernels))
        force: np.ndarray
        force, vel = self._messages(inbox.i, inbox.j, inbox.x, q, p)
        if self.b:
            force += self.b * np.sign(vel)
        return force

    def _pair_params(self, kernels: Any) -> Any:
        """This controller's :class:`.kernels.PairTerms` (the compiled passes' parameters)."""
        paper = self.method == "paper"
        return kernels.PairTerms(
            self.eps, (self.r, self.r_a, self.r_c, self.R), (self._sr, self._sra, self._src, self._sR),
            self.alpha1, self.alpha2, attract=paper, align_all=not paper,
        )  # fmt: skip

    def _pair_terms(self, graph: Graph, p: np.ndarray) -> np.ndarray:
        """The potential force and the sgn velocity term of Eq. (15), (N, 2),
        from :func:`.kernels.potential_pass` (what :meth:`potential_force` and
        the ``link_sum`` of the velocities give, in one pass)."""
        from . import kernels  # (numba: loaded by large teams only)

        force, vel, _mask = kernels.potential_pass(
            graph.a, graph.b, graph.dq, graph.dist, p, self.initial_links.table, self.n, self._pair_params(kernels)
        )
        if self.b:
            force += self.b * np.sign(vel)
        return force

    def __call__(
        self,
        q: np.ndarray,
        p: np.ndarray,
        speed: np.ndarray,
        theta: np.ndarray,
        x_hat: np.ndarray,
        graph: Graph,
        inbox: Inbox | None = None,
    ) -> ControlCommand:
        """Commands for all UAVs.

        q, p: (N, 2) UAV positions (m) and velocities (m/s); speed, theta: (N,)
        p_v (m/s) and heading (rad); x_hat: (N, 4) each UAV's own target
        estimate; graph: the current proximity graph G(q); inbox: the state
        messages each UAV received when the network is imperfect (None: every
        neighbour's true state, this tick).
        """
        if inbox is not None:  # one compiled pass over the messages (numba: loaded with the network's exchange)
            u = self._message_terms(q, p, inbox)
        elif graph.scatter is None:  # a large team: every pair term in one compiled pass over the links
            u = self._pair_terms(graph, p)
        elif self.method == "flocking":  # Olfati-Saber's flocking: no link kept, alignment with all current neighbours
            u = self.potential_force(graph, np.zeros(graph.a.size, bool))
            if self.b:
                u += self.b * np.sign(link_sum(graph, link_diff(graph, p)))
        else:
            mask = self.initial_link_mask(graph)
            u = self.potential_force(graph, mask)
            if self.b:  # velocity consensus on initial links: b sgn(sum (p_j - p_i))
                u += self.b * np.sign(link_sum(graph, mask[:, None] * link_diff(graph, p)))
        u -= self.c1 * (q - x_hat[:, :2]) + self.c2 * (p - x_hat[:, 2:])  # Eq. (16)
        a_raw, w_raw = accel_to_unicycle(u, speed, theta)  # Eq. (12)
        # input limits (np.minimum/maximum: np.clip's Python wrapper costs more than the clip at small N)
        a = np.minimum(np.maximum(a_raw, self.a_lim[0]), self.a_lim[1])
        w = np.minimum(np.maximum(w_raw, self.w_lim[0]), self.w_lim[1])
        return ControlCommand(u, a, w, (a != a_raw) | (w != w_raw))
