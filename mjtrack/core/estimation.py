"""Estimators of the target's state, all UAVs at once, behind one interface.

Every estimator has ``update(z, rho, graph, inbox=None, detected=None) ->
(x_hat (N, 4), M (N, 4, 4))`` (each UAV's posterior estimate and covariance
this tick) and ``predict()`` (to the next tick); :func:`make_estimator` builds
one by name. ``inbox`` (a :class:`~mjtrack.core.comms.Inbox`) is what each
UAV received from its neighbours when the network is imperfect (None: every
neighbour of ``graph``, this tick); ``detected`` (N,) marks the UAVs that have
a measurement this tick (None: all), the others update by prediction alone:

* ``kcf``: the paper's distributed Kalman consensus filter (below), the default;
* ``local``: each UAV's own Kalman filter, no consensus (the KCF with eps = 0);
* ``centralized``: one Kalman filter fusing every UAV's measurement each tick,
  the optimal reference (not distributed: it reads every measurement); every
  UAV uses its estimate;
* ``icf``: the information-weighted consensus filter of Kamal, Farrell and
  Roy-Chowdhury (IEEE TAC 2013), which averages information over
  ``iterations`` consensus rounds and keeps a consistent covariance on a
  connected team of all N UAVs (it divides the averaged information by N:
  with failed UAVs or a split graph fewer take part, and it is optimistic).

The Kalman consensus filter (KCF) of Eqs. (3)-(5), discretised.

The paper states the filter in continuous time (after Olfati-Saber 2007) and
simulates it at T. We use Olfati-Saber's discrete KCF (2009, Algorithm 1)
restricted, as the paper's Eq. (3) is, to each UAV's *own* measurement plus
its current neighbours' estimates. Per tick, for every UAV i at once:

  update   K_i = P_i H^T (H P_i H^T + R_i)^-1                       (Eq. 4)
           M_i = P_i - K_i (H P_i H^T + R_i) K_i^T = P_i - K_i H P_i
               = (P_i^-1 + H^T R_i^-1 H)^-1
           x_hat_i = x_bar_i + K_i (z_i - H x_bar_i)
                     + gamma_i M_i sum_{j in N_i} (x_bar_j - x_bar_i)    (Eq. 3)
           gamma_i = eps / (1 + ||M_i||_F)   [/ max(1, |N_i|)]
  predict  x_bar_i <- A x_hat_i,  P_i <- A M_i A^T + B Q B^T            (Eq. 5)

Why this form: its prediction is exact for the linear-Gaussian target
between ticks (the open-loop part of Eq. 5, integrated over T with the
discretised B, is the Riccati prediction above; the continuous-time
consensus and innovation terms of Eq. 5 become the sampled update), and the
Frobenius normalisation makes gamma_i M_i a bounded step (||gamma M|| < eps)
whatever the covariance's scale. Dividing by the degree as well keeps the
consensus step a contraction when a UAV has many neighbours (eps / |N_i| per
neighbour), which the plain form is not once |N_i| eps > 1. With eps = 0
each UAV runs a textbook Kalman filter on its own measurements.

The measurement update uses the covariance form (a 2 x 2 inverse, no
inversion of P); it equals the information form above exactly in exact
arithmetic. Neighbour sums are over the graph's links (``network.disagreement``),
so UAV i reads only x_bar_j of its current neighbours j: locality is a
property of the data flow, and a test checks it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .comms import Inbox
from .network import DENSE_MAX_N, Graph, disagreement

__all__ = [
    "kcf_update",
    "kcf_predict",
    "KalmanConsensusFilter",
    "CentralizedKalmanFilter",
    "InformationConsensusFilter",
    "Estimator",
    "make_estimator",
    "ESTIMATORS",
]

#: The estimators :func:`make_estimator` builds.
ESTIMATORS = ("kcf", "local", "centralized", "icf")


def kcf_update(
    x_bar: np.ndarray,
    P: np.ndarray,
    z: np.ndarray,
    rho: np.ndarray,
    graph: Graph,
    eps: float,
    degree_normalised: bool = True,
    inbox: Inbox | None = None,
    detected: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Measurement and consensus update of all N filters.

    Args:
        x_bar: (N, 4) prior estimates [q, p] (m, m/s).
        P: (N, 4, 4) prior covariances.
        z: (N, 2) measurements of target position (m).
        rho: (N,) measurement variances, R_i = rho_i I_2 (m^2).
        graph: current proximity graph (neighbours N_i).
        eps: consensus gain eps (dimensionless, >= 0).
        degree_normalised: divide gamma_i by max(1, |N_i|).
        inbox: the neighbours' estimate messages each UAV received (their
            priors x_bar_j, brought to now or as sent); None: every neighbour
            of ``graph``, exact. The consensus sum and |N_i| then go over the
            messages received.
        detected: (N,) which UAVs measured the target this tick; the others
            (a missed detection) skip the measurement update: K_i = 0, M_i = P_i.
    Returns:
        x_hat: (N, 4) posterior estimates; M: (N, 4, 4) posterior covariances.
    """
    if graph.scatter is None:  # a large team: the per-agent algebra as one compiled pass (numba: large teams only)
        from . import kernels

        dis, degree = _consensus_sums(x_bar, graph, eps, inbox)
        return kernels.kcf_local_update(x_bar, P, z, rho, detected, dis, degree, eps, degree_normalised)
    # S_i = H P_i H^T + R_i, (N, 2, 2): H selects the position block and S is
    # symmetric, so its inverse is the 2 x 2 adjugate over the determinant.
    s00, s01, s11 = P[:, 0, 0] + rho, P[:, 0, 1], P[:, 1, 1] + rho
    S_inv = np.empty((P.shape[0], 2, 2))
    S_inv[:, 0, 0], S_inv[:, 1, 1], S_inv[:, 0, 1] = s11, s00, -s01
    S_inv[:, 1, 0] = S_inv[:, 0, 1]
    det = s00 * s11 - s01 * s01
    innovation = z - x_bar[:, :2]  # z_i - H x_bar_i
    if detected is not None:  # no measurement: no gain (S_i^-1 = 0), so M_i = P_i exactly, and no innovation
        det = np.where(detected, det, np.inf)
        innovation = np.where(detected[:, None], innovation, 0.0)  # (z is NaN there)
    S_inv /= det[:, None, None]
    HP = P[:, :2, :]  # (N, 2, 4)
    Kt = S_inv @ HP  # K_i^T = (H P H^T + R)^-1 H P, Eq. (4) transposed (P symmetric), (N, 2, 4)
    M = P - HP.transpose(0, 2, 1) @ Kt  # P - K H P
    M = 0.5 * (M + M.transpose(0, 2, 1))  # exact symmetry (round-off would otherwise accumulate)

    x_hat = x_bar + (innovation[:, None, :] @ Kt)[:, 0]  # x_bar + K (z - H x_bar)
    dis, degree = _consensus_sums(x_bar, graph, eps, inbox)
    if dis is not None:
        gamma = eps / (1.0 + np.sqrt(np.add.reduce(M * M, axis=(1, 2))))  # eps / (1 + ||M_i||_F)
        if degree_normalised:
            gamma /= np.maximum(degree, 1)
        # gamma_i M_i sum(...), as a row times M_i (M_i is symmetric)            Eq. (3)
        x_hat += ((gamma[:, None] * dis)[:, None, :] @ M)[:, 0]
    return x_hat, M


