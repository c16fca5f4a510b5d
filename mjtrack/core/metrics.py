"""Team-level metrics of the tracking run, and the paper's claims as tests.

Monitors, not inputs of the loop: they are computed from the truth, the
estimates and the graphs, for one tick (:class:`TeamTick`) or for K ticks
at once (:class:`TeamSeries`, vectorised over ticks and UAVs), which is how
the loop's summary and the recorders compute them (a tick-at-a-time pass
costs more in numpy call overhead than its arithmetic at small N).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from statistics import NormalDist
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .network import DENSE_MAX_N, Graph, closest_pair

__all__ = [
    "TeamTick",
    "TeamSeries",
    "EstimateSeries",
    "team_series",
    "team_tick",
    "closest_to_failed",
    "estimate_series",
    "nees_band",
    "nees_bands",
    "chi2_quantile",
    "nees_verdict",
    "live_mean",
    "mean_and_stderr",
    "claims",
    "CLAIMS",
    "ERROR_SETTLE_TIME_S",
    "STATE_DIM",
]

#: Time after which the mean estimation error is averaged (the paper's Figs. 4
#: and 8 show it settling within 10 s).
ERROR_SETTLE_TIME_S = 10.0

#: Dimension of the target's state x = [q, p]: a consistent filter's NEES averages this.
STATE_DIM = 4

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


class EstimateSeries(NamedTuple):
    """How good N estimates of the target are, over K ticks.

    error: (K, N) position error ||q_xi - q_hat_i||, m; mean_error: (K,) its mean.
    state_error: (K, N) full-state error ||eta_i|| = ||x - x_hat_i|| over
    [q, p] (m and m/s together, as the paper's Figs. 4 and 8 plot it);
    mean_state_error: (K,) its mean. nees: (K, N) normalised estimation error
    squared eta_i^T M_i^-1 eta_i (averages 4 for a consistent filter);
    mean_nees: (K,) its mean over the UAVs.
    """

    error: FloatArray
    mean_error: FloatArray
    state_error: FloatArray
    mean_state_error: FloatArray
    nees: FloatArray
    mean_nees: FloatArray


def estimate_series(x_hat: FloatArray, M: FloatArray, target: FloatArray) -> EstimateSeries:
    """:class:`EstimateSeries` of estimates x_hat (K, N, 4) with covariances
    M (K, N, 4, 4) of the true target states target (K, 4)."""
    if x_hat.shape[1] > DENSE_MAX_N:  # a large team: one compiled pass (numba: loaded by large teams only)
        from . import kernels

        err, state, nees = kernels.estimate_errors(x_hat, M, target)
    else:
        eta = x_hat - target[:, None, :]  # (K, N, 4)
        err = np.hypot(eta[..., 0], eta[..., 1])
        # (nested hypot, not the root of a sum of squares: a diverged filter's 1e170 m errors stay finite)
        state = np.hypot(err, np.hypot(eta[..., 2], eta[..., 3]))
        nees = np.einsum("kni,kni->kn", eta, np.linalg.solve(M, eta[..., None])[..., 0])
    with np.errstate(over="ignore"):  # (a diverged filter's NEES reaches the float range: its mean is inf, no warning)
        return EstimateSeries(err, err.mean(axis=1), state, state.mean(axis=1), nees, nees.mean(axis=1))


def nees_band(n_uav: int, level: float = 0.95, dim: int = STATE_DIM) -> tuple[float, float]:
    """The two-sided ``level`` band of the team-average NEES of a consistent
    filter at one tick: (1/N) chi^2(dim N), treating the N UAVs' errors as
    independent (they are not quite: they estimate one target, and consensus
    correlates them, so the band is a guide, not a test)."""
    k = dim * n_uav
    lo, hi = (chi2_quantile(p, k) / n_uav for p in ((1 - level) / 2, (1 + level) / 2))
    return lo, hi


def nees_bands(live: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """:func:`nees_band` of each tick's team: live (K,) the UAVs alive (whose NEES
    the team mean averages; at least 1 counted). Returns (lo, hi), (K,) each."""
    sizes, which = np.unique(np.maximum(np.asarray(live, int), 1), return_inverse=True)  # (a few sizes at most)
    lo, hi = np.array([nees_band(int(m), level) for m in sizes]).reshape(-1, 2)[which.ravel()].T
    return lo, hi


def chi2_quantile(p: float, k: int) -> float:
    """The p-quantile of chi^2(k): x with P(k/2, x/2) = p, P the regularised
    lower incomplete gamma function.

    Every run's summary needs two of these (:func:`nees_band`). scipy has them
    (``scipy.stats.chi2.ppf``, ``scipy.special.gammaincinv``), but importing
    either costs 0.3-0.4 s, more than a whole small run; nothing else in a
    small team's run needs scipy. So: Newton's method on log x, kept inside a
    bracket of the root, from the Wilson-Hilferty approximation (or the
    small-x bound below, where that is larger), on P by its series below
    a + 1 and its continued fraction above (Numerical Recipes, 6.2), to double
    precision (tested against scipy.stats.chi2.ppf, 1e-12 relative, k = 1 ...
    16384, p = 1e-300 ... 1 - 1e-6)."""
    if not (0.0 < p < 1.0 and k > 0):
        raise ValueError(f"chi2_quantile needs 0 < p < 1 and k > 0, got p = {p}, k = {k}")
    a = 0.5 * k
    h = 2.0 / (9.0 * k)
    base = 1.0 - h + NormalDist().inv_cdf(p) * math.sqrt(h)
    # P(a, x) <= x^a / Gamma(a + 1), so this x is never above the root: the bracket's lower end
    lo = math.exp((math.log(p) + math.lgamma(a + 1.0)) / a)
    if lo == 0.0:  # (below the smallest double: p = 1e-300 with one degree of freedom)
        return 0.0
    hi = math.inf
    x = max(a * base**3 if base > 0 else 0.0, lo)  # (Wilson-Hilferty, in units of x = chi^2 / 2)
    log_norm = math.lgamma(a)
    for _ in range(200):
        lower, upper = _gamma_pq(a, x, log_norm)
        dens = math.exp(a * math.log(x) - x - log_norm)  # x P'(x) = dP / d(log x)
        # Newton on log P (or log Q = log(1 - P), the smaller of the two) against
        # log x: nearly linear in either tail (P ~ x^a), and no cancellation
        small, target, sign = (lower, p, 1.0) if lower < 0.5 else (upper, 1.0 - p, -1.0)
        r = sign * math.log(small / target) if small > 0.0 else -sign * math.inf  # > 0: x above the root
        if r > 0.0:
            hi = x
        else:
            lo = x
        # (d log(small) / d log x = dens / small)
        step = r * small / dens if dens > 0.0 and math.isfinite(r) else math.nan
        x_new = x * math.exp(-step) if abs(step) < 50.0 else math.nan
        if not lo <= x_new <= hi:  # out of the bracket (or no step): halve it, geometrically
            x_new = math.exp(0.5 * (math.log(lo) + math.log(hi))) if math.isfinite(hi) else 2.0 * x
        if abs(x_new - x) <= 4e-15 * x or hi <= lo * (1.0 + 4e-14):  # (at the root P's rounding is a few ulp)
            return 2.0 * x_new
        x = x_new
    raise ArithmeticError(f"chi2_quantile({p}, {k}) did not converge")


def _gamma_pq(a: float, x: float, log_gamma_a: float) -> tuple[float, float]:
    """P(a, x) and Q(a, x) = 1 - P(a, x), the regularised incomplete gamma
    functions (x > 0; log_gamma_a = lgamma(a)), the one computed directly
    first where it is small."""
    log_front = a * math.log(x) - x - log_gamma_a
    if x < a + 1.0:  # series: sum x^n / (a (a+1) ... (a+n))
        term = total = 1.0 / a
        n = 0
        while abs(term) > abs(total) * 1e-17:
            n += 1
            term *= x / (a + n)
            total += term
        lower = total * math.exp(log_front)
        return lower, 1.0 - lower
    tiny = 1e-300  # continued fraction for Q = 1 - P, modified Lentz
    b = x + 1.0 - a
    c, d = 1.0 / tiny, 1.0 / b
    f = d
    for i in range(1, 10_000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        f *= d * c
        if abs(d * c - 1.0) < 1e-16:
            break
    upper = math.exp(log_front) * f
    return 1.0 - upper, upper


def mean_and_stderr(x: FloatArray) -> tuple[float, float]:
    """The mean of a correlated series and its standard error, stderr^2 =
    var * tau / K, with the integrated autocorrelation time tau from Geyer's
    initial positive sequence (sums of adjacent autocorrelation pairs while
    they stay positive; measured here on NEES series, it matches the spread of
    run means across seeds better than a fixed window). NaN entries are left
    out; (nan, nan) for fewer than 4 values."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    K = x.size
    if K < 4:
        return float("nan"), float("nan")
    d = x - x.mean()
    with np.errstate(over="ignore", invalid="ignore"):  # (a diverged filter's NEES of 1e300: no warning)
        var = float(d @ d) / K
    if not math.isfinite(var):  # (the spread overflows: the mean says nothing)
        return float(x.mean()), math.inf
    if var == 0.0:
        return float(x.mean()), 0.0
    f = np.fft.rfft(d, 2 * K)
    acf = np.fft.irfft(f * np.conj(f))[:K] / (var * K)  # rho(0) = 1
    pairs = acf[: 2 * (K // 2)].reshape(-1, 2).sum(axis=1)  # rho(2m) + rho(2m + 1)
    stop = int(np.argmax(pairs <= 0)) if (pairs <= 0).any() else pairs.size
    tau = max(1.0, 2.0 * float(pairs[:stop].sum()) - 1.0)
    return float(x.mean()), math.sqrt(var * tau / K)


def nees_verdict(mean_nees: float, stderr: float, dim: int = STATE_DIM) -> str:
    """Whether a filter's covariance matches its errors: ``consistent`` if the
    run's mean NEES is within 1.96 standard errors of ``dim`` (a 95 % test of
    the mean), else ``pessimistic`` (below: the covariance is larger than the
    errors, its 2-sigma ellipses wider than they need be) or ``optimistic``
    (above: the covariance is too small). ``unknown`` where either is not
    finite, and where the mean passes only because the test cannot tell: its
    interval, +- 1.96 standard errors, is wider than ``dim`` itself (a series
    that spans orders of magnitude, as a diverging filter's does)."""
    if not (math.isfinite(mean_nees) and math.isfinite(stderr)):
        return "unknown"
    if abs(mean_nees - dim) <= 1.96 * stderr:
        return "consistent" if 1.96 * stderr < dim else "unknown"
    return "pessimistic" if mean_nees < dim else "optimistic"


class TeamTick(NamedTuple):
    """Team-level quantities at one tick.

    error: (N,) ||q_xi - q_hat_i||, m. mean_error: its mean, m.
    min_pair_distance: closest pair, m (inf for one UAV); min_pair: its (i, j).
    max_initial_link_distance: largest ||q_i - q_j|| over the links of G_0, m.
    lambda2: algebraic connectivity of G(q), NaN on ticks where it is not sampled.
    centre_target_distance: ||mean_i q_i - q_xi||, m. n_links: links of G(q).
    state_error, nees: (N,) the full-state error and NEES (see
    :class:`EstimateSeries`); mean_state_error, mean_nees: their means.
    pairs_within_r: pairs of UAVs at most r apart; initial_links_beyond_R: links
    of G_0 longer than R (each claim's extent, where the closest pair and the
    longest link give only its worst case; None where r and R were not given).
    """

    error: FloatArray
    mean_error: float
    min_pair_distance: float
    min_pair: tuple[int, int]
    max_initial_link_distance: float
    lambda2: float
    centre_target_distance: float
    n_links: int
    state_error: FloatArray
    mean_state_error: float
    nees: FloatArray
    mean_nees: float
    pairs_within_r: int | None = None
    initial_links_beyond_R: int | None = None


class TeamSeries(NamedTuple):
    """The fields of :class:`TeamTick` over K ticks: error, state_error and
    nees (K, N), min_pair (K, 2), every other field (K,)."""

    error: FloatArray
    mean_error: FloatArray
    min_pair_distance: FloatArray
    min_pair: IntArray
    max_initial_link_distance: FloatArray
    lambda2: FloatArray
    centre_target_distance: FloatArray
    n_links: IntArray
    state_error: FloatArray
    mean_state_error: FloatArray
    nees: FloatArray
    mean_nees: FloatArray
    pairs_within_r: IntArray | None = None
    initial_links_beyond_R: IntArray | None = None

    def at(self, k: int) -> TeamTick:
        """Tick k as a :class:`TeamTick` (Python scalars)."""
        return TeamTick(
            self.error[k],
            float(self.mean_error[k]),
            float(self.min_pair_distance[k]),
            (int(self.min_pair[k][0]), int(self.min_pair[k][1])),
            float(self.max_initial_link_distance[k]),
            float(self.lambda2[k]),
            float(self.centre_target_distance[k]),
            int(self.n_links[k]),
            self.state_error[k],
            float(self.mean_state_error[k]),
            self.nees[k],
            float(self.mean_nees[k]),
            None if self.pairs_within_r is None else int(self.pairs_within_r[k]),
            None if self.initial_links_beyond_R is None else int(self.initial_links_beyond_R[k]),
        )

    @classmethod
    def concat(cls, parts: Sequence[TeamSeries]) -> TeamSeries:
        """Consecutive series joined along the tick axis."""
        if not parts:
            e, e2 = np.empty(0), np.empty((0, 0))
            return cls(e2, e, e, np.empty((0, 2), np.intp), e, e, e, np.empty(0, np.intp), e2, e, e2, e)
        joined: list[Any] = [  # (a count some parts have not, as of a log from before it: None)
            None if any(p[f] is None for p in parts) else np.concatenate([p[f] for p in parts])
            for f in range(len(cls._fields))
        ]
        return cls(*joined)


def live_mean(x: FloatArray, alive: np.ndarray | None) -> FloatArray:
    """The mean over the live UAVs of a per-UAV quantity: x (K, N), alive (K, N)
    or None (every UAV) -> (K,); NaN at a tick with no UAV alive. The one
    definition of "the team's mean" (the claims are about the live UAVs)."""
    if alive is None:
        plain: FloatArray = np.asarray(x).mean(axis=1)
        return plain
    with np.errstate(invalid="ignore", divide="ignore"):
        out: FloatArray = np.where(alive, x, 0.0).sum(axis=1) / alive.sum(axis=1)
    return out


def team_series(
    q: FloatArray,
    target: FloatArray,
    x_hat: FloatArray,
    M: FloatArray,
    graphs: Sequence[Graph],
    initial: Graph,
    lambda2: Sequence[float] | FloatArray,
    alive: np.ndarray | None = None,
    bands: tuple[float, float] | None = None,
) -> TeamSeries:
    """:class:`TeamSeries` of K ticks at once, vectorised over ticks and UAVs.

    q: (K, N, 2) m; target: (K, 4); x_hat: (K, N, 4); M: (K, N, 4, 4) the
    estimates' covariances; graphs: the K graphs
    G(q_k); initial: G_0 (the links to keep); lambda2: (K,) lambda_2 of each
    graph (NaN where not sampled); alive: (K, N) the UAVs not failed (None:
    all). The team's quantities are over the live UAVs (the paper's claims
    are about them): the means of the errors, the closest pair, the initial
    links whose two UAVs are alive, the team's centre. The per-UAV errors
    keep every UAV. bands: (r, R), m, for the counts of pairs within r and of
    initial links beyond R (None: left out).
    """
    est = estimate_series(x_hat, M, target)
    err = est.error  # (K, N)
    K, n = err.shape
    if alive is not None and alive.all():
        alive = None
    if alive is not None:
        est = est._replace(
            mean_error=live_mean(est.error, alive),
            mean_state_error=live_mean(est.state_error, alive),
            mean_nees=live_mean(est.nees, alive),
        )
    dmin, pair = np.empty(K), np.zeros((K, 2), np.intp)
    for k, g in enumerate(graphs):  # over ticks: each graph has its own links
        if g.dist.size:
            e = int(g.dist.argmin())
            dmin[k], pair[k] = g.dist[e], (g.a[e], g.b[e])
        elif n > 1 and (alive is None or alive[k].sum() > 1):  # nobody within R: search all of them
            ids = np.arange(n) if alive is None else alive[k].nonzero()[0]
            i, j, dmin[k] = closest_pair(q[k, ids])
            pair[k] = ids[i], ids[j]
        else:
            dmin[k] = np.inf
    R = math.inf if bands is None else bands[1]
    beyond = np.zeros(K, np.intp)
    if initial.a.size and initial.scatter is None:  # a large team: one compiled pass
        from .kernels import max_link_distance

        max_link, beyond = max_link_distance(q, initial.a, initial.b, alive, R)  # (a link to a failed UAV: below)
    elif initial.a.size:
        d0 = q[:, initial.b] - q[:, initial.a]  # q_b - q_a over the links of G_0, kept or not
        lengths = np.hypot(d0[..., 0], d0[..., 1])
        if alive is not None:  # a link to a failed UAV is no longer the team's to keep
            lengths = np.where(alive[:, initial.a] & alive[:, initial.b], lengths, 0.0)
        max_link = lengths.max(axis=1)
        beyond = np.count_nonzero(lengths > R, axis=1)
    else:
        max_link = np.zeros(K)
    cx, cy = live_mean(q[..., 0], alive), live_mean(q[..., 1], alive)
    centre = np.hypot(cx - target[:, 0], cy - target[:, 1])
    n_links = np.array([g.n_links for g in graphs], dtype=np.intp)
    return TeamSeries(
        err,
        est.mean_error,
        dmin,
        pair,
        max_link,
        np.asarray(lambda2, float),
        centre,
        n_links,
        est.state_error,
        est.mean_state_error,
        est.nees,
        est.mean_nees,
        None if bands is None else np.array([np.count_nonzero(g.dist <= bands[0]) for g in graphs], np.intp),
        None if bands is None else np.asarray(beyond, np.intp),
    )


def team_tick(
    q: FloatArray,
    target: FloatArray,
    x_hat: FloatArray,
    M: FloatArray,
    graph: Graph,
    initial: Graph,
    lambda2: float,
    alive: np.ndarray | None = None,
) -> TeamTick:
    """One tick's :class:`TeamTick`: :func:`team_series` of that tick alone.
    q: (N, 2) m; target: (4,); x_hat: (N, 4); M: (N, 4, 4); alive: (N,) the
    UAVs not failed, the team the metrics are over (None: all)."""
    live = None if alive is None else np.asarray(alive, bool)[None]
    return team_series(q[None], target[None], x_hat[None], M[None], [graph], initial, [lambda2], live).at(0)


#: Live x failed pairs a tick beyond which :func:`closest_to_failed` searches a k-d tree.
CLOSEST_TO_FAILED_DENSE_MAX_PAIRS = 1 << 16


def closest_to_failed(q: FloatArray, alive: np.ndarray) -> FloatArray:
    """How close a live UAV came to a failed one at each of K ticks: q (K, N, 2)
    m, alive (K, N) bool -> (K,) m, the least ||q_i - q_j|| over i alive and j
    failed; NaN at a tick with no failed UAV (or none alive).

    A failed UAV keeps flying, silent (its airframe is still there), but it
    leaves G(q), so the closest pair of the team (over G(q)'s live UAVs) does
    not see it: this is the number that says whether a live UAV flew into it.
    """
    K = q.shape[0]
    out = np.full(K, np.nan)
    for k in np.flatnonzero(alive.any(axis=1) & ~alive.all(axis=1)):  # (the ticks after a failure only)
        live, failed = q[k, alive[k]], q[k, ~alive[k]]
        if live.shape[0] * failed.shape[0] <= CLOSEST_TO_FAILED_DENSE_MAX_PAIRS:
            dx = live[:, 0, None] - failed[None, :, 0]
            dy = live[:, 1, None] - failed[None, :, 1]
            out[k] = math.sqrt(float(np.min(dx * dx + dy * dy)))
        else:  # (hundreds failed in a large team: a tree of the failed, queried by the live)
            from scipy.spatial import cKDTree

            out[k] = float(cKDTree(failed).query(live, k=1)[0].min())
    return out


#: The paper's claims, as tests on one run's summary (and its scenario).
CLAIMS = {
    "links_kept": "every initial link stays within R",
    "no_pair_closer_than_r": "no two UAVs closer than the safety distance r",
    "bounded_error": "mean estimation error after 10 s stays below 3 sigma_0",
    "group_follows_target": "mean distance of the group centre from the target after 10 s below R",
}


def claims(summary: Mapping[str, object], sigma0_m: float, R: float) -> dict[str, bool | None]:
    """Pass/fail of each of :data:`CLAIMS` for one run's summary; None for a
    claim the run cannot judge: the two about the time after 10 s, in a run
    that ends by then (it has no tick after 10 s)."""

    def at_most(v: object, bound: float) -> bool | None:
        if not isinstance(v, int | float) or isinstance(v, bool) or v != v:  # (None or NaN: no tick after 10 s)
            return None
        return bool(v <= bound)

    return {
        "links_kept": bool(summary["initial_links_kept"]),
        "no_pair_closer_than_r": bool(summary["safety_distance_kept"]),
        "bounded_error": at_most(summary.get("max_mean_error_after_10s_m"), 3.0 * sigma0_m),
        "group_follows_target": at_most(summary.get("mean_centre_target_distance_after_10s_m"), R),
    }


def claim_word(holds: bool | None) -> str:
    """How a claim's verdict reads: pass, FAIL, or n/a (the run cannot judge it, see :func:`claims`)."""
    return "n/a" if holds is None else "pass" if holds else "FAIL"
