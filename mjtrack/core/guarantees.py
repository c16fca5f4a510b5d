"""Where the paper's guarantees apply: the conditions of Proposition 3, measured.

Proposition 3 (Zhou et al. 2020, Section 6) says the initial links are kept
and every pair stays farther apart than r if

1. the initial relative state lies in the admissible set Omega:
   H(x_0, x_0, v_0) < c* = min(varphi_a(||r||_s), varphi_c(||R||_s));
2. the initial graph G_0 is complete;
3. Assumption 1 holds: Lambda + 2 gamma L_hat >= delta I for some delta > 0, with
   Lambda = diag(H^T R_i^-1 H + P_i^-1 B Q B^T P_i^-1) and L_hat = L (x) I. Not
   measured here. Lambda alone positive definite is enough (L_hat is positive
   semidefinite), and an audit found it so on Example 1: its smallest eigenvalue
   stays >= 1.3e-3 over the run. What is measured is the bounded noise
   (Section 4, before Proposition 1: the target's acceleration and the
   measurement noise bounded), under which Proposition 1 bounds the estimation
   error and so the b' of condition 4;
4. b > 2 b', where b' bounds the tracking feedback's error ||C eta_i||,
   C = [c1 I, c2 I], eta_i = x - x_hat_i (the estimate's full-state error);

and its derivation treats each UAV as the unconstrained double integrator of
Eq. (13): no input saturation, a UAV that can match any speed of the target.

The energy of the relative motion (x_i = q_i - q_c, v_i = p_i - p_c about the
team's centre q_c, p_c) that the derivation needs is

    H = V(x, x_0) + (c1 / 2) ||x||^2 + (1 / 2) ||v||^2,
    V = (1/2) sum_i [ sum_{j in N_i} varphi_a(||x_ij||_s) + sum_{j in N_i ^ N_i^0} varphi_c(||x_ij||_s) ]

(each pair once). The paper prints (1/2) ||x||^2 without c1; only with c1 does
the -c1 x_i term of the relative dynamics cancel in dH/dt, which is what the
proof's inequality dH/dt <= -c2 ||v||^2 - sum_i (b_i - ||delta_i - delta_bar||) ||v_i||
uses. :func:`energy` computes the c1 form; ``as_printed=True`` the printed one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .control import sigma_of_distance, varphi_a, varphi_c
from .network import DENSE_MAX_N, Graph, LinkSet

__all__ = [
    "PotentialParams",
    "energy",
    "energy_bound",
    "energy_series",
    "feedback_error",
    "feedback_error_max",
    "speed_limited",
]


class PotentialParams(NamedTuple):
    """The potentials' and the tracking feedback's parameters (m, m/s^2, 1/s^2, 1/s)."""

    r: float
    r_a: float
    r_c: float
    R: float
    eps: float
    alpha1: float
    alpha2: float
    c1: float
    c2: float


def energy_bound(p: PotentialParams) -> float:
    """c* = min(varphi_a(||r||_s), varphi_c(||R||_s)): the largest energy of the admissible set."""
    return float(
        min(
            varphi_a(sigma_of_distance(p.r, p.eps), p.r, p.r_a, p.alpha1, p.eps),
            varphi_c(sigma_of_distance(p.R, p.eps), p.r_c, p.R, p.alpha2, p.eps),
        )
    )


def _potential(graph: Graph, initial: LinkSet, p: PotentialParams) -> float:
    """V(x, x_0): each link of G(q) once, repulsion on all, attraction on the initial ones."""
    if not graph.a.size:
        return 0.0
    if graph.scatter is None:  # a large team: one compiled pass
        from . import kernels

        sr, sra, src, sR = (float(sigma_of_distance(d, p.eps)) for d in (p.r, p.r_a, p.r_c, p.R))
        return kernels.potential_energy(
            graph.a, graph.b, graph.dist, initial.table, initial.n,
            eps=p.eps, bands=(p.r, p.r_a, p.r_c, p.R), sigma_bands=(sr, sra, src, sR), alpha1=p.alpha1, alpha2=p.alpha2,
        )  # fmt: skip
    s = sigma_of_distance(graph.dist, p.eps)
    va = varphi_a(s, p.r, p.r_a, p.alpha1, p.eps)
    vc = varphi_c(s, p.r_c, p.R, p.alpha2, p.eps) * initial.contains(graph.a, graph.b)
    return float(va.sum() + vc.sum())


def energy(
    q: np.ndarray, vel: np.ndarray, graph: Graph, initial: LinkSet, p: PotentialParams, as_printed: bool = False
) -> float:
    """H(x_0, x, v) of the team at one instant (see the module doc).

    q, vel: (N, 2) positions (m) and velocities (m/s); graph: G(q); initial:
    the links of G_0. ``as_printed``: the paper's printed (1/2) ||x||^2 in
    place of (c1 / 2) ||x||^2.
    """
    x = q - q.mean(axis=0)
    v = vel - vel.mean(axis=0)
    w = 1.0 if as_printed else p.c1
    return _potential(graph, initial, p) + 0.5 * w * float(np.sum(x * x)) + 0.5 * float(np.sum(v * v))


def energy_series(
    q: np.ndarray,
    vel: np.ndarray,
    graphs: Sequence[Graph],
    initial: LinkSet,
    p: PotentialParams,
    alive: np.ndarray | None = None,
) -> np.ndarray:
    """H of K ticks: q, vel (K, N, 2); graphs: the K graphs; alive: (K, N) the
    UAVs not failed (None: all), the team whose energy it is (a failed UAV's
    links are already gone from its graph). Returns (K,)."""
    from .metrics import live_mean

    w = np.ones(q.shape[:2]) if alive is None else alive.astype(float)
    x = q - np.stack([live_mean(q[..., c], alive) for c in (0, 1)], axis=1)[:, None, :]
    v = vel - np.stack([live_mean(vel[..., c], alive) for c in (0, 1)], axis=1)[:, None, :]
    kinetic = 0.5 * p.c1 * np.einsum("kn,kni,kni->k", w, x, x) + 0.5 * np.einsum("kn,kni,kni->k", w, v, v)
    if graphs and graphs[0].scatter is not None:  # small teams: every tick's links in one pass (call overhead)
        counts = np.array([g.a.size for g in graphs])
        a = np.concatenate([g.a for g in graphs])
        b = np.concatenate([g.b for g in graphs])
        dist = np.concatenate([g.dist for g in graphs])
        sig = sigma_of_distance(dist, p.eps)
        per_link = varphi_a(sig, p.r, p.r_a, p.alpha1, p.eps)
        per_link += varphi_c(sig, p.r_c, p.R, p.alpha2, p.eps) * initial.contains(a, b)
        V = np.bincount(np.repeat(np.arange(len(graphs)), counts), weights=per_link, minlength=len(graphs))
    else:
        V = np.array([_potential(g, initial, p) for g in graphs])
    out: np.ndarray = V + kinetic
    return out


def feedback_error(x_hat: np.ndarray, target: np.ndarray, c1: float, c2: float) -> np.ndarray:
    """||C eta_i|| = ||c1 (q_xi - q_hat_i) + c2 (p_xi - p_hat_i)||, the error the
    estimate puts into the tracking feedback Eq. (16) (m/s^2). x_hat (..., N, 4),
    target (..., 4) -> (..., N)."""
    eta = target[..., None, :] - x_hat
    d = c1 * eta[..., :2] + c2 * eta[..., 2:]
    out: np.ndarray = np.hypot(d[..., 0], d[..., 1])
    return out


def feedback_error_max(
    x_hat: np.ndarray, target: np.ndarray, c1: float, c2: float, alive: np.ndarray | None = None
) -> np.ndarray:
    """b' of each tick: the largest :func:`feedback_error` over the UAVs alive
    (alive (K, N) bool, None: all), m/s^2; x_hat (K, N, 4), target (K, 4) ->
    (K,). NaN on a tick with no UAV alive (as the energy is there: it was 0, a
    bound that held vacuously). Large teams go through one compiled pass."""
    if x_hat.shape[-2] > DENSE_MAX_N:  # (numba: loaded by large teams only)
        from . import kernels

        return kernels.feedback_error_max(x_hat, target, c1, c2, alive)
    fe = feedback_error(x_hat, target, c1, c2)
    if alive is None:
        out: np.ndarray = fe.max(axis=1)
        return out
    out = np.where(alive, fe, -np.inf).max(axis=1)
    out[~alive.any(axis=1)] = np.nan
    return out


def speed_limited(
    speed: np.ndarray, a: np.ndarray, T: float, limits: tuple[float, float], alive: np.ndarray | None = None
) -> np.ndarray:
    """Where the speed limits cut the commanded acceleration short: a pushing
    p_v + a T past p_v,min (a < 0) or p_v,max (a > 0), so the plant clips the
    speed and the UAV does not accelerate as the double integrator of Eq. (13)
    would. speed, a: (...) m/s, m/s^2 (a as commanded this tick, after the
    input limits; with command_delay_ticks the plant applies it later); T: the
    period, s; alive: (...) the UAVs not failed (None: all; a failed UAV
    commands nothing). Returns (...) bool."""
    v_next = speed + a * T
    out: np.ndarray = ((v_next < limits[0]) & (a < 0)) | ((v_next > limits[1]) & (a > 0))
    if alive is not None:
        out &= alive
    return out