def _consensus_sums(
    x_bar: np.ndarray, graph: Graph, eps: float, inbox: Inbox | None
) -> tuple[np.ndarray | None, np.ndarray]:
    """The consensus sums of Eq. (3), sum_{j in N_i} (x_bar_j - x_bar_i) (N, 4),
    over the neighbours of ``graph`` or over the priors received in ``inbox``,
    and the |N_i| (N,) that normalise gamma_i; None for the sums when there is
    no consensus term (eps = 0, or nothing to sum)."""
    if inbox is None:
        if eps > 0.0 and graph.a.size:
            return disagreement(graph, x_bar), graph.degree
        return None, graph.degree
    if eps > 0.0 and inbox.i.size:
        if inbox.n > DENSE_MAX_N:  # a large team: one compiled pass (numba: large teams only)
            from .kernels import message_disagreement

            return message_disagreement(inbox.i, inbox.x, x_bar, inbox.n)
        return inbox.sum(inbox.x - x_bar.take(inbox.i, axis=0)), inbox.degree
    return None, inbox.degree


def kcf_predict(
    x_hat: np.ndarray, M: np.ndarray, A: np.ndarray, BQBt: np.ndarray, AkA_T: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Time update of all N filters (Eq. 5 over one period T).

    x_hat: (N, 4); M: (N, 4, 4); A: (4, 4); BQBt: (4, 4) = B Q B^T;
    AkA_T: (16, 16) (A kron A)^T, precomputed by the caller (else built here).
    Returns x_bar (N, 4), P (N, 4, 4).
    """
    n = M.shape[0]
    if n > DENSE_MAX_N:  # a large team: one compiled pass over the agents (numba: large teams only)
        from . import kernels

        return kernels.kcf_time_update(x_hat, M, A, BQBt)
    x_bar = x_hat @ A.T
    # A M_i A^T for all i as one product on the flattened covariances:
    # vec(A M A^T) = (A kron A) vec(M) in row-major order.
    if AkA_T is None:
        AkA_T = np.kron(A, A).T
    P = (M.reshape(n, 16) @ AkA_T).reshape(n, 4, 4) + BQBt
    P += P.transpose(0, 2, 1)
    P *= 0.5
    return x_bar, P


@dataclass
class KalmanConsensusFilter:
    """Stateful wrapper holding every UAV's prior (x_bar, P) between ticks.

    A: (4, 4) and B: (4, 2) of the target model; Q: (2, 2) process noise
    covariance ((m/s^2)^2); x0: (N, 4) initial estimates; P0: (4, 4) or
    (N, 4, 4) initial covariance.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    eps: float
    degree_normalised: bool
    x_bar: np.ndarray
    P: np.ndarray
    method: str = "kcf"
    distributed: bool = True

    @classmethod
    def create(
        cls,
        A: np.ndarray,
        B: np.ndarray,
        Q: np.ndarray,
        eps: float,
        degree_normalised: bool,
        x0: np.ndarray,
        P0: np.ndarray,
    ) -> KalmanConsensusFilter:
        x0 = np.array(x0, dtype=float)
        P0 = np.broadcast_to(np.asarray(P0, dtype=float), (x0.shape[0], 4, 4)).copy()
        return cls(np.asarray(A), np.asarray(B), np.asarray(Q), float(eps), bool(degree_normalised), x0, P0)

    @property
    def BQBt(self) -> np.ndarray:
        """B Q B^T (4, 4), computed once at construction."""
        BQBt: np.ndarray = self._BQBt
        return BQBt

    def update(
        self,
        z: np.ndarray,
        rho: np.ndarray,
        graph: Graph,
        inbox: Inbox | None = None,
        detected: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Posterior (x_hat, M) for this tick; the prior is kept until :meth:`predict`."""
        self.x_hat, self.M = kcf_update(
            self.x_bar, self.P, z, rho, graph, self.eps, self.degree_normalised, inbox, detected
        )
        return self.x_hat, self.M

    def predict(self) -> None:
        """Advance the prior to the next tick from the last posterior."""
        self.x_bar, self.P = kcf_predict(self.x_hat, self.M, self.A, self._BQBt, self._AkA_T)

    def __post_init__(self) -> None:
        self._BQBt = self.B @ self.Q @ self.B.T
        self._AkA_T = np.ascontiguousarray(np.kron(self.A, self.A).T)


class Estimator(Protocol):
    """What the loop needs of an estimator (see the module doc): its
    ``method``, whether it is ``distributed`` (each UAV its own prior, which
    it broadcasts), and its prior ``x_bar`` ((N, 4), or (4,) for one shared filter)."""

    method: str
    distributed: bool
    x_bar: np.ndarray

    def update(
        self,
        z: np.ndarray,
        rho: np.ndarray,
        graph: Graph,
        inbox: Inbox | None = None,
        detected: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]: ...

    def predict(self) -> None: ...


def _kf_gain_update(x_bar: np.ndarray, P: np.ndarray, z: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """One Kalman update of one filter with a position measurement z (2,) of
    variance r I_2 (covariance form); x_bar (4,), P (4, 4)."""
    S = P[:2, :2] + r * np.eye(2)
    Kt = np.linalg.solve(S, P[:2, :])  # K^T = S^-1 H P (S and P symmetric), (2, 4)
    M: np.ndarray = P - P[:, :2] @ Kt
    x: np.ndarray = x_bar + (z - x_bar[:2]) @ Kt
    return x, 0.5 * (M + M.T)


@dataclass
class CentralizedKalmanFilter:
    """One filter that fuses every UAV's measurement each tick (the optimal
    reference: it is not distributed). Its estimate is every UAV's.

    The N measurements z_i with R_i = rho_i I_2 are one measurement of the
    target's position, z = sum(z_i / rho_i) / s with variance 1 / s,
    s = sum 1 / rho_i: the information form's sum over the stacked
    measurements, Y = P^-1 + sum_i H^T R_i^-1 H, y = P^-1 x_bar + sum_i
    H^T R_i^-1 z_i, exactly (tested against it).

    x0: (N, 4) the UAVs' initial estimates, fused as N independent priors of
    covariance P0: x(0) = their mean, P(0) = P0 / N (``fuse_priors``; else
    P(0) = P0, as if they carried the same information, which is what the
    ICF assumes of its priors).
    """

    A: np.ndarray
    BQBt: np.ndarray
    x_bar: np.ndarray  # (4,)
    P: np.ndarray  # (4, 4)
    n: int
    method: str = "centralized"
    distributed: bool = False

    @classmethod
    def create(
        cls, A: np.ndarray, B: np.ndarray, Q: np.ndarray, x0: np.ndarray, P0: np.ndarray, fuse_priors: bool = True
    ) -> CentralizedKalmanFilter:
        x0 = np.atleast_2d(np.asarray(x0, float))
        n = x0.shape[0]
        P = np.asarray(P0, float) / (n if fuse_priors else 1)
        return cls(np.asarray(A, float), B @ Q @ B.T, x0.mean(axis=0), P, n)

    def update(
        self,
        z: np.ndarray,
        rho: np.ndarray,
        graph: Graph,
        inbox: Inbox | None = None,
        detected: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The fused update (it reads every measurement directly: ``inbox`` does
        not apply); only the UAVs in ``detected`` contribute."""
        if detected is not None:
            z, rho = z[detected], rho[detected]
        if rho.size:
            info = 1.0 / rho  # (N,) 1 / rho_i
            s = float(info.sum())
            z_fused = (info @ z) / s
            self.x_hat, self.M = _kf_gain_update(self.x_bar, self.P, z_fused, 1.0 / s)
        else:  # nobody measured: the prediction stands
            self.x_hat, self.M = self.x_bar.copy(), self.P.copy()
        return np.broadcast_to(self.x_hat, (self.n, 4)), np.broadcast_to(self.M, (self.n, 4, 4))

    def predict(self) -> None:
        self.x_bar = self.A @ self.x_hat
        P = self.A @ self.M @ self.A.T + self.BQBt
        self.P = 0.5 * (P + P.T)


@dataclass
class InformationConsensusFilter:
    """The information-weighted consensus filter (ICF) of Kamal, Farrell and
    Roy-Chowdhury (2013, Algorithm 1), all UAVs at once.

    Each UAV i holds a prior x_bar_i and its information J_i = P_i^-1. Per tick:

      V_i(0) = J_i / N + H^T R_i^-1 H,   v_i(0) = J_i x_bar_i / N + H^T R_i^-1 z_i
      L times:  v_i <- v_i + sum_{j in N_i} w_ij (v_j - v_i)   (and V_i likewise)
      x_hat_i = V_i^-1 v_i,   M_i = (N V_i)^-1
      predict:  x_bar_i = A x_hat_i,   J_i = (A M_i A^T + B Q B^T)^-1

    The weights are Metropolis-Hastings', w_ij = 1 / (1 + max(|N_i|, |N_j|)),
    which each pair of neighbours can compute from their two degrees and make
    the averaging converge on any connected graph (the paper uses a uniform
    rate eps < 1 / max degree, which needs the whole graph's maximum). As the
    iterations grow on a connected graph, v_i and V_i reach the team's averages,
    and x_hat_i the centralised estimate when the priors agree; N is the team's
    size, known to every UAV. With few iterations on a sparse graph a UAV's own
    measurement is over-weighted (the method's known limit).
    """

    A: np.ndarray
    BQBt: np.ndarray
    x_bar: np.ndarray  # (N, 4)
    J: np.ndarray  # (N, 4, 4)
    iterations: int
    method: str = "icf"
    distributed: bool = True
    _n: int = field(init=False)

    def __post_init__(self) -> None:
        self._n = self.x_bar.shape[0]

    @classmethod
    def create(
        cls, A: np.ndarray, B: np.ndarray, Q: np.ndarray, x0: np.ndarray, P0: np.ndarray, iterations: int
    ) -> InformationConsensusFilter:
        x0 = np.array(x0, dtype=float)
        P0 = np.broadcast_to(np.asarray(P0, dtype=float), (x0.shape[0], 4, 4))
        return cls(np.asarray(A, float), B @ Q @ B.T, x0, np.linalg.inv(P0), int(iterations))

    def update(
        self,
        z: np.ndarray,
        rho: np.ndarray,
        graph: Graph,
        inbox: Inbox | None = None,
        detected: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One tick: the UAVs' information, then ``iterations`` consensus
        rounds over ``graph``, or over the links whose packet arrived this tick
        (``inbox`` entries of age 0: the rounds happen within the tick, so a
        held or late message cannot take part)."""
        n = self._n
        if detected is not None:  # no measurement, no information: R_i^-1 = 0
            rho = np.where(detected, rho, np.inf)
            z = np.where(detected[:, None], z, 0.0)
        V = self.J / n  # (N, 4, 4)
        V[:, 0, 0] += 1.0 / rho  # + H^T R_i^-1 H
        V[:, 1, 1] += 1.0 / rho
        v = (self.J @ self.x_bar[:, :, None])[:, :, 0] / n  # (N, 4)
        v[:, :2] += z / rho[:, None]  # + H^T R_i^-1 z_i
        if self.iterations and inbox is None and graph.a.size:
            deg = graph.degree
            w = 1.0 / (1.0 + np.maximum(deg[graph.a], deg[graph.b]))  # Metropolis-Hastings, (L,)
            state = np.concatenate([v, V.reshape(n, 16)], axis=1)  # (N, 20): one exchange a round
            for _ in range(self.iterations):
                state = state + disagreement(graph, state, w)
            v, V = state[:, :4], state[:, 4:].reshape(n, 4, 4)
        elif self.iterations and inbox is not None and inbox.i.size:
            fresh = inbox.age == 0
            i, j = inbox.i[fresh], inbox.j[fresh]  # i heard j this tick
            deg = np.bincount(i, minlength=n)
            w = 1.0 / (1.0 + np.maximum(deg[i], deg[j]))  # each receiver's Metropolis weight, (E,)
            state = np.concatenate([v, V.reshape(n, 16)], axis=1)
            for _ in range(self.iterations):
                step = w[:, None] * (state.take(j, axis=0) - state.take(i, axis=0))
                state = state + np.stack([np.bincount(i, weights=step[:, c], minlength=n) for c in range(20)], 1)
            v, V = state[:, :4], state[:, 4:].reshape(n, 4, 4)
        V = 0.5 * (V + V.transpose(0, 2, 1))
        Vinv = np.linalg.inv(V)
        self.x_hat = (Vinv @ v[:, :, None])[:, :, 0]
        self.M = Vinv / n
        return self.x_hat, self.M

    def predict(self) -> None:
        n = self._n
        self.x_bar = self.x_hat @ self.A.T
        P = (self.M.reshape(n, 16) @ np.kron(self.A, self.A).T).reshape(n, 4, 4) + self.BQBt
        self.J = np.linalg.inv(0.5 * (P + P.transpose(0, 2, 1)))


def make_estimator(
    method: str,
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    x0: np.ndarray,
    P0: np.ndarray,
    eps: float = 0.5,
    degree_normalised: bool = True,
    iterations: int = 5,
    independent_priors: bool = True,
) -> Estimator:
    """The estimator called ``method`` (one of :data:`ESTIMATORS`) for N UAVs.

    A (4, 4), B (4, 2): the target model; Q (2, 2): its process noise;
    x0 (N, 4), P0 (4, 4): the UAVs' initial estimates and covariance;
    eps, degree_normalised: the KCF's consensus gain; iterations: the ICF's
    consensus rounds per tick; independent_priors: whether the N initial
    estimates are independent draws (the centralised filter then fuses them,
    P(0) = P0 / N), or one estimate that every UAV holds (P(0) = P0).
    """
    if method == "kcf":
        return KalmanConsensusFilter.create(A, B, Q, eps, degree_normalised, x0, P0)
    if method == "local":
        f = KalmanConsensusFilter.create(A, B, Q, 0.0, degree_normalised, x0, P0)
        f.method = "local"
        return f
    if method == "centralized":
        return CentralizedKalmanFilter.create(A, B, Q, x0, P0, fuse_priors=independent_priors)
    if method == "icf":
        return InformationConsensusFilter.create(A, B, Q, x0, P0, iterations)
    raise ValueError(f"unknown estimator {method!r}; choose one of {', '.join(ESTIMATORS)}")
