"""Compiled per-link kernels for large teams (numba), one pass over the links each.

The per-link work of a tick (the neighbour search, the controller's pair
terms, the filter's consensus sums, the energy) is a handful of flops per
link on data gathered from two agents; in numpy each step is one more pass
over L-long temporaries (``take``, ``hypot``, a mask, a ``bincount`` per
column), so a tick costs tens of passes over memory. Here every quantity is
one loop over the links that reads each link once and accumulates into the
agents' rows: near the memory-bandwidth floor (measured in ``python -m
mjtrack.bench --only 12``).

Why numba: it compiles these loops as written (the equations stay readable,
with the paper's symbols), is a well-kept library with wheels for every
platform numpy has, and measured faster than the alternatives tried here:
``scipy.sparse`` incidence products still need the L-long temporaries
(the pair terms are not linear), and the k-d tree's ``query_pairs`` costs
more than a cell list that emits the links already sorted.

Only teams larger than :data:`~mjtrack.core.network.DENSE_MAX_N` use these
(small teams are faster with the dense numpy path, which has no per-call
set-up); the callers import this module lazily, so small runs never load
numba. Compiled code is cached on disk (``cache=True``): a process pays the
compilation once per machine, afterwards about 0.1 s to load.

Every kernel has a numpy counterpart (the small-team path of its caller) and
the tests compare the two on random graphs on both sides of the switch.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np

__all__ = [
    "pairs_within",
    "weighted_disagreement",
    "potential_pass",
    "potential_energy",
    "max_link_distance",
    "kcf_local_update",
    "nees",
]

F = TypeVar("F", bound=Callable[..., Any])


def _jit(f: F) -> F:
    return cast(F, numba.njit(cache=True, nogil=True)(f))


@_jit
def _counting_sort(k: np.ndarray, v: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(k, v) pairs stably sorted by the key k in [0, n)."""
    start = np.zeros(n + 1, np.int64)
    for e in range(k.size):
        start[k[e] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    ko = np.empty(k.size, np.int64)
    vo = np.empty(k.size, np.int64)
    for e in range(k.size):
        o = start[k[e]]
        ko[o], vo[o] = k[e], v[e]
        start[k[e]] += 1
    return ko, vo


@_jit
def _links(q: np.ndarray, R: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every pair a < b with ||q_b - q_a|| <= R, sorted by (a, b).

    A cell list: agents sorted by their R x R cell; each cell is paired with
    itself and with 4 of its 8 neighbours (E, and the three cells of the next
    column), so every pair of agents in touching cells is tested once. The
    test writes every candidate and advances the output only on a hit (no
    branch to mispredict); hits are then put in (a, b) order by a radix
    sort (two counting sorts, O(L + N))."""
    n = q.shape[0]
    x0, y0 = q[:, 0].min(), q[:, 1].min()
    cx = np.empty(n, np.int64)
    cy = np.empty(n, np.int64)
    for i in range(n):
        cx[i] = math.floor((q[i, 0] - x0) / R)
        cy[i] = math.floor((q[i, 1] - y0) / R)
    ny = cy.max() + 3  # a row of empty cells on each side: no key wraps into the next column
    key = (cx + 1) * ny + (cy + 1)
    order = np.argsort(key, kind="mergesort")
    skey = key[order]
    qs = q[order]  # positions in cell order: each cell's agents are contiguous
    # the occupied cells: [start, end) in the sorted agents
    starts = np.empty(n + 1, np.int64)
    ncell = 0
    for s in range(n):
        if s == 0 or skey[s] != skey[s - 1]:
            starts[ncell] = s
            ncell += 1
    starts[ncell] = n
    cells = skey[starts[:ncell]]
    nbr = np.array([ny - 1, ny, ny + 1, 1])  # next column (y - 1, y, y + 1), and y + 1 in this column
    # candidate count, to size the buffers
    total = 0
    for c in range(ncell):
        m = starts[c + 1] - starts[c]
        total += m * (m - 1) // 2
        for k in nbr:
            o = np.searchsorted(cells, cells[c] + k)
            if o < ncell and cells[o] == cells[c] + k:
                total += m * (starts[o + 1] - starts[o])
    ia = np.empty(total, np.int64)
    ib = np.empty(total, np.int64)
    R2 = R * R * (1.0 + 1e-9)  # a cheap test with a margin; the exact one, ||q_b - q_a|| <= R, below
    h = 0
    for c in range(ncell):
        lo, hi = starts[c], starts[c + 1]
        for k in range(-1, 4):
            if k < 0:  # the cell itself
                o = c
            else:
                o = np.searchsorted(cells, cells[c] + nbr[k])
                if o >= ncell or cells[o] != cells[c] + nbr[k]:
                    continue
            for s in range(lo, hi):
                xs, ys = qs[s, 0], qs[s, 1]
                for t in range(s + 1 if k < 0 else starts[o], starts[o + 1]):
                    ex, ey = qs[t, 0] - xs, qs[t, 1] - ys
                    ia[h] = s
                    ib[h] = t
                    h += ex * ex + ey * ey <= R2
    # exact test, original indices, a < b
    L = 0
    for e in range(h):
        s, t = ia[e], ib[e]
        ex, ey = qs[t, 0] - qs[s, 0], qs[t, 1] - qs[s, 1]
        if math.sqrt(ex * ex + ey * ey) <= R:
            i, j = order[s], order[t]
            ia[L], ib[L] = min(i, j), max(i, j)
            L += 1
    # (a, b) order: a radix sort, a stable counting sort by b, then by a
    b1, a1 = _counting_sort(ib[:L], ia[:L], n)
    a_out, b_out = _counting_sort(a1, b1, n)
    dq = np.empty((L, 2))
    d = np.empty(L)
    for e in range(L):
        i, j = a_out[e], b_out[e]
        dq[e, 0] = q[j, 0] - q[i, 0]
        dq[e, 1] = q[j, 1] - q[i, 1]
        d[e] = math.sqrt(dq[e, 0] * dq[e, 0] + dq[e, 1] * dq[e, 1])  # (np.hypot to within an ulp, 4x cheaper)
    return a_out, b_out, dq, d


def pairs_within(q: np.ndarray, R: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Links of the proximity graph: every pair a < b with ||q_b - q_a|| <= R,
    in lexicographic (a, b) order. q: (N, 2) m; R: m. Returns a, b (L,) intp,
    dq = q_b - q_a (L, 2) m, dist (L,) m."""
    a, b, dq, d = _links(np.ascontiguousarray(q, dtype=float), float(R))
    return a.astype(np.intp, copy=False), b.astype(np.intp, copy=False), dq, d


@_jit
def _disagreement(a: np.ndarray, b: np.ndarray, x: np.ndarray, w: np.ndarray, weighted: bool, n: int) -> np.ndarray:
    d = x.shape[1]
    out = np.zeros((n, d))
    for e in range(a.size):
        i, j = a[e], b[e]
        we = w[e] if weighted else 1.0
        for c in range(d):
            v = we * (x[j, c] - x[i, c])
            out[i, c] += v
            out[j, c] -= v
    return out


def weighted_disagreement(a: np.ndarray, b: np.ndarray, x: np.ndarray, w: np.ndarray | None, n: int) -> np.ndarray:
    """sum_{j in N_i} w_ij (x_j - x_i) for every agent i, one pass over the
    links (a, b): x (N, d); w (L,) per-link weights or None for 1. Returns (N, d)."""
    weights = np.empty(0) if w is None else np.ascontiguousarray(w, dtype=float)
    out: np.ndarray = _disagreement(a, b, np.ascontiguousarray(x, dtype=float), weights, w is not None, n)
    return out


@_jit
def _potential_pass(
    a: np.ndarray,
    b: np.ndarray,
    dq: np.ndarray,
    dist: np.ndarray,
    p: np.ndarray,
    table: np.ndarray,
    n: int,
    eps: float,
    sr: float,
    sra: float,
    src: float,
    sR: float,
    bands: np.ndarray,
    alpha1: float,
    alpha2: float,
    attract: bool,
    align_all: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # The bands in metres, (r, r_a) and (r_c, R): the sigma-norm is increasing in
    # the distance, so a link outside both needs no square root (and the force
    # profiles are 0 at the bands' ends, so the two tests agree wherever it matters).
    r, r_a, r_c, R = bands[0], bands[1], bands[2], bands[3]
    force = np.zeros((n, 2))
    vel = np.zeros((n, 2))
    mask = np.empty(a.size, np.bool_)
    k_rep = math.pi / (sra - sr)
    k_att = math.pi / (sR - src)
    for e in range(a.size):
        i, j = a[e], b[e]
        initial = table[i * n + j]  # j in N_i^0
        mask[e] = initial
        d = dist[e]
        rep = r < d < r_a
        att = attract and initial and r_c < d < R
        if rep or att:
            root = math.sqrt(1.0 + eps * (d * d))  # sqrt(1 + eps ||q_ij||^2)
            s = (root - 1.0) / eps  # ||q_ij||_sigma
            coef = 0.0
            if rep and sr < s < sra:  # phi_a, every neighbour                       Eq. (14a)
                coef = -alpha1 * math.sin(k_rep * (s - sr))
            if att and src < s < sR:  # phi_c, initial links only                    Eq. (14b)
                coef += alpha2 * math.sin(k_att * (s - src))
            # phi(||q_ij||_s) sigma_eps(q_ij), sigma_eps(z) = z / root                 Eq. (15)
            fx, fy = coef / root * dq[e, 0], coef / root * dq[e, 1]
            force[i, 0] += fx
            force[i, 1] += fy
            force[j, 0] -= fx
            force[j, 1] -= fy
        if align_all or initial:  # sum (p_j - p_i) of the sgn term
            vx, vy = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1]
            vel[i, 0] += vx
            vel[i, 1] += vy
            vel[j, 0] -= vx
            vel[j, 1] -= vy
    return force, vel, mask


def potential_pass(
    a: np.ndarray,
    b: np.ndarray,
    dq: np.ndarray,
    dist: np.ndarray,
    p: np.ndarray,
    initial_table: np.ndarray,
    n: int,
    *,
    eps: float,
    bands: tuple[float, float, float, float],
    sigma_bands: tuple[float, float, float, float],
    alpha1: float,
    alpha2: float,
    attract: bool,
    align_all: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The controller's pair terms of Eq. (15) in one pass over the links (a, b).

    dq (L, 2), dist (L,): q_b - q_a and its length, m; p (N, 2): velocities,
    m/s; initial_table: (N * N,) bool, True at a * N + b for the links of G_0;
    bands: (r, r_a, r_c, R), m; sigma_bands: (||r||_s, ||r_a||_s, ||r_c||_s,
    ||R||_s); attract: phi_c on
    the initial links (the paper's controller; False for flocking);
    align_all: the velocity sum over every link (flocking) instead of the
    initial ones. Returns the potential force on each agent (N, 2) m/s^2,
    sum (p_j - p_i) over its aligning links (N, 2) m/s, and the initial-link
    mask (L,) bool.
    """
    sr, sra, src, sR = sigma_bands
    force, vel, mask = _potential_pass(
        a, b, dq, dist, np.ascontiguousarray(p, dtype=float), initial_table, n,
        eps, sr, sra, src, sR, np.array(bands, float), alpha1, alpha2, attract, align_all,
    )  # fmt: skip
    return force, vel, mask


@_jit
def _energy(
    a: np.ndarray,
    b: np.ndarray,
    dist: np.ndarray,
    table: np.ndarray,
    n: int,
    eps: float,
    sr: float,
    sra: float,
    src: float,
    sR: float,
    bands: np.ndarray,
    alpha1: float,
    alpha2: float,
) -> float:
    r, r_a, r_c, R = bands[0], bands[1], bands[2], bands[3]  # (as in _potential_pass)
    La, Lc = sra - sr, sR - src
    Va, Vc = alpha1 * La / math.pi, alpha2 * Lc / math.pi
    V = 0.0
    for e in range(a.size):
        d = dist[e]
        # varphi_a(s) = Va (cos(pi (h - sr) / La) + 1), h = s clipped to [sr, sra]: 2 Va below, 0 above
        if d <= r:
            V += 2.0 * Va
        elif d < r_a:
            s = (math.sqrt(1.0 + eps * d * d) - 1.0) / eps
            V += Va * (math.cos(math.pi * (min(max(s, sr), sra) - sr) / La) + 1.0)
        if d > r_c and table[a[e] * n + b[e]]:  # varphi_c(s) = Vc (1 - cos(pi (h - src) / Lc)): 0 below, 2 Vc above
            if d >= R:
                V += 2.0 * Vc
            else:
                s = (math.sqrt(1.0 + eps * d * d) - 1.0) / eps
                V += Vc * (1.0 - math.cos(math.pi * (min(max(s, src), sR) - src) / Lc))
    return V


def potential_energy(
    a: np.ndarray,
    b: np.ndarray,
    dist: np.ndarray,
    initial_table: np.ndarray,
    n: int,
    *,
    eps: float,
    bands: tuple[float, float, float, float],
    sigma_bands: tuple[float, float, float, float],
    alpha1: float,
    alpha2: float,
) -> float:
    """V(x, x_0) = sum over links of varphi_a, plus varphi_c on the initial
    links (Section 6), one pass; arguments as :func:`potential_pass`."""
    sr, sra, src, sR = sigma_bands
    return float(_energy(a, b, dist, initial_table, n, eps, sr, sra, src, sR, np.array(bands, float), alpha1, alpha2))


@_jit
def _max_link_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    K = q.shape[0]
    out = np.zeros(K)
    for k in range(K):
        m2 = 0.0
        for e in range(a.size):
            ex, ey = q[k, b[e], 0] - q[k, a[e], 0], q[k, b[e], 1] - q[k, a[e], 1]
            m2 = max(m2, ex * ex + ey * ey)
        out[k] = math.sqrt(m2)
    return out


def max_link_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """max_e ||q_b - q_a|| over the links (a, b) at each of K instants:
    q (K, N, 2) m -> (K,) m (0 without links)."""
    out: np.ndarray = _max_link_distance(np.ascontiguousarray(q, dtype=float), a, b)
    return out


@_jit
def _kcf_local(
    x_bar: np.ndarray,
    P: np.ndarray,
    z: np.ndarray,
    rho: np.ndarray,
    detected: np.ndarray,
    dis: np.ndarray,
    degree: np.ndarray,
    eps: float,
    normalised: bool,
    consensus: bool,
) -> tuple[np.ndarray, np.ndarray]:
    n = x_bar.shape[0]
    x_hat, M, Kt = np.empty((n, 4)), np.empty((n, 4, 4)), np.empty((2, 4))
    for i in range(n):
        # S_i^-1 = (H P_i H^T + rho_i I)^-1 by the 2 x 2 adjugate; K_i^T = S_i^-1 H P_i   Eq. (4)
        s00, s01, s11 = P[i, 0, 0] + rho[i], P[i, 0, 1], P[i, 1, 1] + rho[i]
        det = s00 * s11 - s01 * s01
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        on = detected[i] if detected.size else True  # a missed detection: K_i = 0, M_i = P_i
        for c in range(4):
            Kt[0, c] = i00 * P[i, 0, c] + i01 * P[i, 1, c] if on else 0.0
            Kt[1, c] = i01 * P[i, 0, c] + i11 * P[i, 1, c] if on else 0.0
        e0 = z[i, 0] - x_bar[i, 0] if on else 0.0  # the innovation z_i - H x_bar_i
        e1 = z[i, 1] - x_bar[i, 1] if on else 0.0
        for r in range(4):  # M_i = P_i - K_i H P_i, then exactly symmetric
            for c in range(4):
                M[i, r, c] = P[i, r, c] - (P[i, 0, r] * Kt[0, c] + P[i, 1, r] * Kt[1, c])
        for r in range(4):
            for c in range(r + 1, 4):
                v = 0.5 * (M[i, r, c] + M[i, c, r])
                M[i, r, c] = v
                M[i, c, r] = v
        for c in range(4):
            x_hat[i, c] = x_bar[i, c] + e0 * Kt[0, c] + e1 * Kt[1, c]
        if consensus:  # + gamma_i M_i sum_j (x_bar_j - x_bar_i), gamma_i = eps / (1 + ||M_i||_F)   Eq. (3)
            f2 = 0.0
            for r in range(4):
                for c in range(4):
                    f2 += M[i, r, c] * M[i, r, c]
            g = eps / (1.0 + math.sqrt(f2))
            if normalised:
                g /= max(degree[i], 1)
            for c in range(4):
                acc = 0.0
                for r in range(4):
                    acc += dis[i, r] * M[i, r, c]
                x_hat[i, c] += g * acc
    return x_hat, M


def kcf_local_update(
    x_bar: np.ndarray,
    P: np.ndarray,
    z: np.ndarray,
    rho: np.ndarray,
    detected: np.ndarray | None,
    dis: np.ndarray | None,
    degree: np.ndarray,
    eps: float,
    degree_normalised: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """The measurement and consensus update of all N filters in one pass over
    the agents (what :func:`mjtrack.core.estimation.kcf_update` computes with
    numpy): x_bar (N, 4), P (N, 4, 4), z (N, 2), rho (N,); detected (N,) or
    None (all); dis (N, 4) the consensus sums sum_j (x_bar_j - x_bar_i), None
    for no consensus term; degree (N,) the |N_i| that normalise gamma_i.
    Returns x_hat (N, 4), M (N, 4, 4)."""
    f8 = np.ascontiguousarray
    det = np.zeros(0, np.bool_) if detected is None else f8(detected, dtype=np.bool_)
    consensus = dis is not None
    sums = f8(dis, dtype=float) if dis is not None else np.zeros((0, 4))
    out: tuple[np.ndarray, np.ndarray] = _kcf_local(
        f8(x_bar, dtype=float), f8(P, dtype=float), f8(z, dtype=float), f8(rho, dtype=float), det, sums,
        f8(degree, dtype=np.int64), float(eps), bool(degree_normalised), consensus,
    )  # fmt: skip
    return out


@_jit
def _nees(M: np.ndarray, eta: np.ndarray) -> np.ndarray:
    n, d = eta.shape
    out, L, y = np.empty(n), np.empty((d, d)), np.empty(d)
    for p in range(n):
        for r in range(d):  # Cholesky M_p = L L^T (NaN where M_p is not positive definite)
            for c in range(r + 1):
                s = M[p, r, c]
                for k in range(c):
                    s -= L[r, k] * L[c, k]
                if r == c:
                    L[r, r] = math.sqrt(s) if s > 0.0 else math.nan
                else:
                    L[r, c] = s / L[c, c]
        acc = 0.0
        for r in range(d):  # eta^T M^-1 eta = ||L^-1 eta||^2, by forward substitution
            s = eta[p, r]
            for k in range(r):
                s -= L[r, k] * y[k]
            y[r] = s / L[r, r]
            acc += y[r] * y[r]
        out[p] = acc
    return out


def nees(eta: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared eta^T M^-1 eta of every estimate:
    eta (..., d) errors, M (..., d, d) their covariances (symmetric positive
    definite; NaN where one is not). Returns (...). One Cholesky factor and
    one forward substitution per estimate (np.linalg.solve's LU per 4 x 4
    system costs 12x more at N = 1024)."""
    d = eta.shape[-1]
    out: np.ndarray = _nees(
        np.ascontiguousarray(M, dtype=float).reshape(-1, d, d), np.ascontiguousarray(eta, dtype=float).reshape(-1, d)
    )
    return out.reshape(eta.shape[:-1])
