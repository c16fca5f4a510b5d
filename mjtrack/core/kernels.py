"""Compiled kernels for large teams (numba), one pass over the links (or the UAVs) each.

The per-link work of a tick (the neighbour search, the controller's pair
terms, the filter's consensus sums, the energy) is a handful of flops per
link on data gathered from two agents; in numpy each step is one more pass
over L-long temporaries (``take``, ``hypot``, a mask, a ``bincount`` per
column), so a tick costs tens of passes over memory. Here every quantity is
one loop over the links that reads each link once and accumulates into the
agents' rows: near the memory-bandwidth floor (measured in ``python -m
mjtrack.bench --only 12``). The safety filters (``--only 11``) are one
pass per UAV instead: the look-ahead's (:func:`lookahead_filter`) its
at-risk links against its nominal command and, where that breaks a barrier,
against the candidate commands, by branch and bound; the barrier's
(:func:`barrier_filter`) after one pass over the links for their
half-planes, its rows against every candidate at once. lambda_2
(:func:`fiedler`) is a compiled LOBPCG: scipy's spends 0.3 ms of Python an
iteration, several times the iteration's arithmetic at N = 1024.

Why numba: it compiles these loops as written (the equations stay readable,
with the paper's symbols), is a well-kept library with wheels for every
platform numpy has, and measured faster than the alternatives tried here:
``scipy.sparse`` incidence products still need the L-long temporaries
(the pair terms are not linear), and the k-d tree's ``query_pairs`` costs
more than a cell list that emits the links already sorted.

Only teams larger than :data:`~mjtrack.core.network.DENSE_MAX_N` use these
(small teams are faster with the dense numpy path, which has no per-call
set-up); the callers import this module lazily, so small runs never load
numba. Compiled code is cached on disk (``cache=True``): a machine's first
large run compiles the kernels it uses (about 20 s for a 1024-UAV team;
:mod:`.compiling` times it and tells the progress bar), and a process
afterwards pays about 0.6 s to load numba and its first kernels (0.2 s the
import, 0.36 s the first kernel measured; the others load as they are called).

Every kernel has a numpy counterpart (the small-team path of its caller) and
the tests compare the two on random graphs on both sides of the switch.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple, TypeVar, cast

import numba
import numba.core.event
import numpy as np

from . import compiling

__all__ = [
    "pairs_within",
    "pairs_among",
    "moved_beyond",
    "weighted_disagreement",
    "PairTerms",
    "potential_pass",
    "potential_energy",
    "max_link_distance",
    "link_outcomes",
    "kcf_local_update",
    "kcf_time_update",
    "estimate_errors",
    "feedback_error_max",
    "lookahead_filter",
    "barrier_filter",
    "link_exchange",
    "message_disagreement",
    "MessagePass",
    "fiedler",
    "FIEDLER_MAX_BLOCK",
    "LDLFactor",
]

F = TypeVar("F", bound=Callable[..., Any])
_EVERY = np.empty(0, np.bool_)  # (no mask: every agent)
#: The tick a link's chain was "drawn" before it was ever in range (``comms._NEVER``, the same value).
NEVER_TICK = np.iinfo(np.int64).min // 4


class _Compiles(numba.core.event.Listener):
    """Forwards numba's compilations (cache misses) of this module's kernels to
    :mod:`.compiling` (a user's own numba functions are not ours to count)."""

    @staticmethod
    def _ours(event: Any) -> Any:
        d = event.data.get("dispatcher") if isinstance(event.data, dict) else None
        f = getattr(d, "py_func", None)
        return f if getattr(f, "__module__", None) == __name__ else None

    def on_start(self, event: Any) -> None:
        f = self._ours(event)
        if f is not None:
            compiling.started(f.__name__)

    def on_end(self, event: Any) -> None:
        if self._ours(event) is not None:
            compiling.ended()


numba.core.event.register("numba:compile", _Compiles())  # type: ignore[no-untyped-call]


def _jit(f: F) -> F:
    return cast(F, numba.njit(cache=True, nogil=True)(f))


def _jit_ieee(f: F) -> F:
    """:func:`_jit` with IEEE division (``error_model="numpy"``: x / 0 is inf or
    nan, not ZeroDivisionError). Python's check of every divisor is a branch
    that keeps a loop from vectorising; a kernel compiled so divides only by
    what cannot be zero."""
    return cast(F, numba.njit(cache=True, nogil=True, error_model="numpy")(f))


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
def _links(q: np.ndarray, R: float, alive: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every pair a < b with ||q_b - q_a|| <= R, sorted by (a, b) (only
    between agents marked in ``alive``, unless it is empty).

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
    every = alive.size == 0
    for e in range(h):
        s, t = ia[e], ib[e]
        ex, ey = qs[t, 0] - qs[s, 0], qs[t, 1] - qs[s, 1]
        i, j = order[s], order[t]
        if math.sqrt(ex * ex + ey * ey) <= R and (every or (alive[i] and alive[j])):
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


def pairs_within(
    q: np.ndarray, R: float, alive: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Links of the proximity graph: every pair a < b with ||q_b - q_a|| <= R,
    in lexicographic (a, b) order. q: (N, 2) m; R: m; alive: (N,) bool, only
    the pairs of agents marked (None: all). Returns a, b (L,) intp, dq = q_b -
    q_a (L, 2) m, dist (L,) m."""
    live = _EVERY if alive is None else np.ascontiguousarray(alive, dtype=np.bool_)
    a, b, dq, d = _links(np.ascontiguousarray(q, dtype=float), float(R), live)
    return a.astype(np.intp, copy=False), b.astype(np.intp, copy=False), dq, d


@_jit
def _moved_beyond(q: np.ndarray, q0: np.ndarray, limit2: float) -> bool:
    """Whether any agent is more than sqrt(limit2) from where it was (q0), or not finite."""
    for i in range(q.shape[0]):
        ex, ey = q[i, 0] - q0[i, 0], q[i, 1] - q0[i, 1]
        if not ex * ex + ey * ey <= limit2:
            return True
    return False


@_jit
def _pairs_of(
    ca: np.ndarray, cb: np.ndarray, q: np.ndarray, R: float, alive: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The candidate pairs (ca, cb) (a < b, in (a, b) order) that are links
    now: ||q_b - q_a|| <= R (and both marked in ``alive``, unless it is
    empty), with their q_b - q_a and length; :func:`_links`' exact test and
    arithmetic, so the same links and numbers."""
    K = ca.size
    a, b, dq, d = np.empty(K, np.int64), np.empty(K, np.int64), np.empty((K, 2)), np.empty(K)
    every = alive.size == 0
    L = 0
    for e in range(K):  # (branch-free: every candidate is written, the output advances on a link)
        i, j = ca[e], cb[e]
        ex, ey = q[j, 0] - q[i, 0], q[j, 1] - q[i, 1]
        r = math.sqrt(ex * ex + ey * ey)
        a[L], b[L], dq[L, 0], dq[L, 1], d[L] = i, j, ex, ey, r
        L += (r <= R) & (every or (alive[i] & alive[j]))
    return a[:L], b[:L], dq[:L], d[:L]


def pairs_among(
    ca: np.ndarray, cb: np.ndarray, q: np.ndarray, R: float, alive: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`pairs_within` over candidate pairs (ca, cb) only (intp, a < b, in
    (a, b) order, e.g. the pairs within R + skin some ticks ago): the same
    outputs wherever every link is a candidate."""
    live = _EVERY if alive is None else np.ascontiguousarray(alive, dtype=np.bool_)
    a, b, dq, d = _pairs_of(ca, cb, np.ascontiguousarray(q, dtype=float), float(R), live)
    return a.astype(np.intp, copy=False), b.astype(np.intp, copy=False), dq, d


def moved_beyond(q: np.ndarray, q0: np.ndarray, distance: float) -> bool:
    """Whether any row of q (N, 2) is more than ``distance`` from q0's, or not finite."""
    return bool(_moved_beyond(np.ascontiguousarray(q, dtype=float), q0, float(distance) ** 2))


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


class PairTerms(NamedTuple):
    """The parameters of the controller's pair terms of Eq. (15), as the
    compiled passes take them (:func:`potential_pass`, :class:`MessagePass`).

    eps: the sigma-norm's epsilon; bands: (r, r_a, r_c, R), m; sigma_bands:
    (||r||_s, ||r_a||_s, ||r_c||_s, ||R||_s); alpha1, alpha2: the gains of
    phi_a and phi_c; attract: phi_c on the initial links (the paper's
    controller; False for flocking); align_all: the velocity sum over every
    link or message (flocking) instead of the initial ones.
    """

    eps: float
    bands: tuple[float, float, float, float]
    sigma_bands: tuple[float, float, float, float]
    alpha1: float
    alpha2: float
    attract: bool
    align_all: bool


def potential_pass(
    a: np.ndarray,
    b: np.ndarray,
    dq: np.ndarray,
    dist: np.ndarray,
    p: np.ndarray,
    initial_table: np.ndarray,
    n: int,
    terms: PairTerms,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The controller's pair terms of Eq. (15) in one pass over the links (a, b).

    dq (L, 2), dist (L,): q_b - q_a and its length, m; p (N, 2): velocities,
    m/s; initial_table: (N * N,) bool, True at a * N + b for the links of G_0;
    terms: :class:`PairTerms`. Returns the potential force on each agent (N,
    2) m/s^2, sum (p_j - p_i) over its aligning links (N, 2) m/s, and the
    initial-link mask (L,) bool.
    """
    eps, bands, (sr, sra, src, sR), alpha1, alpha2, attract, align_all = terms
    force, vel, mask = _potential_pass(
        a, b, dq, dist, np.ascontiguousarray(p, dtype=float), initial_table, n,
        eps, sr, sra, src, sR, np.array(bands, float), alpha1, alpha2, attract, align_all,
    )  # fmt: skip
    return force, vel, mask


@_jit
def _message_pass(
    i_: np.ndarray,
    j_: np.ndarray,
    x: np.ndarray,
    q: np.ndarray,
    p: np.ndarray,
    table: np.ndarray,
    n: int,
    fp: np.ndarray,
    attract: bool,
    align_all: bool,
) -> tuple[np.ndarray, np.ndarray]:
    eps, sr, sra, src, sR, alpha1, alpha2 = fp[0], fp[1], fp[2], fp[3], fp[4], fp[5], fp[6]
    # The bands in metres, squared (as _potential_pass: the sigma-norm increases with the distance, so a
    # message outside both needs no square root, and the profiles are 0 at the bands' ends)
    r2, ra2, rc2, R2 = fp[7] * fp[7], fp[8] * fp[8], fp[9] * fp[9], fp[10] * fp[10]
    k_rep = math.pi / (sra - sr)
    k_att = math.pi / (sR - src)
    force = np.zeros((n, 2))
    vel = np.zeros((n, 2))
    need_table = attract or not align_all
    for e in range(i_.size):
        i, j = i_[e], j_[e]
        dx, dy = x[e, 0] - q[i, 0], x[e, 1] - q[i, 1]  # q_ij as UAV i knows it
        d2 = dx * dx + dy * dy
        initial = need_table and table[i * n + j]  # j in N_i^0
        rep = r2 < d2 < ra2
        att = attract and initial and rc2 < d2 < R2
        if rep or att:
            root = math.sqrt(1.0 + eps * d2)
            s = (root - 1.0) / eps  # ||q_ij||_sigma
            coef = 0.0
            if rep and sr < s < sra:  # phi_a, every neighbour                              Eq. (14a)
                coef = -alpha1 * math.sin(k_rep * (s - sr))
            if att and src < s < sR:  # phi_c, initial links only (the paper's controller)    Eq. (14b)
                coef += alpha2 * math.sin(k_att * (s - src))
            c = coef / root  # phi sigma_eps(q_ij) = coef q_ij / root                         Eq. (15)
            force[i, 0] += c * dx
            force[i, 1] += c * dy
        if align_all or initial:  # sum (p_j - p_i) of the sgn term
            vel[i, 0] += x[e, 2] - p[i, 0]
            vel[i, 1] += x[e, 3] - p[i, 1]
    return force, vel


class MessagePass:
    """The controller's neighbour terms of Eq. (15) from the state messages
    received (:class:`.comms.Inbox`), one pass over them: what
    ``PotentialController._neighbour_terms`` computes in numpy. The
    parameters are bound once (the controller calls it every tick, and at
    N = 4 packing them would cost as much as the pass).

    initial_table: (N * N,) bool, True at i * N + j for the links of G_0;
    n: N; terms: :class:`PairTerms`.
    """

    def __init__(self, initial_table: np.ndarray, n: int, terms: PairTerms):
        fp = np.array([terms.eps, *terms.sigma_bands, terms.alpha1, terms.alpha2, *terms.bands], float)
        self._args = (initial_table, n, fp, terms.attract, terms.align_all)

    def __call__(
        self, i: np.ndarray, j: np.ndarray, x: np.ndarray, q: np.ndarray, p: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """i, j: (E,) receivers and senders; x: (E, 4) the messages [q_j, p_j]
        as UAV i knows them (m, m/s); q, p: (N, 2) the receivers' own positions
        (m) and velocities (m/s). Returns the potential force on each receiver
        (N, 2) m/s^2 and sum (p_j - p_i) (N, 2) m/s."""
        force, vel = _message_pass(
            i, j, np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(q, dtype=float),
            np.ascontiguousarray(p, dtype=float), *self._args,
        )  # fmt: skip
        return force, vel


@_jit
def _message_disagreement(i_: np.ndarray, x: np.ndarray, x_bar: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    d = x_bar.shape[1]
    dis = np.zeros((n, d))
    degree = np.zeros(n, np.int64)
    for e in range(i_.size):  # (in entry order: the sums of the numpy path's bincount, to the bit)
        i = i_[e]
        degree[i] += 1
        for c in range(d):
            dis[i, c] += x[e, c] - x_bar[i, c]
    return dis, degree


def message_disagreement(i: np.ndarray, x: np.ndarray, x_bar: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The consensus sums of Eq. (3) over the estimate messages received
    (:class:`.comms.Inbox`), one pass: sum over i's messages of (x_j - x_bar_i)
    (N, d) and each receiver's message count (N,) int64. i: (E,) receivers;
    x: (E, d) the messages (x_bar_j as received); x_bar: (N, d) the receivers'
    own priors. What ``Inbox.sum`` of the differences and ``Inbox.degree`` give."""
    out: tuple[np.ndarray, np.ndarray] = _message_disagreement(
        i, np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(x_bar, dtype=float), n
    )
    return out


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
def _max_link_distance(
    q: np.ndarray, a: np.ndarray, b: np.ndarray, alive: np.ndarray, R: float
) -> tuple[np.ndarray, np.ndarray]:
    K = q.shape[0]
    every = alive.size == 0
    out = np.zeros(K)
    beyond = np.zeros(K, np.intp)
    for k in range(K):
        m2 = 0.0
        for e in range(a.size):
            if every or (alive[k, a[e]] and alive[k, b[e]]):
                ex, ey = q[k, b[e], 0] - q[k, a[e], 0], q[k, b[e], 1] - q[k, a[e], 1]
                d2 = ex * ex + ey * ey
                m2 = max(m2, d2)
                if d2 > 0.5 * R * R and math.sqrt(d2) > R:  # (the length decides, as for the longest: to the bit)
                    beyond[k] += 1
        out[k] = math.sqrt(m2)
    return out, beyond


def max_link_distance(
    q: np.ndarray, a: np.ndarray, b: np.ndarray, alive: np.ndarray | None = None, R: float = math.inf
) -> tuple[np.ndarray, np.ndarray]:
    """max_e ||q_b - q_a|| over the links (a, b) at each of K instants, and how
    many are longer than R: q (K, N, 2) m -> (K,) m (0 without links), (K,)
    counts; alive: (K, N) bool, only the links whose two agents are marked at
    that instant (None: every link)."""
    live = np.empty((0, 0), np.bool_) if alive is None else np.ascontiguousarray(alive, dtype=np.bool_)
    out: tuple[np.ndarray, np.ndarray] = _max_link_distance(np.ascontiguousarray(q, dtype=float), a, b, live, R)
    return out


@_jit
def _link_outcomes(
    delivered: np.ndarray, edge_age: np.ndarray, links: np.ndarray, per_link: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    K = links.size
    ratio, age = np.empty(K), np.empty(K)
    total = 0
    for k in range(K):
        total += links[k]
    link_delivered = np.empty(total if per_link else 0, np.int64)  # (int64, as the log reader gives u4 fields)
    link_age = np.empty(total if per_link else 0)
    e0 = o = 0
    for k in range(K):
        L = links[k]
        got, used, s = 0, 0, 0.0
        for e in range(e0, e0 + 2 * L):
            got += delivered[e]
            v = edge_age[e]
            if v == v:
                used += 1
                s += v
        ratio[k] = got / (2.0 * L) if L else np.nan
        age[k] = s / used if used else np.nan
        if per_link:
            for m in range(L):
                link_delivered[o + m] = delivered[e0 + m] + delivered[e0 + L + m]
                x, y = edge_age[e0 + m], edge_age[e0 + L + m]
                link_age[o + m] = np.nan if (x != x or y != y) else max(x, y)
        e0 += 2 * L
        o += L
    return ratio, age, link_delivered, link_age


def link_outcomes(
    delivered: np.ndarray, edge_age: np.ndarray, links: np.ndarray, per_link: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The network's records of K ticks in one pass: delivered (sum 2 L_k,)
    bool and edge_age (sum 2 L_k,) ticks (NaN: no message used) are the
    ticks' :class:`.comms.Exchange` fields one after the other, tick k's
    2 L_k directed links its L_k links (a <- b) then the same reversed;
    links: (K,) L_k. Returns per tick the delivery ratio (packets delivered /
    2 L_k) and the mean age of the messages used (both NaN where none), and,
    with ``per_link``, per link (sum L_k,) the packets delivered of its two
    (int64, 0-2) and the older of its two messages' ages (NaN where either
    end used none)."""
    out: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] = _link_outcomes(
        np.ascontiguousarray(delivered, dtype=np.bool_), np.ascontiguousarray(edge_age, dtype=float),
        np.ascontiguousarray(links, dtype=np.int64), per_link,
    )  # fmt: skip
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
def _kcf_predict(x_hat: np.ndarray, M: np.ndarray, A: np.ndarray, BQBt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = x_hat.shape[0]
    x_bar, P, AM = np.empty((n, 4)), np.empty((n, 4, 4)), np.empty((4, 4))
    for i in range(n):
        for r in range(4):  # x_bar_i = A x_hat_i, and A M_i
            x_bar[i, r] = A[r, 0] * x_hat[i, 0] + A[r, 1] * x_hat[i, 1] + A[r, 2] * x_hat[i, 2] + A[r, 3] * x_hat[i, 3]
            for c in range(4):
                AM[r, c] = A[r, 0] * M[i, 0, c] + A[r, 1] * M[i, 1, c] + A[r, 2] * M[i, 2, c] + A[r, 3] * M[i, 3, c]
        for r in range(4):  # P_i = (A M_i) A^T + B Q B^T, its upper triangle mirrored (exactly symmetric)
            for c in range(r, 4):
                v = BQBt[r, c] + AM[r, 0] * A[c, 0] + AM[r, 1] * A[c, 1] + AM[r, 2] * A[c, 2] + AM[r, 3] * A[c, 3]
                P[i, r, c] = v
                P[i, c, r] = v
    return x_bar, P


def kcf_time_update(x_hat: np.ndarray, M: np.ndarray, A: np.ndarray, BQBt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The time update of all N filters (Eq. 5) in one pass over the agents
    (what :func:`mjtrack.core.estimation.kcf_predict` computes with numpy, to
    round-off): x_hat (N, 4), M (N, 4, 4), A (4, 4), BQBt (4, 4) = B Q B^T.
    Returns x_bar = A x_hat (N, 4) and P = A M A^T + B Q B^T (N, 4, 4), exactly
    symmetric."""
    f8 = np.ascontiguousarray
    out: tuple[np.ndarray, np.ndarray] = _kcf_predict(
        f8(x_hat, dtype=float), f8(M, dtype=float), f8(A, dtype=float), f8(BQBt, dtype=float)
    )
    return out


def _jit_inline(f: F) -> F:
    """A helper of a kernel, compiled into its callers (a call costs more than its work)."""
    return cast(F, numba.njit(cache=True, nogil=True, inline="always")(f))


@_jit_inline
def _nees4(M: np.ndarray, e0: float, e1: float, e2: float, e3: float) -> float:
    """eta^T M^-1 eta of one estimate, M (4, 4): the Cholesky factor M = L L^T written
    out (NaN where M is not positive definite), then ||L^-1 eta||^2 by forward
    substitution (np.linalg.solve's LU per 4 x 4 system cost 12x more at N = 1024)."""
    nan = math.nan
    s = M[0, 0]
    l00 = math.sqrt(s) if s > 0.0 else nan
    l10, l20, l30 = M[1, 0] / l00, M[2, 0] / l00, M[3, 0] / l00
    s = M[1, 1] - l10 * l10
    l11 = math.sqrt(s) if s > 0.0 else nan
    l21, l31 = (M[2, 1] - l20 * l10) / l11, (M[3, 1] - l30 * l10) / l11
    s = M[2, 2] - l20 * l20 - l21 * l21
    l22 = math.sqrt(s) if s > 0.0 else nan
    l32 = (M[3, 2] - l30 * l20 - l31 * l21) / l22
    s = M[3, 3] - l30 * l30 - l31 * l31 - l32 * l32
    l33 = math.sqrt(s) if s > 0.0 else nan
    y0 = e0 / l00
    y1 = (e1 - l10 * y0) / l11
    y2 = (e2 - l20 * y0 - l21 * y1) / l22
    y3 = (e3 - l30 * y0 - l31 * y1 - l32 * y2) / l33
    out: float = y0 * y0 + y1 * y1 + y2 * y2 + y3 * y3
    return out


@_jit
def _estimate_errors(x_hat: np.ndarray, M: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    K, n = x_hat.shape[0], x_hat.shape[1]
    err, state, nees_ = np.empty((K, n)), np.empty((K, n)), np.empty((K, n))
    for k in range(K):
        for p in range(n):
            e0, e1 = x_hat[k, p, 0] - target[k, 0], x_hat[k, p, 1] - target[k, 1]
            e2, e3 = x_hat[k, p, 2] - target[k, 2], x_hat[k, p, 3] - target[k, 3]
            # the numpy path's nested hypot to round-off, as square roots (hypot's scaling cost 3x more)
            # where the squares cannot overflow (a diverged filter's 1e170 m errors stay finite)
            ep, ev = e0 * e0 + e1 * e1, e2 * e2 + e3 * e3
            if ep + ev < 1e300:
                err[k, p], state[k, p] = math.sqrt(ep), math.sqrt(ep + ev)
            else:
                err[k, p] = math.hypot(e0, e1)
                state[k, p] = math.hypot(err[k, p], math.hypot(e2, e3))
            nees_[k, p] = _nees4(M[k, p], e0, e1, e2, e3)
    return err, state, nees_


def estimate_errors(x_hat: np.ndarray, M: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The per-estimate errors of :func:`mjtrack.core.metrics.estimate_series`
    in one pass: x_hat (K, N, 4) estimates, M (K, N, 4, 4) their covariances,
    target (K, 4) the true states. Returns (K, N) each: the position error
    ||q_hat - q_x|| (m), the full-state error (m, m/s) and the NEES (NaN where
    M is not positive definite), the numpy path's numbers."""
    f8 = np.ascontiguousarray
    out: tuple[np.ndarray, np.ndarray, np.ndarray] = _estimate_errors(
        f8(x_hat, dtype=float), f8(M, dtype=float), f8(target, dtype=float)
    )
    return out


@_jit
def _feedback_error_max(x_hat: np.ndarray, target: np.ndarray, c1: float, c2: float, alive: np.ndarray) -> np.ndarray:
    K, n = x_hat.shape[0], x_hat.shape[1]
    every = alive.size == 0
    out = np.empty(K)
    for k in range(K):
        m, seen, nan = -math.inf, False, False
        for p in range(n):
            if every or alive[k, p]:
                dx = c1 * (target[k, 0] - x_hat[k, p, 0]) + c2 * (target[k, 2] - x_hat[k, p, 2])
                dy = c1 * (target[k, 1] - x_hat[k, p, 1]) + c2 * (target[k, 3] - x_hat[k, p, 3])
                v2 = dx * dx + dy * dy  # (hypot's scaling only where the square could overflow)
                v = math.sqrt(v2) if v2 < 1e300 else math.hypot(dx, dy)
                seen = True
                if v != v:
                    nan = True
                elif v > m:
                    m = v
        out[k] = math.nan if nan or not seen else m
    return out


def feedback_error_max(
    x_hat: np.ndarray, target: np.ndarray, c1: float, c2: float, alive: np.ndarray | None = None
) -> np.ndarray:
    """:func:`mjtrack.core.guarantees.feedback_error_max` in one pass: x_hat (K, N, 4),
    target (K, 4), alive (K, N) bool or None (all) -> (K,), the numpy path's numbers
    (NaN at a tick with no UAV alive, or where one's error is NaN, as max gives)."""
    f8 = np.ascontiguousarray
    live = np.empty((0, 0), np.bool_) if alive is None else f8(alive, dtype=np.bool_)
    out: np.ndarray = _feedback_error_max(f8(x_hat, dtype=float), f8(target, dtype=float), c1, c2, live)
    return out


@_jit_inline
def _sqrt_exceeds(x2: float, bound: float) -> bool:
    """sqrt(x2) > bound as computed in floating point, mostly without the root:
    it is correctly rounded and monotone, so a square 1e-12 (relative) away from
    bound^2 decides the test; only the rare ones closer take the root."""
    if bound < 0.0:
        return True
    b2 = bound * bound
    if x2 > b2 * (1.0 + 1e-12):
        return True
    if x2 < b2 * (1.0 - 1e-12):
        return False
    return math.sqrt(x2) > bound


@_jit_inline
def _own_path(
    x: float, y: float, v: float, ct: float, st: float, a: float, ch: float, sh: float, dt: float, v_lo: float,
    v_hi: float, dx: float, dy: float, zx: np.ndarray, zy: np.ndarray,
) -> None:  # fmt: skip
    """One UAV's predicted positions under a constant (a, w) into zx, zy (S,), m:
    :meth:`.LookaheadFilter._own_paths` operation for operation (the same rounding).
    (x, y, v): its position and speed now; (ct, st): cos and sin of its
    heading; (ch, sh): of half a step's turn, w dt / 2; (dx, dy): its drift."""
    h = 0.5 * dt
    tc, ts = ch * ch - sh * sh, 2.0 * sh * ch
    hx, hy = ct * ch - st * sh, ct * sh + st * ch
    for s in range(zx.size):
        v_next = min(max(v + a * dt, v_lo), v_hi)
        step = h * (v + v_next)
        x = x + step * hx
        y = y + step * hy
        ts_ = dt * (s + 1.0)  # (the sample's time, s)
        zx[s], zy[s] = x + ts_ * dx, y + ts_ * dy
        v, hx, hy = v_next, hx * tc - hy * ts, hx * ts + hy * tc


@_jit_inline
def _shortfall(
    zx: np.ndarray, zy: np.ndarray, ox: np.ndarray, oy: np.ndarray, j: int, link_steps: int, d0: float, initial: bool,
    r_safe: float, R_safe: float,
) -> float:  # fmt: skip
    """The largest barrier shortfall (m) of one UAV-side link over the samples:
    own path (zx, zy) (S,) against the neighbour's straight line, row k of
    (ox, oy) (N, S); :meth:`.LookaheadFilter._violation` for one entry."""
    ex, ey = zx[0] - ox[j, 0], zy[0] - oy[j, 0]
    closest = far2 = ex * ex + ey * ey
    for s in range(1, zx.size):
        ex, ey = zx[s] - ox[j, s], zy[s] - oy[j, s]
        d2 = ex * ex + ey * ey
        closest = d2 if d2 < closest else closest
        if s < link_steps:
            far2 = d2 if d2 > far2 else far2
    # the roots only where a barrier may be broken (see _sqrt_exceeds)
    v = 0.0
    r_k = min(r_safe, d0)
    if not _sqrt_exceeds(closest, r_k):
        v = max(r_k - math.sqrt(closest), 0.0)
    if initial:
        R_k = max(R_safe, d0)
        if _sqrt_exceeds(far2, R_k):
            v = max(v, math.sqrt(far2) - R_k)
    return v


@_jit
def _lookahead(
    q: np.ndarray, p: np.ndarray, speed: np.ndarray, theta: np.ndarray, cmd_a: np.ndarray,
    cmd_w: np.ndarray,
    ga: np.ndarray, gb: np.ndarray, dq: np.ndarray, dist: np.ndarray, initial: np.ndarray,
    a_set: np.ndarray, w_set: np.ndarray, scale_a: float, scale_w: float,
    r_safe: float, R_safe: float, v_lo: float, v_hi: float, dt: float, steps: int, link_steps: int,
    H: float, H_link: float, close2: float, stretch: float, weight: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:  # fmt: skip
    n, L = q.shape[0], ga.size
    n_a, n_w = a_set.size, w_set.size
    C = n_a * n_w  # candidate c = (a_set[c // n_w], w_set[c % n_w]), LookaheadFilter.cand_a and cand_w
    # 1. the screen, one pass over the links; the at-risk ones listed in link order
    keep = np.empty(L, np.int64)
    # the stretch test on squares (see _sqrt_exceeds): beyond stretch2hi surely, below stretch2lo surely not
    stretch2hi = stretch * stretch * (1.0 + 1e-12) if stretch >= 0.0 else -1.0
    stretch2lo = stretch * stretch * (1.0 - 1e-12) if stretch >= 0.0 else -1.0
    deg = np.zeros(n + 1, np.int64)
    K = 0
    for e in range(L):
        i, j = ga[e], gb[e]
        dqx, dqy = dq[e, 0], dq[e, 1]
        dvx, dvy = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1]
        dot = dqx * dvx + dqy * dvy
        vv = max(dvx * dvx + dvy * dvy, 1e-12)
        t_star = -dot / vv  # the closest approach, clipped to the horizon
        t_star = min(t_star if t_star > 0.0 else 0.0, H)
        cx, cy = dqx + t_star * dvx, dqy + t_star * dvy
        fx, fy = dqx + H_link * dvx, dqy + H_link * dvy
        f2 = fx * fx + fy * fy
        risky = (cx * cx + cy * cy < close2) | (initial[e] & ((dist[e] > stretch) | (f2 > stretch2hi)))
        if not risky and initial[e] and f2 >= stretch2lo:  # (rare: within 1e-12 of the bound)
            risky = _sqrt_exceeds(f2, stretch)
        keep[K] = e  # (branch-free: the at-risk links come in no pattern a predictor could learn)
        K += risky
    for k in range(K):  # each UAV's at-risk links (counted here, not above: one chain through memory less there)
        deg[ga[keep[k]] + 1] += 1
        deg[gb[keep[k]] + 1] += 1
    a_out, w_out = cmd_a.copy(), cmd_w.copy()
    active, unresolved = np.zeros(n, np.bool_), np.zeros(n, np.bool_)
    if K == 0:
        return a_out, w_out, active, unresolved, False
    # 2. each at-risk link from both ends, grouped by UAV: first the links where it is a, then
    # where it is b, each in link order (the order in which the numpy path sums them)
    for i in range(n):
        deg[i + 1] += deg[i]
    fill = deg[:n].copy()
    nbr = np.empty(2 * K, np.int64)
    side_link = np.empty(2 * K, np.int64)
    for end in range(2):
        for k in range(K):
            e = keep[k]
            i, j = (ga[e], gb[e]) if end == 0 else (gb[e], ga[e])
            nbr[fill[i]], side_link[fill[i]] = j, e
            fill[i] += 1
    max_deg = 0
    for i in range(n):
        max_deg = max(max_deg, deg[i + 1] - deg[i])
    # the straight lines q_j + t p_j that each UAV's neighbours expect of it, once per UAV (not per link end)
    ox, oy = np.empty((n, steps)), np.empty((n, steps))
    for j in range(n):
        if deg[j + 1] > deg[j]:
            for s in range(steps):
                ts_ = dt * (s + 1.0)
                ox[j, s] = q[j, 0] + ts_ * p[j, 0]
                oy[j, s] = q[j, 1] + ts_ * p[j, 1]
    zx, zy = np.empty(steps), np.empty(steps)
    h = 0.5 * dt
    # The candidates share their parts: the speed's steps h (v_s + v_s+1) depend on a only, the
    # heading's on w only (the same numbers as each candidate's own recurrence): n_a + n_w, not C, of each.
    w_ch, w_sh = np.cos(h * w_set), np.sin(h * w_set)
    w_tc, w_ts = w_ch * w_ch - w_sh * w_sh, 2.0 * w_sh * w_ch
    a_step = np.empty((n_a, steps))
    w_hx, w_hy = np.empty((n_w, steps)), np.empty((n_w, steps))
    a_gap, w_gap, gap = np.empty(n_a), np.empty(n_w), np.empty(C)  # distances from nominal
    order = np.empty(C, np.int64)
    nv, perm = np.empty(max_deg), np.empty(max_deg, np.int64)  # the nominal's shortfall per link, the trial order
    cx_, cy_ = np.empty((C, steps)), np.empty((C, steps))  # each candidate's path
    cv, part, done = (
        np.empty((C, max_deg)),
        np.empty(C),
        np.empty(C, np.int64),
    )  # its shortfalls, their sum, links tried
    any_bad = False
    # 3. per UAV with an at-risk link: its nominal command, then (if that breaks a barrier) the candidates
    for i in range(n):
        lo, m = deg[i], deg[i + 1] - deg[i]
        if m == 0:
            continue
        ct, st = math.cos(theta[i]), math.sin(theta[i])
        ch, sh = math.cos(h * cmd_w[i]), math.sin(h * cmd_w[i])
        # its drift, ground minus air velocity (LookaheadFilter.drift's operations), only where a link is at risk
        dx, dy = p[i, 0] - speed[i] * ct, p[i, 1] - speed[i] * st
        _own_path(q[i, 0], q[i, 1], speed[i], ct, st, cmd_a[i], ch, sh, dt, v_lo, v_hi, dx, dy, zx, zy)
        bad = 0.0
        for k in range(m):
            e = side_link[lo + k]
            nv[k] = _shortfall(zx, zy, ox, oy, nbr[lo + k], link_steps, dist[e], initial[e], r_safe, R_safe)
            bad += nv[k]
        if not bad > 0.0:
            continue
        any_bad = True
        for ia in range(n_a):
            v = speed[i]
            for s in range(steps):
                v_next = min(max(v + a_set[ia] * dt, v_lo), v_hi)
                a_step[ia, s] = h * (v + v_next)
                v = v_next
        for iw in range(n_w):
            hx, hy = ct * w_ch[iw] - st * w_sh[iw], ct * w_sh[iw] + st * w_ch[iw]
            for s in range(steps):
                w_hx[iw, s], w_hy[iw, s] = hx, hy
                hx, hy = hx * w_tc[iw] - hy * w_ts[iw], hx * w_ts[iw] + hy * w_tc[iw]
        # argmin over c of total_c * 100 + gap_c (first index on ties), by branch and bound: the
        # candidates in order of gap_c, the distance from nominal (a lower bound of the score, as
        # total_c >= 0), and a candidate dropped as soon as its running total can no longer win
        # (a sum of shortfalls >= 0 only grows, and rounding is monotone: the bound is exact).
        for ia in range(n_a):
            a_gap[ia] = abs(a_set[ia] - cmd_a[i]) / scale_a
        for iw in range(n_w):
            w_gap[iw] = abs(w_set[iw] - cmd_w[i]) / scale_w
        for c in range(C):
            gap[c] = a_gap[c // n_w] + w_gap[c % n_w]
            o = c
            while o > 0 and gap[order[o - 1]] > gap[c]:  # insertion sort, stable: ties keep index order
                order[o] = order[o - 1]
                o -= 1
            order[o] = c
        # The links tried worst first (by the nominal's shortfall: a candidate near nominal most likely
        # fails there too); the sums that decide stay in link order (the per-link shortfalls are kept).
        for k in range(m):
            t = k
            while t > 0 and nv[perm[t - 1]] < nv[k]:
                perm[t] = perm[t - 1]
                t -= 1
            perm[t] = k
        # Phase 1, in order of gap: each candidate's links until the first broken barrier, up to the first
        # candidate that breaks none (total 0: the winner unless one nearer nominal has a smaller total).
        best_score, best_c, best_total = math.inf, -1, math.inf
        n_tried = 0
        for o in range(C):
            c = order[o]
            ia, iw = c // n_w, c % n_w
            x, y = q[i, 0], q[i, 1]
            for s in range(steps):
                x = x + a_step[ia, s] * w_hx[iw, s]
                y = y + a_step[ia, s] * w_hy[iw, s]
                ts_ = dt * (s + 1.0)  # (the sample's time, s)
                cx_[c, s], cy_[c, s] = x + ts_ * dx, y + ts_ * dy
            n_tried = o + 1
            part[c], done[c] = 0.0, m
            for t in range(m):
                k = perm[t]
                e = side_link[lo + k]
                v = _shortfall(cx_[c], cy_[c], ox, oy, nbr[lo + k], link_steps, dist[e], initial[e], r_safe, R_safe)
                cv[c, k] = v
                part[c] += v
                if v > 0.0:
                    done[c] = t + 1
                    break
            if part[c] == 0.0:
                best_score, best_c, best_total = gap[c], c, 0.0
                break
        unresolved[i] = best_c < 0  # (phase 1 tried every candidate: none clears every barrier)
        # Phase 2: the candidates tried before it, by branch and bound. A running sum over the links in
        # another order than the deciding one may round differently: one drops out only when its bound
        # beats the best by 1e-12 (relative), far beyond rounding, and the winner's score is its exact one.
        for o in range(n_tried):
            c = order[o]
            if c == best_c:
                continue
            if gap[c] > best_score or (gap[c] == best_score and c > best_c):
                break  # every later candidate is as far or farther
            lost = part[c] * weight + gap[c] > best_score * (1.0 + 1e-12)
            t = done[c]
            while not lost and t < m:
                k = perm[t]
                e = side_link[lo + k]
                v = _shortfall(cx_[c], cy_[c], ox, oy, nbr[lo + k], link_steps, dist[e], initial[e], r_safe, R_safe)
                cv[c, k] = v
                part[c] += v
                lost = part[c] * weight + gap[c] > best_score * (1.0 + 1e-12)
                t += 1
            if lost:
                continue
            total = 0.0
            for k in range(m):  # in link order, as the numpy path sums
                total += cv[c, k]
            score = total * weight + gap[c]
            if score < best_score or (score == best_score and c < best_c):
                best_score, best_c, best_total = score, c, total
        if best_total < bad:
            a_out[i], w_out[i] = a_set[best_c // n_w], w_set[best_c % n_w]
            active[i] = True
    return a_out, w_out, active, unresolved, any_bad


def lookahead_filter(
    q: np.ndarray,
    p: np.ndarray,
    speed: np.ndarray,
    theta: np.ndarray,
    cmd_a: np.ndarray,
    cmd_w: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    dq: np.ndarray,
    dist: np.ndarray,
    initial: np.ndarray,
    *,
    a_set: np.ndarray,
    w_set: np.ndarray,
    scale: tuple[float, float],
    r_safe: float,
    R_safe: float,
    speed_limits: tuple[float, float],
    dt: float,
    steps: int,
    link_steps: int,
    H: float,
    H_link: float,
    close2: float,
    stretch: float,
    weight: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """The look-ahead barrier filter (:class:`.LookaheadFilter`) in one pass per
    UAV: the screen over the links (a, b), then each UAV's at-risk links
    against its nominal command and, where that breaks a barrier, against the
    candidates, every a of a_set with every w of w_set (in that order, a
    major), by branch and bound.

    q, p: (N, 2) m, m/s; speed, theta: (N,) m/s, rad (air-relative; the
    drift p - speed (cos theta, sin theta) is taken per UAV where a link is
    at risk, not for the whole team first); cmd_a, cmd_w: (N,) the
    nominal command, m/s^2, rad/s; dq (L, 2), dist (L,): q_b - q_a and its
    length, m; initial: (L,) bool, the links of G_0; scale: the spans of a and
    w that weigh the distance from nominal; r_safe, R_safe: r + margin and R -
    margin, m; dt, steps, link_steps: the sampling step (s) and the samples of
    the r and R barriers; H, H_link: their horizons, s; close2, stretch: the
    screen's thresholds, the squared closest approach (m^2) and the link
    length (m) beyond which a link is at risk; weight: of the summed shortfall
    against the distance from nominal. Returns the filtered a, w (N,)
    (copies), where the filter changed them (N,) bool, where no candidate
    clears every barrier (N,) bool, and whether any UAV's nominal command
    broke a barrier. Equal, bit for bit, to the numpy path.
    """
    out: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool] = _lookahead(
        np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(p, dtype=float),
        np.ascontiguousarray(speed, dtype=float), np.ascontiguousarray(theta, dtype=float),
        np.ascontiguousarray(cmd_a, dtype=float),
        np.ascontiguousarray(cmd_w, dtype=float),
        a, b, np.ascontiguousarray(dq, dtype=float), np.ascontiguousarray(dist, dtype=float),
        np.ascontiguousarray(initial, dtype=np.bool_), a_set, w_set, scale[0], scale[1],
        r_safe, R_safe, speed_limits[0], speed_limits[1], dt, steps, link_steps, H, H_link, close2, stretch,
        weight,
    )  # fmt: skip
    return out


@_jit
def _carry(
    a: np.ndarray,
    b: np.ndarray,
    n: int,
    prev: np.ndarray,
    st: np.ndarray,
    bad: np.ndarray,
    drawn: np.ndarray,
    last: np.ndarray,
    ge: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """This tick's links' keys a N + b and state (see :func:`link_exchange`):
    carried over from last tick's (both lists sorted by key), or read from the
    per-pair tables for a link back in range; a link gone out of range leaves
    its state there. (Only the few links that come and go touch the N^2
    tables: gathering every link's state from them was a cache miss per link,
    most of the exchange at N = 1024.)"""
    L, Lp = a.size, prev.size
    ukey = np.empty(L, np.int64)
    state = np.zeros((3, 2 * L), np.int64)  # (one array: each one returned costs a microsecond at N = 4)
    s_bad, s_drawn, s_last = state[0], state[1], state[2]
    st_bad, st_drawn, st_last = st[0], st[1], st[2]
    p = 0
    for l in range(L + 1):
        key = a[l] * n + b[l] if l < L else n * n  # (past every key: flushes the rest of last tick's)
        while p < Lp and prev[p] < key:  # gone: to the tables
            ka = prev[p]
            kb = (ka % n) * n + ka // n
            last[ka], last[kb] = st_last[p], st_last[Lp + p]
            if ge:
                bad[ka], bad[kb] = st_bad[p] != 0, st_bad[Lp + p] != 0
                drawn[ka], drawn[kb] = st_drawn[p], st_drawn[Lp + p]
            p += 1
        if l == L:
            break
        ukey[l] = key
        if p < Lp and prev[p] == key:  # stayed
            s_last[l], s_last[L + l] = st_last[p], st_last[Lp + p]
            if ge:
                s_bad[l], s_bad[L + l] = st_bad[p], st_bad[Lp + p]
                s_drawn[l], s_drawn[L + l] = st_drawn[p], st_drawn[Lp + p]
            p += 1
        else:  # new, or back
            kb = b[l] * n + a[l]
            s_last[l], s_last[L + l] = last[key], last[kb]
            if ge:
                s_bad[l], s_bad[L + l], s_drawn[l], s_drawn[L + l] = bad[key], bad[kb], drawn[key], drawn[kb]
    return ukey, state


@_jit
def _draw(
    a: np.ndarray,
    b: np.ndarray,
    dist: np.ndarray,
    u_loss: np.ndarray,
    fail: np.ndarray,
    s_bad: np.ndarray,
    s_drawn: np.ndarray,
    fp: np.ndarray,
    k: int,
    ge: bool,
    fade: bool,
) -> np.ndarray:
    """(2L,) whether each directed link's packet gets through; advances the
    Gilbert-Elliott chains in s_bad, s_drawn. Without data-dependent
    branches (bitwise | on the outcomes): a loss is a coin flip, and a
    mispredicted branch per draw cost more than the rest of the pass."""
    loss, lam, fade_start, R = fp[0], fp[1], fp[2], fp[3]
    L = a.size
    f_link = np.ones(L)
    if fade:  # the raised cosine of comms.fade_probability, once per link (1 and 0 exactly at its ends: no cos)
        for l in range(L):
            x = (dist[l] - fade_start) / (R - fade_start)
            if x > 0.0:
                f_link[l] = 0.0 if x >= 1.0 else 0.5 * (1.0 + math.cos(math.pi * x))
    delivered = np.empty(2 * L, np.bool_)
    for e in range(2 * L):
        l = e if e < L else e - L
        if ge:  # the chain advanced in closed form over the m ticks since it was last drawn
            m = k - s_drawn[e]
            # (m = 1, a link that stayed: no pow, the same value; a link never seen starts from pi_B, also
            # where lambda = -1, a chain that alternates, whose lambda^m would not tend to 0)
            decay = lam if m == 1 else 0.0 if s_drawn[e] == NEVER_TICK else lam ** float(m)
            p_bad = loss + ((1.0 * s_bad[e]) - loss) * decay
            bad = u_loss[e] < p_bad
            s_bad[e] = 1 if bad else 0
            s_drawn[e] = k
            # the fading from the same draw: given Good, (u - p_bad) / (1 - p_bad) is uniform on [0, 1)
            # (p_bad < 1 there), and independent of the chain (comms.Network._lost, step for step). Computed
            # for every packet, fading or not (against 2 without fading: no rounding of the quotient up to 1
            # loses a packet the numpy steps, which skip the test, deliver): written so, the loop has no
            # branch on a coin flip (with one, mispredictions made it 4x slower)
            den = 1.0 - p_bad
            den = den if den > 0.0 else 1.0
            lost = bad or (u_loss[e] - p_bad) / den >= (f_link[l] if fade else 2.0)
        else:
            lost = u_loss[e] >= (1.0 - loss) * f_link[l]
        delivered[e] = not lost
    for c in range(fail.shape[0]):  # scheduled failures: every packet on the link is lost
        if fail[c, 2] <= k < fail[c, 3]:
            for l in range(L):
                if (a[l] == fail[c, 0] and b[l] == fail[c, 1]) or (a[l] == fail[c, 1] and b[l] == fail[c, 0]):
                    delivered[l] = delivered[L + l] = False
    return delivered


@_jit
def _arrive(
    ukey: np.ndarray,
    delivered: np.ndarray,
    keys0: np.ndarray,
    ok0: np.ndarray,
    s_last: np.ndarray,
    last: np.ndarray,
    n: int,
    k: int,
    k0: int,
    latency: bool,
) -> None:
    """The packets that arrive now set their links' newest send tick: those
    sent ``latency`` ticks ago (keys0, ok0; keys sorted, as ukey), or now."""
    L = ukey.size
    if latency:
        L0 = keys0.size
        q = 0
        for t in range(L0):
            key = keys0[t]
            while q < L and ukey[q] < key:
                q += 1
            if q < L and ukey[q] == key:
                s_last[q] = k0 if ok0[t] else s_last[q]
                s_last[L + q] = k0 if ok0[L0 + t] else s_last[L + q]
            else:  # (a link out of range now: its table entry)
                if ok0[t]:
                    last[key] = k0
                if ok0[L0 + t]:
                    last[(key % n) * n + key // n] = k0
    else:
        for e in range(2 * L):
            s_last[e] = k if delivered[e] else s_last[e]


@_jit
def _select(
    a: np.ndarray,
    b: np.ndarray,
    s_last: np.ndarray,
    ring: np.ndarray,
    policy: np.ndarray,
    T: float,
    ip: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Per policy (0: drop, 1: hold) the messages used and their contents
    (see :func:`link_exchange`), compacted without branches: every entry is
    written at the next free column, which advances if the entry is used."""
    n, k, k0, H, max_age, age_policy, dense = ip[0], ip[1], ip[2], ip[3], ip[4], ip[8], ip[11] != 0
    want_drop, want_hold = ip[9] != 0, ip[10] != 0
    L, B = a.size, ring.shape[0]
    E = 2 * L
    ij = np.empty((2, 2, E), np.intp)
    rows = np.empty((2, E), np.int64)  # ring rows, slot N + sender
    x = np.empty((B, E, 4))  # (each block is on one policy)
    scatter = np.zeros((2, n, E) if dense else (2, 0, 0))
    ages = np.empty((3, E))  # edge_age, then age per policy (one array, as _carry's state)
    edge_age, age = ages[0], ages[1:]
    c0 = c1 = 0  # (locals, not an array: the loop keeps them in registers)
    oldest, now_slot = k - max_age, k % H
    for e in range(E):
        l = e if e < L else e - L
        i, j = (a[l], b[l]) if e < L else (b[l], a[l])
        d = k - s_last[e]
        # the ring slot of tick k - d, (k - d) % H without a division (right where d < H, as for every
        # message used: d <= max(latency, max_age) < H)
        row = (now_slot - d + (H if now_slot < d else 0)) * n + j
        use0, use1 = k - d == k0, k - d >= oldest
        edge_age[e] = d if (use1 if age_policy else use0) else np.nan
        if want_drop:
            ij[0, 0, c0], ij[0, 1, c0], rows[0, c0], age[0, c0] = i, j, row, d
            if dense:
                scatter[0, i, c0] = 1.0 if use0 else 0.0  # (a column not used is overwritten next)
            c0 += use0
        if want_hold:
            ij[1, 0, c1], ij[1, 1, c1], rows[1, c1], age[1, c1] = i, j, row, d
            if dense:
                scatter[1, i, c1] = 1.0 if use1 else 0.0
            c1 += use1
    count = (c0, c1)
    for blk in range(B):  # the messages, block by block (a tight gather each)
        p = policy[blk]
        if p < 0:
            continue
        for c in range(count[p]):
            r = rows[p, c]
            for col in range(4):
                x[blk, c, col] = ring[blk, r, col]
            if p == 1:  # held: brought to now, position + age T velocity
                lead = age[p, c] * T
                x[blk, c, 0] += lead * x[blk, c, 2]
                x[blk, c, 1] += lead * x[blk, c, 3]
    return ages, ij, x, scatter, c0, c1


@_jit
def link_exchange(
    a: np.ndarray,
    b: np.ndarray,
    dist: np.ndarray,
    u_loss: np.ndarray,
    fail: np.ndarray,
    prev: np.ndarray,
    st: np.ndarray,
    bad: np.ndarray,
    drawn: np.ndarray,
    last: np.ndarray,
    keys0: np.ndarray,
    ok0: np.ndarray,
    ring: np.ndarray,
    payload: np.ndarray,
    policy: np.ndarray,
    fp: np.ndarray,
    ip: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """One tick of :meth:`.comms.Network.exchange`: what its numpy steps
    (``Network(..., compiled=False)``) compute, from the same uniform draws,
    in a few passes over the directed links (the links (a, b), then reversed).
    (Called as compiled, with no Python wrapper: at N = 4 each argument and
    each array returned costs a fraction of a microsecond, hence the packed
    scalars and state.)

    a, b, dist: (L,) the links, in lexicographic order, and their lengths,
    m; u_loss: (2L,) the tick's uniform draws, one per packet; fail: (F, 4)
    int64 link failures (a, b, start, stop); prev: (Lp,) int64 last tick's
    links as keys a N + b (sorted), and st: (3, 2 Lp) int64 their state
    (Gilbert-Elliott chain 0/1, tick it was drawn, send tick of the newest
    packet received); bad (bool), drawn, last: the same
    per directed pair (N * N, key receiver N + sender), for the links out of
    range, updated in place; keys0, ok0: (L0,) keys and (2 L0,) delivery of
    the packets that arrive now (sent ``latency`` ticks ago); ring: (B, H N,
    4) the payloads of the last H ticks (row slot N + UAV), this tick's
    written in from payload (N, 4 B); policy: (B,) int64 each block's policy
    (0 drop, 1 hold, -1 not faulted); fp: (loss, lambda, fade_start, R, T);
    ip: (N, k, k0 (the send tick of what arrives now), H, max_age,
    Gilbert-Elliott?, fading?, latency?, policy of the records' age, drop
    used?, hold used?, N <= DENSE_MAX_N?).

    Returns delivered (2L,) bool; ages (3, 2L) ticks: edge_age (NaN: none),
    then per policy p (0 drop: what arrives now; 1 hold: the newest within
    max_age) the age of its messages; ij (2, 2, 2L) intp, per policy its
    messages' receivers and senders; x (B, 2L, 4) block b's messages on its
    policy (a held one brought to now); scatter (2, N, 2L), for small teams,
    their incidence (as :func:`.comms.incidence`; (2, 0, 0) beyond); this
    tick's keys (L,) and state (3, 2L), to pass back as prev and st next
    tick; and c0, c1: policy p's messages are the first c_p columns of ij,
    x, ages[1 + p] and scatter.
    """
    # (scalars packed: the dispatcher type-checks every argument, and this runs every tick)
    n, k, k0 = ip[0], ip[1], ip[2]
    ge, fade, latency = ip[5] != 0, ip[6] != 0, ip[7] != 0
    ukey, state = _carry(a, b, n, prev, st, bad, drawn, last, ge)
    delivered = _draw(a, b, dist, u_loss, fail, state[0], state[1], fp, k, ge, fade)
    _arrive(ukey, delivered, keys0, ok0, state[2], last, n, k, k0, latency)
    slot = k % ip[3]  # this tick's payload, into the ring of the last ticks'
    for blk in range(ring.shape[0]):
        for u in range(n):
            for col in range(4):
                ring[blk, slot * n + u, col] = payload[u, 4 * blk + col]
    ages, ij, x, scatter, c0, c1 = _select(a, b, state[2], ring, policy, fp[4], ip)
    return delivered, ages, ij, x, scatter, ukey, state, c0, c1


@_jit_ieee
def _barrier(
    p: np.ndarray, speed: np.ndarray, theta: np.ndarray, cmd_a: np.ndarray, cmd_w: np.ndarray,
    ga: np.ndarray, gb: np.ndarray, dq: np.ndarray, initial: np.ndarray, cand_a: np.ndarray, cand_w: np.ndarray,
    lim: np.ndarray, fp: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:  # fmt: skip
    a_lo, a_hi, w_lo, w_hi, v_lo, v_hi = lim[0], lim[1], lim[2], lim[3], lim[4], lim[5]
    scale_a, scale_w, weight, r_safe, R_safe, T, H, H_link, gamma, u_max = (
        fp[0],
        fp[1],
        fp[2],
        fp[3],
        fp[4],
        fp[5],
        fp[6],
        fp[7],
        fp[8],
        fp[9],
    )
    n, L = p.shape[0], ga.size
    # 1. the half-planes (*) of every link from its agent a (BarrierFilter.barriers, operation for operation):
    # one pass without branches (it vectorises: a data-dependent branch a link cost more than its arithmetic),
    # then the rows that some command could break listed, the r rows in link order, then the R rows
    rel = np.empty((4, L))  # q_ab and p_ab, x and y: gathered first, so that the arithmetic below reads contiguous rows
    for e in range(L):
        i, j = ga[e], gb[e]
        rel[0, e], rel[1, e], rel[2, e], rel[3, e] = dq[e, 0], dq[e, 1], p[j, 0] - p[i, 0], p[j, 1] - p[i, 1]
    dqx, dqy, dvx, dvy = rel[0], rel[1], rel[2], rel[3]
    half = np.empty((6, L))  # r: nx, ny, bound; R: nx, ny, bound
    ok = np.empty((2, L), np.bool_)
    for e in range(L):
        vv = max(dvx[e] * dvx[e] + dvy[e] * dvy[e], 1e-12)
        t_star = -(dqx[e] * dvx[e] + dqy[e] * dvy[e]) / vv
        t_star = min(t_star if t_star > 0.0 else 0.0, H)
        cx, cy = dqx[e] + t_star * dvx[e], dqy[e] + t_star * dvy[e]
        c = math.sqrt(cx * cx + cy * cy)
        r_row = t_star > 0.0
        hit = r_row & (c == 0.0)  # an exact collision course: n is p_ab turned by +90 degrees
        c_, lever = (c if r_row & (not hit) else 1.0), (t_star if r_row else 1.0)
        speed_ = math.sqrt(vv)
        nx = -dvy[e] / speed_ if hit else cx / c_
        ny = dvx[e] / speed_ if hit else cy / c_
        bound = ((nx * dvx[e] + ny * dvy[e]) + gamma * (c - r_safe)) / lever
        half[0, e], half[1, e], half[2, e] = nx, ny, bound
        ok[0, e] = r_row & (bound < u_max)
        fx, fy = dqx[e] + H_link * dvx[e], dqy[e] + H_link * dvy[e]
        f = math.sqrt(fx * fx + fy * fy)
        R_row = initial[e] & (f > 0.0)
        f_ = f if R_row else 1.0
        nx, ny = -fx / f_, -fy / f_
        bound = ((nx * dvx[e] + ny * dvy[e]) + gamma * (R_safe - f)) / H_link
        half[3, e], half[4, e], half[5, e] = nx, ny, bound
        ok[1, e] = R_row & (bound < u_max)
    r_link, R_link = np.empty(L, np.int64), np.empty(L, np.int64)
    rows = np.empty((2, L, 3))  # (r / R, row, (nx, ny, bound))
    Kr = KR = 0
    for e in range(L):  # (branch-free: each entry written at the next free row, which advances if it is kept)
        r_link[Kr], rows[0, Kr, 0], rows[0, Kr, 1], rows[0, Kr, 2] = e, half[0, e], half[1, e], half[2, e]
        Kr += ok[0, e]
        R_link[KR], rows[1, KR, 0], rows[1, KR, 1], rows[1, KR, 2] = e, half[3, e], half[4, e], half[5, e]
        KR += ok[1, e]
    a_out, w_out = cmd_a.copy(), cmd_w.copy()
    active, unresolved = np.zeros(n, np.bool_), np.zeros(n, np.bool_)
    K = Kr + KR
    if K == 0:
        return a_out, w_out, active, unresolved, False
    # 2. each UAV's rows in the numpy path's order: all rows from end a (n), then all from end b (-n)
    deg = np.zeros(n + 1, np.int64)
    for k in range(K):
        e = r_link[k] if k < Kr else R_link[k - Kr]
        deg[ga[e] + 1] += 1
        deg[gb[e] + 1] += 1
    for i in range(n):
        deg[i + 1] += deg[i]
    fill = deg[:n].copy()
    own = np.empty((2 * K, 3))  # (nx, ny, bound) of each UAV's rows, grouped by UAV
    for end in range(2):
        sign = 1.0 if end == 0 else -1.0
        for k in range(K):
            kind, r = (0, k) if k < Kr else (1, k - Kr)
            e = r_link[r] if kind == 0 else R_link[r]
            i = ga[e] if end == 0 else gb[e]
            own[fill[i], 0], own[fill[i], 1] = sign * rows[kind, r, 0], sign * rows[kind, r, 1]
            own[fill[i], 2] = rows[kind, r, 2]
            fill[i] += 1
    C = cand_a.size + 1  # the projection, then the candidates of CommandSet
    ca, cw, total, cux, cuy = np.empty(C), np.empty(C), np.empty(C), np.empty(C), np.empty(C)
    sa2, sw2 = scale_a * scale_a, scale_w * scale_w
    any_bad = False
    # 3. per UAV with a row: its nominal command, then (if that breaks a row) the projection and the candidates
    for i in range(n):
        lo, hi = deg[i], deg[i + 1]
        if hi == lo:
            continue
        ct, st, v = math.cos(theta[i]), math.sin(theta[i]), speed[i]
        a_min, a_max = (v_lo - v) / T, (v_hi - v) / T  # (BarrierFilter.accelerations: the speed clip)
        a_eff = min(max(cmd_a[i], a_min), a_max)
        vw = v * cmd_w[i]
        ux, uy = a_eff * ct - vw * st, a_eff * st + vw * ct
        bad, worst, k_worst = 0.0, -1.0, lo
        for k in range(lo, hi):
            sh = max((own[k, 0] * ux + own[k, 1] * uy) - own[k, 2], 0.0)
            bad += sh
            if sh > worst:
                worst, k_worst = sh, k
        if not bad > 0.0:
            continue
        any_bad = True
        nx, ny = own[k_worst, 0], own[k_worst, 1]
        ka = nx * ct + ny * st
        kw = v * (ny * ct - nx * st)
        den = ka * ka * sa2 + kw * kw * sw2
        excess = max((ka * cmd_a[i] + kw * cmd_w[i]) - own[k_worst, 2], 0.0)
        step = excess / den if den > 0.0 else 0.0
        ca[0] = min(max(cmd_a[i] - step * ka * sa2, a_lo), a_hi)
        cw[0] = min(max(cmd_w[i] - step * kw * sw2, w_lo), w_hi)
        ca[1:], cw[1:] = cand_a, cand_w
        for c in range(C):  # each candidate's acceleration
            a_eff = min(max(ca[c], a_min), a_max)
            vw = v * cw[c]
            cux[c], cuy[c] = a_eff * ct - vw * st, a_eff * st + vw * ct
            total[c] = 0.0
        for k in range(lo, hi):  # the rows in order, every candidate at once (SIMD lanes: the sums stay in row order)
            nx, ny, bound = own[k, 0], own[k, 1], own[k, 2]
            for c in range(C):
                total[c] += max((nx * cux[c] + ny * cuy[c]) - bound, 0.0)
        best, best_score, least = 0, math.inf, math.inf
        for c in range(C):
            score = total[c] * weight + (abs(ca[c] - cmd_a[i]) / scale_a + abs(cw[c] - cmd_w[i]) / scale_w)
            if score < best_score:  # (strict: the first on ties, as argmin)
                best, best_score = c, score
            least = min(least, total[c])
        unresolved[i] = least > 0.0  # (no candidate clears every half-plane)
        if total[best] < bad:
            a_out[i], w_out[i] = ca[best], cw[best]
            active[i] = True
    return a_out, w_out, active, unresolved, any_bad


def barrier_filter(
    p: np.ndarray,
    speed: np.ndarray,
    theta: np.ndarray,
    cmd_a: np.ndarray,
    cmd_w: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    dq: np.ndarray,
    initial: np.ndarray,
    *,
    cand_a: np.ndarray,
    cand_w: np.ndarray,
    limits: tuple[float, float, float, float, float, float],
    scale: tuple[float, float],
    weight: float,
    r_safe: float,
    R_safe: float,
    period: float,
    H: float,
    H_link: float,
    gamma: float,
    u_max: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """The closed-form barrier filter (:class:`.BarrierFilter`): one pass over
    the links (a, b) for their half-planes, then one per UAV with a row.

    p: (N, 2) ground velocities, m/s; speed, theta: (N,) airspeed and heading,
    m/s and rad; cmd_a, cmd_w: (N,) the nominal command, m/s^2 and rad/s; dq
    (L, 2): q_b - q_a, m; initial: (L,) bool, the links of G_0; cand_a,
    cand_w: (C,) the candidates; limits: (a_min, a_max, w_min, w_max,
    p_v,min, p_v,max); scale: the spans of a and w that weigh the distance
    from nominal; weight: of the summed shortfall against it; r_safe,
    R_safe: r + margin and R - margin, m; period: the command period, s; H,
    H_link: the horizons of the r and R barriers, s; gamma: 1/s; u_max: the
    screen's bound (:meth:`.BarrierFilter.screen_bound`), m/s^2. Returns the filtered a, w (N,) (copies), where the
    filter changed them (N,) bool, where no candidate clears every
    half-plane (N,) bool, and whether any UAV's nominal command broke a
    half-plane. Equal, bit for bit, to the numpy path.
    """
    f64 = np.float64
    out: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool] = _barrier(
        np.ascontiguousarray(p, dtype=f64), np.ascontiguousarray(speed, dtype=f64),
        np.ascontiguousarray(theta, dtype=f64), np.ascontiguousarray(cmd_a, dtype=f64),
        np.ascontiguousarray(cmd_w, dtype=f64), a, b, np.ascontiguousarray(dq, dtype=f64),
        np.ascontiguousarray(initial, dtype=np.bool_), np.ascontiguousarray(cand_a, dtype=f64),
        np.ascontiguousarray(cand_w, dtype=f64), np.array(limits, dtype=f64),
        np.array((*scale, weight, r_safe, R_safe, period, H, H_link, gamma, u_max), dtype=f64),
    )  # fmt: skip
    return out


# --- lambda_2: LOBPCG on the graph Laplacian (Connectivity's warm start) -----------------------

#: The block's columns, padded: the Laplacian product gathers a neighbour's
#: four values with one load (4 doubles, one SIMD register), 3-4x faster
#: than a row at a time. Blocks of up to this many vectors.
FIEDLER_MAX_BLOCK = 4


@_jit
def _adjacency(a: np.ndarray, b: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The links (a, b) as compressed rows: agent i's neighbours are
    nbr[start[i]:start[i + 1]], in link order. start (n + 1,), nbr (2L,)
    int64. One counting pass and one filling pass over the links (a radix
    sort of the links both ways, as before, cost 3x as much: 150 us at N =
    1024, sparse)."""
    start = np.zeros(n + 1, np.int64)
    for e in range(a.size):
        start[a[e] + 1] += 1
        start[b[e] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:n].copy()
    nbr = np.empty(2 * a.size, np.int64)
    for e in range(a.size):
        i, j = a[e], b[e]
        nbr[fill[i]] = j
        fill[i] += 1
        nbr[fill[j]] = i
        fill[j] += 1
    return start, nbr


@_jit
def _is_connected(start: np.ndarray, nbr: np.ndarray, n: int) -> bool:
    """Whether the graph of (start, nbr) is one component (breadth-first from agent 0)."""
    seen = np.zeros(n, np.bool_)
    queue = np.empty(n, np.int64)
    queue[0], seen[0] = 0, True
    head, tail = 0, 1
    while head < tail:
        i = queue[head]
        head += 1
        for e in range(start[i], start[i + 1]):
            j = nbr[e]
            if not seen[j]:
                seen[j] = True
                queue[tail] = j
                tail += 1
    return tail == n


@_jit
def _laplacian_times(start: np.ndarray, nbr: np.ndarray, X: np.ndarray, Y: np.ndarray) -> None:
    """Y = (L X^T)^T for the rows of X (k, n), k <= FIEDLER_MAX_BLOCK: L = Delta - A
    (Section 2), one pass over the compressed rows. Two sets of sums, the
    even and the odd neighbours: one set is a chain of dependent additions
    (4 cycles each), two let a row's loads run twice as fast."""
    k, n = X.shape
    XT = np.zeros((n, FIEDLER_MAX_BLOCK))  # (agent-major: one load a neighbour)
    for i in range(n):
        for c in range(k):
            XT[i, c] = X[c, i]
    for i in range(n):
        e0, e1 = start[i], start[i + 1]
        d = float(e1 - e0)
        s0, s1, s2, s3 = d * XT[i, 0], d * XT[i, 1], d * XT[i, 2], d * XT[i, 3]
        t0 = t1 = t2 = t3 = 0.0
        for e in range(e0, e1 - 1, 2):
            j, jj = nbr[e], nbr[e + 1]
            s0 -= XT[j, 0]
            s1 -= XT[j, 1]
            s2 -= XT[j, 2]
            s3 -= XT[j, 3]
            t0 -= XT[jj, 0]
            t1 -= XT[jj, 1]
            t2 -= XT[jj, 2]
            t3 -= XT[jj, 3]
        if (e1 - e0) % 2:
            j = nbr[e1 - 1]
            s0 -= XT[j, 0]
            s1 -= XT[j, 1]
            s2 -= XT[j, 2]
            s3 -= XT[j, 3]
        Y[0, i] = s0 + t0
        if k > 1:
            Y[1, i] = s1 + t1
        if k > 2:
            Y[2, i] = s2 + t2
        if k > 3:
            Y[3, i] = s3 + t3


class LDLFactor(NamedTuple):
    """A factor P (L_G + sigma I) P^T ~ L D L^T of a graph Laplacian L_G, the
    preconditioner T = P^T L^-T D^-1 L^-1 P of :func:`fiedler` (symmetric
    positive definite for any L with D > 0; an exact factor makes T the
    shifted inverse, an incomplete one an approximation of it).

    Attributes:
        perm: (n,) int64, row i of L_G is row perm[i] of the factored matrix.
        Lp, Li, Lx: L's strictly lower part in compressed columns: (n + 1,)
            int64 column starts, (nnz,) int64 row indices, (nnz,) values
            (the unit diagonal is implied).
        Rp, Rj, Rx: the same entries in compressed rows (row starts, column
            indices, values): both triangular solves then gather.
        dinv: (n,) 1 / diag(D), all positive.
    """

    perm: np.ndarray
    Lp: np.ndarray
    Li: np.ndarray
    Lx: np.ndarray
    Rp: np.ndarray
    Rj: np.ndarray
    Rx: np.ndarray
    dinv: np.ndarray


_NO_FACTOR = LDLFactor(*(np.empty(0, np.int64),) * 3, np.empty(0), *(np.empty(0, np.int64),) * 2, *(np.empty(0),) * 2)


@_jit_inline
def _row_sub4(
    W: np.ndarray, j: int, ptr: np.ndarray, idx: np.ndarray, val: np.ndarray
) -> tuple[float, float, float, float]:
    """W[j] - sum over e in ptr[j]:ptr[j + 1] of val[e] W[idx[e]] (four
    columns), with two sets of sums (as :func:`_laplacian_times`)."""
    e0, e1 = ptr[j], ptr[j + 1]
    s0, s1, s2, s3 = W[j, 0], W[j, 1], W[j, 2], W[j, 3]
    t0 = t1 = t2 = t3 = 0.0
    for e in range(e0, e1 - 1, 2):
        i, x, ii, xx = idx[e], val[e], idx[e + 1], val[e + 1]
        s0 -= x * W[i, 0]
        s1 -= x * W[i, 1]
        s2 -= x * W[i, 2]
        s3 -= x * W[i, 3]
        t0 -= xx * W[ii, 0]
        t1 -= xx * W[ii, 1]
        t2 -= xx * W[ii, 2]
        t3 -= xx * W[ii, 3]
    if (e1 - e0) % 2:
        i, x = idx[e1 - 1], val[e1 - 1]
        s0 -= x * W[i, 0]
        s1 -= x * W[i, 1]
        s2 -= x * W[i, 2]
        s3 -= x * W[i, 3]
    return s0 + t0, s1 + t1, s2 + t2, s3 + t3


@_jit
def _precondition(f: LDLFactor, S: np.ndarray, r0: int, r1: int) -> None:
    """Rows r0..r1 of S (up to FIEDLER_MAX_BLOCK of them) replaced by T S^T,
    T = P^T L^-T D^-1 L^-1 P: the inverse of a factor L D L^T of P (L_G +
    sigma I) P^T (f, :class:`LDLFactor`: L unit lower triangular, its strict
    part by columns and by rows; 1 / diag(D); the symmetric permutation). Symmetric positive definite by
    construction (D > 0), as LOBPCG's preconditioner must be, exact or
    incomplete. Both triangular solves gather (w_j from the entries of row j
    of L, then of L^T, which is column j of L), four vectors at a time (one
    load a neighbour, as :func:`_laplacian_times`)."""
    n, perm = S.shape[1], f.perm
    W = np.zeros((n, FIEDLER_MAX_BLOCK))
    for c in range(r1 - r0):
        for i in range(n):
            W[perm[i], c] = S[r0 + c, i]
    for j in range(n):  # w <- L^-1 w, in order: row j's entries are of earlier rows, already solved
        W[j, 0], W[j, 1], W[j, 2], W[j, 3] = _row_sub4(W, j, f.Rp, f.Rj, f.Rx)
    for j in range(n):
        d = f.dinv[j]
        W[j, 0], W[j, 1], W[j, 2], W[j, 3] = W[j, 0] * d, W[j, 1] * d, W[j, 2] * d, W[j, 3] * d
    for j in range(n - 1, -1, -1):  # w <- L^-T w, backwards: column j's entries are of later rows
        W[j, 0], W[j, 1], W[j, 2], W[j, 3] = _row_sub4(W, j, f.Lp, f.Li, f.Lx)
    for c in range(r1 - r0):
        for i in range(n):
            S[r0 + c, i] = W[perm[i], c]


@_jit
def _centred_unit_rows(V: np.ndarray, AV: np.ndarray, r0: int, r1: int, with_image: bool) -> int:
    """Rows r0..r1 of V: the mean removed (the complement of the constant
    vector, L's null space) and scaled to unit norm, AV's rows scaled alike
    if with_image; rows of zero norm are dropped and the rest moved up.
    Returns r0 + the rows kept. (AV needs no centring: L maps mean-zero
    vectors to mean-zero vectors.)"""
    n = V.shape[1]
    out = r0
    for r in range(r0, r1):
        mean = 0.0
        for i in range(n):
            mean += V[r, i]
        mean /= n
        norm2 = 0.0
        for i in range(n):
            V[r, i] -= mean
            norm2 += V[r, i] * V[r, i]
        if norm2 < 1e-300:
            continue
        inv = 1.0 / math.sqrt(norm2)
        for i in range(n):
            V[out, i] = V[r, i] * inv
        if with_image:
            for i in range(n):
                AV[out, i] = AV[r, i] * inv
        out += 1
    return out


def _jit_reassoc(f: F) -> F:
    """:func:`_jit` free to reorder a sum (``fastmath`` reassoc, contract): a
    dot product vectorises, 4-8x faster. For sums whose order does not
    matter beyond rounding (the same binary gives the same bits)."""
    return cast(F, numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})(f))


@_jit_reassoc
def _gram(S: np.ndarray, AS: np.ndarray, m: int, G: np.ndarray, H: np.ndarray) -> None:
    """G = S S^T and H = S (L S)^T over the rows S[:m] (AS = L's images),
    into G[:m, :m] and H[:m, :m], each symmetric by construction (the upper
    triangle computed). Dot products of n, not BLAS: OpenBLAS ran these
    (m x n) (n x m) products on both cores, and its threads' wake-ups cost
    more than the products (47 against 27 us, single-threaded)."""
    n = S.shape[1]
    for p in range(m):
        for q in range(p, m):
            g = 0.0
            h = 0.0
            for i in range(n):
                g += S[p, i] * S[q, i]
                h += S[p, i] * AS[q, i]
            G[p, q] = G[q, p] = g
            H[p, q] = H[q, p] = h


@_jit
def _combine(C: np.ndarray, S: np.ndarray, r0: int, r1: int, out: np.ndarray, add: bool) -> None:
    """out[c] (+)= sum over p in [r0, r1) of C[p, c] S[p]: the rows of
    out (k, n) as combinations of rows of S (C (m, k)); added to out's
    rows if ``add``. Row by row, so that the inner loop over n vectorises."""
    n = S.shape[1]
    for c in range(out.shape[0]):
        if not add:
            for i in range(n):
                out[c, i] = 0.0
        for p in range(r0, r1):
            w = C[p, c]
            for i in range(n):
                out[c, i] += w * S[p, i]


@_jit
def _rayleigh_ritz(G: np.ndarray, H: np.ndarray, m: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k lowest Ritz pairs of L in the span of m unit rows (not
    orthogonal) with Gram matrix G[:m, :m] and H[:m, :m] = their products
    with L's images (:func:`_gram`): coefficients C (m, k), values (k,).
    The basis is orthonormalised through G's eigenvectors, directions with
    an eigenvalue under 1e-12 of the largest dropped (a search direction
    that has become dependent on the others as the iteration converges)."""
    g, U = np.linalg.eigh(np.ascontiguousarray(G[:m, :m]))
    kept = 0
    for p in range(m):
        kept += g[p] > 1e-12 * g[m - 1]
    B = np.empty((m, kept))
    c = 0
    for p in range(m):
        if g[p] > 1e-12 * g[m - 1]:
            B[:, c] = U[:, p] / math.sqrt(g[p])
            c += 1
    Hr = B.T @ np.ascontiguousarray(H[:m, :m]) @ B
    vals, Y = np.linalg.eigh(0.5 * (Hr + Hr.T))
    return B @ np.ascontiguousarray(Y[:, :k]), vals[:k].copy()


@_jit_inline
def _error_bound(res2: float, theta: np.ndarray) -> float:
    """The relative error estimate of the lowest Ritz value theta[0] of a block
    with residual norm^2 res2: min(r^2 / gap, r) / theta[0]. A unit vector's
    Rayleigh quotient is within r of an eigenvalue, and within r^2 / gap of
    it where gap separates that eigenvalue from the rest; the gap is taken
    as the block's spread theta[-1] - theta[0] (a block of one: theta[0]
    itself), so that a cluster such as lambda_2 = lambda_3 of a square grid
    sits inside the block and its gap is to the eigenvalues beyond; a block
    inside one cluster (a complete graph's) has r alone. It is an estimate,
    not a bound: the gap that matters is to the nearest eigenvalue outside the
    block, which the spread overstates where the block misses one close to
    lambda_2 (hence at least one iteration, and a tolerance well below the
    accuracy wanted)."""
    lam = max(theta[0], 1e-300)
    gap = theta[theta.size - 1] - theta[0] if theta.size > 1 else lam
    bound: float = min(res2 / max(gap, 1e-300), math.sqrt(res2)) / lam
    return bound


@_jit
def _lobpcg(
    start: np.ndarray,
    nbr: np.ndarray,
    X0: np.ndarray,
    rtol: float,
    maxiter: int,
    factor: LDLFactor,
) -> tuple[float, np.ndarray, int, float]:
    k, n = X0.shape
    S = np.empty((3 * k, n))  # the search basis [X; W; P]: the block, its residuals, the last step
    AS = np.empty((3 * k, n))  # L times each
    G, H = np.empty((3 * k, 3 * k)), np.empty((3 * k, 3 * k))  # the basis' Gram matrices (_gram)
    X, AX, P, AP = np.empty((k, n)), np.empty((k, n)), np.empty((k, n)), np.empty((k, n))
    S[:k] = X0
    if not np.isfinite(X0).all() or _centred_unit_rows(S, AS, 0, k, False) < k:
        return math.nan, X0, -1, math.inf
    _laplacian_times(start, nbr, S[:k], AS[:k])
    _gram(S, AS, k, G, H)
    C, theta = _rayleigh_ritz(G, H, k, k)
    if C.shape[1] < k:  # (rows dependent once centred: no block to start from)
        return math.nan, X0, -1, math.inf
    _combine(C, S, 0, k, X, False)
    _combine(C, AS, 0, k, AX, False)
    n_p, it = 0, 0
    while True:
        res2 = 0.0  # the residual of the lowest pair decides: lambda_2 is its Ritz value
        for c in range(k):
            for i in range(n):
                S[k + c, i] = AX[c, i] - theta[c] * X[c, i]
        for i in range(n):
            res2 += S[k, i] * S[k, i]
        # (one iteration at least: the start block's own spread is the bound's gap, and a block that misses
        # an eigenvector near lambda_2 would pass at once on it; the first residuals bring that direction in)
        if (it > 0 and _error_bound(res2, theta) <= rtol) or it >= maxiter:
            break
        it += 1
        S[:k], AS[:k] = X, AX
        if factor.perm.size:  # the residuals preconditioned (Knyazev's W = T R)
            _precondition(factor, S, k, 2 * k)
        m = _centred_unit_rows(S, AS, k, 2 * k, False)
        _laplacian_times(start, nbr, S[k:m], AS[k:m])
        if n_p:
            S[m : m + n_p], AS[m : m + n_p] = P, AP
            m = _centred_unit_rows(S, AS, m, m + n_p, True)
        _gram(S, AS, m, G, H)
        C, theta = _rayleigh_ritz(G, H, m, k)
        if C.shape[1] < k:  # (cannot happen with X in the basis, orthonormal: said, not looped on)
            return math.nan, X, it, math.inf
        _combine(C, S, k, m, P, False)  # the step: the new block's part outside the old
        _combine(C, AS, k, m, AP, False)
        X[:], AX[:] = P, AP  # and the new block, the step plus its part in the old
        _combine(C, S, 0, k, X, True)
        _combine(C, AS, 0, k, AX, True)
        n_p = k
    # The value returned is the exact Rayleigh quotient of the lowest vector
    # (centred, unit, its product taken afresh): an upper bound on lambda_2,
    # within residual^2 / gap of it; and the bound, from that residual.
    x, Ax = X[:1].copy(), np.empty((1, n))
    _centred_unit_rows(x, Ax, 0, 1, False)
    _laplacian_times(start, nbr, x, Ax)
    lam = 0.0
    for i in range(n):
        lam += x[0, i] * Ax[0, i]
    res2 = 0.0
    for i in range(n):
        res2 += (Ax[0, i] - lam * x[0, i]) ** 2
    theta[0] = lam
    return lam, X, it, _error_bound(res2, theta)


def fiedler(
    a: np.ndarray,
    b: np.ndarray,
    n: int,
    X: np.ndarray | None,
    rtol: float,
    maxiter: int,
    factor: LDLFactor | None = None,
) -> tuple[bool, float, np.ndarray, int, float]:
    """lambda_2 of the graph of the links (a, b) over n agents by LOBPCG
    (Knyazev 2001) in the complement of the constant vector, started from
    the block X (k, n), k <= FIEDLER_MAX_BLOCK (the last solve's vectors).

    It stops, after one iteration at least, when the lowest Ritz value's
    relative error estimate, residual^2 / gap / value (see
    :func:`_error_bound`), is at most rtol, or after maxiter iterations.
    The test is relative because lambda_2 is: a long chain's is 1e-4 or
    less, where an absolute residual test passed values wrong in the fourth
    digit. With a ``factor`` (:class:`LDLFactor`, of this graph's Laplacian
    or of an earlier one's: any symmetric positive definite T is valid, a
    closer one converges sooner) the residuals are preconditioned by it:
    with the factor of a graph tens of ticks old, 2-5 iterations where the
    plain iteration needs 10-30 (Connectivity). Returns (connected, lambda_2, the new block
    (k, n), iterations, the estimate; inf where the start block has no k
    independent centred rows or is not finite); a graph that is not
    connected returns (False, 0.0, X, 0, 0.0) without iterating, and so does
    X None with nan for lambda_2 (the connectivity test alone).
    """
    start, nbr = _adjacency(np.ascontiguousarray(a, np.int64), np.ascontiguousarray(b, np.int64), n)
    if not _is_connected(start, nbr, n):
        return False, 0.0, np.empty((0, n)) if X is None else X, 0, 0.0
    if X is None:
        return True, math.nan, np.empty((0, n)), 0, math.nan
    if not 1 <= X.shape[0] <= FIEDLER_MAX_BLOCK or X.shape[1] != n:
        raise ValueError(f"the block is {X.shape}, wanted (k <= {FIEDLER_MAX_BLOCK}, {n})")
    f = _NO_FACTOR if factor is None else factor
    if factor is not None and not (f.perm.shape == f.dinv.shape == (n,) and f.Lp.shape == (n + 1,)):
        raise ValueError(f"the factor is of {f.perm.shape[0]} agents and {f.Lp.shape[0] - 1} columns, wanted {n}")
    lam, Xn, it, bound = _lobpcg(start, nbr, np.ascontiguousarray(X, dtype=float), float(rtol), int(maxiter), f)
    return True, float(lam), Xn, int(it), float(bound)
