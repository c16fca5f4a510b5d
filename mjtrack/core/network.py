"""The proximity graph G(q) of Section 2: who hears whom.

Edges (i, j) with ||q_i - q_j|| <= R, i != j. The graph is held as its
links, each once as (a, b) with a < b, so pairwise quantities are computed
once per link and mirrored; the directed edge list (both directions) is
derived on demand. An agent's neighbourhood sums go over the links
(:func:`link_sum`), never a dense N x N pass.

Neighbour search: all pairs for small teams (N <= DENSE_MAX_N, where one
vectorised pass beats any set-up), a cell list beyond (compiled,
:mod:`.kernels`: O(N + L), links emitted in the same lexicographic order as
the all-pairs path). Neighbourhood sums of differences (:func:`disagreement`)
are one product with the incidence matrix for small teams and one compiled
pass over the links beyond.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

if TYPE_CHECKING:  # (scipy is imported where it is used: small teams' runs never load it, 0.2-0.4 s)
    from scipy import sparse

    from . import kernels

__all__ = [
    "Graph",
    "proximity_graph",
    "NeighbourList",
    "closest_pair",
    "link_sum",
    "laplacian",
    "restricted",
    "algebraic_connectivity",
    "Connectivity",
    "link_diff",
    "disagreement",
    "pair_keys",
    "LinkSet",
    "subgraph",
    "DENSE_MAX_N",
    "DENSE_LAMBDA2_MAX_N",
]

#: Up to this many agents, neighbour search and neighbourhood sums use dense
#: all-pairs / incidence arrays (a handful of numpy calls, no per-call set-up);
#: beyond it, the compiled kernels of :mod:`.kernels` (cell list, one pass per
#: sum) scale better. Measured at N = 4: all-pairs 5.5 us vs a k-d tree 10.8 us.
DENSE_MAX_N = 32

_PAIRS: dict[int, tuple[np.ndarray, ...]] = {}


def _all_pairs(n: int) -> tuple[np.ndarray, ...]:
    """Every pair a < b of n agents in lexicographic order, with the complete
    graph's link operators (see :class:`Graph`) and degrees: (a, b, scatter,
    diff, degree). Cached; callers must not modify them."""
    if n not in _PAIRS:
        a, b = (x.astype(np.intp) for x in np.triu_indices(n, 1))
        scatter = np.zeros((n, a.size))
        scatter[a, np.arange(a.size)], scatter[b, np.arange(a.size)] = 1.0, -1.0
        arrays = (a, b, scatter, np.ascontiguousarray(-scatter.T), np.full(n, n - 1, dtype=np.intp))
        for x in arrays:  # shared by every complete graph of n agents
            x.flags.writeable = False
        _PAIRS[n] = arrays
    return _PAIRS[n]


_SUBSETS: dict[tuple[int, bytes], tuple[np.ndarray, ...]] = {}


_LIVE_PAIRS: dict[bytes, np.ndarray] = {}


def _live_pairs(alive: np.ndarray) -> np.ndarray:
    """(P,) which pairs of :func:`_all_pairs` join two agents marked in
    ``alive`` (N,) bool. Cached by the live set, which changes only when a UAV
    fails (two index gathers and an ``&`` every tick, otherwise)."""
    key = alive.tobytes()
    mask = _LIVE_PAIRS.get(key)
    if mask is None:
        a, b, *_ = _all_pairs(alive.size)
        mask = alive[a] & alive[b]
        mask.flags.writeable = False
        if len(_LIVE_PAIRS) >= 64:  # (bounded)
            _LIVE_PAIRS.clear()
        _LIVE_PAIRS[key] = mask
    return mask


def _link_operators(n: int, keep: np.ndarray) -> tuple[np.ndarray, ...]:
    """(a, b, scatter, diff, degree) of the graph of n agents whose links are
    the pairs ``keep`` (indices into :func:`_all_pairs`). Cached: the link set
    of a small team stays the same for many ticks (and with a failed UAV it
    is never the complete graph), and these depend on it alone; callers must
    not modify them."""
    key = (n, keep.tobytes())
    ops = _SUBSETS.get(key)
    if ops is None:
        a, b, scatter, diff, _ = _all_pairs(n)
        a, b = a.take(keep), b.take(keep)
        ops = (a, b, scatter.take(keep, axis=1), diff.take(keep, axis=0),
               np.bincount(a, minlength=n) + np.bincount(b, minlength=n))  # fmt: skip
        for x in ops:
            x.flags.writeable = False
        if len(_SUBSETS) >= 64:  # (bounded: a team moving through many link sets)
            _SUBSETS.clear()
        _SUBSETS[key] = ops
    return ops


class Graph(NamedTuple):
    """A proximity graph over N agents, held as its L undirected links.

    Attributes:
        n: number of agents N.
        a, b: (L,) the agents of each link, a < b.
        dq: (L, 2) q_b - q_a, m (the pair vector q_ab the controller's forces act along).
        dist: (L,) ||q_b - q_a||, m.
        degree: (N,) |N_i|.
        scatter, diff: for teams up to :data:`DENSE_MAX_N`, the signed
            incidence matrix (N, L) (+1 at a, -1 at b) and minus its
            transpose (L, N), so that :func:`link_sum` and :func:`link_diff`
            are one matrix product each; None for larger teams.
    """

    n: int
    a: np.ndarray
    b: np.ndarray
    dq: np.ndarray
    dist: np.ndarray
    degree: np.ndarray
    scatter: np.ndarray | None = None
    diff: np.ndarray | None = None

    @property
    def n_links(self) -> int:
        """Number of undirected links L."""
        return int(self.a.size)

    def undirected(self) -> tuple[np.ndarray, np.ndarray]:
        """(a, b) with a < b, one entry per link."""
        return self.a, self.b

    @property
    def i(self) -> np.ndarray:
        """(2L,) receiving agent of each directed edge j -> i: the links, then reversed."""
        return np.concatenate([self.a, self.b])

    @property
    def j(self) -> np.ndarray:
        """(2L,) sending agent of each directed edge (a neighbour of ``i``)."""
        return np.concatenate([self.b, self.a])


def pair_keys(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """Unique int64 key of each directed pair (i, j)."""
    keys: np.ndarray = i.astype(np.int64) * n + j
    return keys


class LinkSet:
    """A fixed set of undirected links with O(1) membership per pair.

    A flat N x N boolean table (N = 1024 needs 1 MiB), so a lookup over all
    links of a graph is one multiply-add and one gather, with no sorting or
    hashing. i, j: (L,) the links' agents (either order).
    """

    def __init__(self, n: int, i: np.ndarray, j: np.ndarray):
        self.n = n
        #: (N * N,) bool: True at i * N + j for the links (both orders)
        self.table = np.zeros(n * n, dtype=bool)
        self.table[pair_keys(i, j, n)] = True
        self.table[pair_keys(j, i, n)] = True
        self.i, self.j = np.asarray(i).copy(), np.asarray(j).copy()
        self.size = int(self.i.size)

    def contains(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """(E,) bool: (i[e], j[e]) is one of the links."""
        found: np.ndarray = self.table[np.asarray(i) * self.n + np.asarray(j)]
        return found


#: Up to this many agents :func:`closest_pair` compares every pair (0.7 ms at
#: 256, 11 ms at 1024 against a k-d tree's 0.6 ms); beyond, a k-d tree.
#: (Importing scipy.spatial costs 0.3-0.4 s, more than a whole small run,
#: which otherwise never loads scipy.)
CLOSEST_PAIR_DENSE_MAX_N = 256


def closest_pair(q: np.ndarray) -> tuple[int, int, float]:
    """The two closest of the agents at q (N, 2) m, N >= 2: (i, j, ||q_j - q_i||) with i < j."""
    n = q.shape[0]
    if n < 2:
        raise ValueError(f"closest_pair needs at least 2 agents, got {n}")
    if not np.isfinite(q).all():
        raise ValueError("closest_pair needs finite positions")
    if n <= CLOSEST_PAIR_DENSE_MAX_N:
        dx = q[:, 0, None] - q[None, :, 0]
        dy = q[:, 1, None] - q[None, :, 1]
        d2 = dx * dx + dy * dy
        d2[np.arange(n), np.arange(n)] = np.inf
        i, j = divmod(int(np.argmin(d2)), n)
        return min(i, j), max(i, j), float(np.sqrt(d2[i, j]))
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(q).query(q, k=2)
    i = int(np.argmin(dist[:, 1]))
    j = int(idx[i, 1])
    if j == i:  # (coinciding agents: the tree may list i itself second)
        j = int(idx[i, 0])
    return min(i, j), max(i, j), float(dist[i, 1])


def proximity_graph(q: np.ndarray, R: float, alive: np.ndarray | None = None) -> Graph:
    """G(q): links between agents at most R (m) apart. q: (N, 2), m; alive:
    (N,) bool, only the links between the agents marked (the live UAVs;
    None: all), as :func:`subgraph` of the whole graph would give, in one pass.

    The links are in lexicographic (a, b) order for every team size, so runs
    repeat exactly.
    """
    n = q.shape[0]
    if n <= DENSE_MAX_N:
        a, b, scatter, diff, degree = _all_pairs(n)
        dq = diff @ q  # q_b - q_a of every pair
        d = np.hypot(dq[:, 0], dq[:, 1])
        within = d <= R
        if alive is not None:
            within &= _live_pairs(alive)
        keep = within.nonzero()[0]
        if keep.size < a.size:  # (a complete graph, common in small teams, keeps the cached arrays)
            a, b, scatter, diff, degree = _link_operators(n, keep)
            dq, d = dq.take(keep, axis=0), d.take(keep)
        return Graph(n, a, b, dq, d, degree, scatter, diff)
    from . import kernels  # (numba: loaded by large teams only)

    a, b, dq, d = kernels.pairs_within(q, R, alive)
    degree = np.bincount(a, minlength=n) + np.bincount(b, minlength=n)
    return Graph(n, a, b, dq, d, degree)


class NeighbourList:
    """G(q) tick after tick, with a skin (a Verlet list): the same graphs as
    :func:`proximity_graph`, cheaper for large teams.

    Beyond :data:`DENSE_MAX_N` agents it keeps the pairs within R + ``skin_m``
    of where the agents were when it last searched (the cell list), and each
    call tests only those. That is exact while no agent has moved more than
    skin / 2 since: a pair's distance shrinks by at most the two agents'
    displacements, so a pair farther than R + skin then is farther than R
    now. When one has, or the team's size changes, it searches again. (At
    30 m/s and T = 0.1 s, a 50 m skin lasts 8 ticks or more; the candidates
    are (1 + skin / R)^2, about 1.3x, the links.) Small teams go to
    :func:`proximity_graph` every call, which is cheaper there.
    """

    def __init__(self, R: float, skin_m: float = 50.0) -> None:
        if not skin_m > 0.0:
            raise ValueError(f"skin_m must be positive, got {skin_m}")
        self.R, self.skin = float(R), float(skin_m)
        self._q0: np.ndarray | None = None  # where the agents were at the last search
        self._cand: tuple[np.ndarray, np.ndarray] | None = None
        self.searches = 0  # cell-list searches so far (the rest were candidate tests)

    def __call__(self, q: np.ndarray, alive: np.ndarray | None = None) -> Graph:
        """G(q) over the agents marked in ``alive`` (None: all), as :func:`proximity_graph`."""
        n = q.shape[0]
        if n <= DENSE_MAX_N:
            return proximity_graph(q, self.R, alive)
        from . import kernels

        # (a hair inside skin / 2: no rounding of the distances can then lose a link)
        if (
            self._q0 is None
            or self._q0.shape != q.shape
            or kernels.moved_beyond(q, self._q0, 0.5 * self.skin * (1 - 1e-9))
        ):
            ca, cb, _, _ = kernels.pairs_within(q, self.R + self.skin)
            self._q0, self._cand = np.array(q, dtype=float), (ca, cb)
            self.searches += 1
        assert self._cand is not None
        a, b, dq, d = kernels.pairs_among(*self._cand, q, self.R, alive)
        degree = np.bincount(a, minlength=n) + np.bincount(b, minlength=n)
        return Graph(n, a, b, dq, d, degree)


def subgraph(graph: Graph, keep: np.ndarray) -> Graph:
    """The graph with only the links where ``keep`` (L,) is True (e.g. those
    between UAVs still alive), degrees and link operators to match."""
    if keep.all():
        return graph
    idx = keep.nonzero()[0]
    a, b = graph.a.take(idx), graph.b.take(idx)
    degree = np.bincount(a, minlength=graph.n) + np.bincount(b, minlength=graph.n)
    scatter = graph.scatter.take(idx, axis=1) if graph.scatter is not None else None
    diff = graph.diff.take(idx, axis=0) if graph.diff is not None else None
    return Graph(graph.n, a, b, graph.dq.take(idx, axis=0), graph.dist.take(idx), degree, scatter, diff)


def link_sum(graph: Graph, f: np.ndarray) -> np.ndarray:
    """Neighbourhood sums of an odd pair quantity, from one value per link.

    For each link (a, b) (a < b) ``f`` holds the value at a, and b gets -f:
    out[a] += f, out[b] -= f. Every pair sum of the loop is of this kind
    (q_ab terms, p_b - p_a, x_b - x_a), so it is computed once per link,
    never per directed edge. Small teams multiply by the graph's incidence
    matrix; large ones use one ``bincount`` per column (2x faster than one
    over flattened indices at L = 10k).

    f: (L, d). Returns (N, d).
    """
    out: np.ndarray
    if graph.scatter is not None:
        out = graph.scatter @ f
        return out
    n, a, b = graph.n, graph.a, graph.b
    out = np.stack(
        [
            np.bincount(a, weights=f[:, c], minlength=n) - np.bincount(b, weights=f[:, c], minlength=n)
            for c in range(f.shape[1])
        ],
        axis=1,
    )
    return out


def link_diff(graph: Graph, x: np.ndarray) -> np.ndarray:
    """x_b - x_a for every link (a, b): x (N, d) -> (L, d). The adjoint of
    :func:`link_sum` up to sign: link_sum(g, f) summed against x equals
    -sum(f * link_diff(g, x))."""
    out: np.ndarray = graph.diff @ x if graph.diff is not None else x.take(graph.b, axis=0) - x.take(graph.a, axis=0)
    return out


def disagreement(graph: Graph, x: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """sum_{j in N_i} w_ij (x_j - x_i) for every agent i (minus the weighted
    Laplacian times x): the consensus sums of the filters and the velocity sum
    of the controller's sgn term. x: (N, d); w: (L,) per-link weights (w_ab =
    w_ba), None for 1. Returns (N, d). Equals ``link_sum(graph, w[:, None] *
    link_diff(graph, x))``: for small teams it is that product, beyond it one
    compiled pass over the links."""
    out: np.ndarray
    if graph.scatter is not None:
        f = link_diff(graph, x)
        out = graph.scatter @ (f if w is None else w[:, None] * f)
        return out
    from . import kernels

    return kernels.weighted_disagreement(graph.a, graph.b, x, w, graph.n)


def laplacian(graph: Graph) -> sparse.csr_matrix:
    """L = Delta - A (Section 2), sparse (N, N)."""
    from scipy import sparse

    A = sparse.csr_matrix((np.ones(graph.i.size), (graph.i, graph.j)), shape=(graph.n, graph.n))
    return sparse.diags(graph.degree.astype(float)) - A


def restricted(graph: Graph, nodes: np.ndarray) -> Graph:
    """``graph`` over the agents marked in ``nodes`` (N,) bool alone, renumbered
    in order (every link must join two of them): its Laplacian is the one of
    those agents."""
    if nodes.all():
        return graph
    new = np.cumsum(nodes) - 1  # old index -> index among the kept agents
    a, b = new[graph.a], new[graph.b]
    m = int(nodes.sum())
    degree = np.bincount(a, minlength=m) + np.bincount(b, minlength=m)
    return Graph(m, a, b, graph.dq, graph.dist, degree)


def algebraic_connectivity(graph: Graph, nodes: np.ndarray | None = None) -> float:
    """lambda_2(L), the second-smallest Laplacian eigenvalue; 0 iff disconnected.

    ``nodes`` (N,) bool restricts it to those agents (e.g. the UAVs still
    alive; every link must join two of them). Dense ``eigvalsh`` up to 256
    agents; beyond, the graph is checked for connectivity first (0 if not)
    and lambda_2 comes from shift-invert Lanczos on the sparse Laplacian.
    """
    if nodes is not None:
        graph = restricted(graph, nodes)
    n = graph.n
    if n < 2:
        return 0.0
    if n <= 256:
        L = np.zeros((n, n))
        L[graph.i, graph.j] = -1.0
        L[np.arange(n), np.arange(n)] = graph.degree
        lam = float(np.linalg.eigvalsh(L)[1])
        # A connected graph has lambda_2 >= 4 / (n D) >= 4 / (n (n - 1)) (Mohar; D, its diameter, is below n):
        # 6e-5 at 256 agents. eigvalsh's error is ~1e-13 ||L||, so anything below 1e-6 is a split team's zero
        # with round-off (5e-17 was reported as a positive lambda_2, "connected"), and is exactly 0 here.
        return lam if lam > 1e-6 else 0.0
    L = laplacian(graph)
    from scipy.sparse import csgraph  # (imported here: it costs 40 ms at start-up, and small teams never need it)

    ncomp, _ = csgraph.connected_components(L, directed=False)
    if ncomp > 1:
        return 0.0
    from scipy.sparse.linalg import eigsh

    vals = eigsh(L.tocsc(), k=2, sigma=-1e-3, which="LM", v0=_arpack_start(n), return_eigenvectors=False)
    return float(max(np.sort(vals)[1], 0.0))


def _arpack_start(n: int) -> np.ndarray:
    """ARPACK's starting vector, fixed: without one it draws from a random
    state of its own that every call advances, so lambda_2 of one graph
    depended on what the process had solved before (5 calls on one
    Laplacian: 5 values, apart in the 16th digit), and a test of it failed
    once in a full run, never alone. Runs must repeat exactly."""
    return np.random.default_rng(0).uniform(0.5, 1.5, n)


#: Up to this many agents :class:`Connectivity` solves lambda_2 densely every
#: time (a 64 x 64 ``eigvalsh`` is 0.1 ms); beyond, it warm-starts LOBPCG.
DENSE_LAMBDA2_MAX_N = 64

#: :data:`.kernels.FIEDLER_MAX_BLOCK`, the compiled LOBPCG's largest block
#: (not imported from there: that loads numba, which small teams never need).
_FIEDLER_MAX_BLOCK = 4

#: The preconditioner's factor is incomplete: SuperLU's ILU drops what is
#: below this (relative) in a column. At N = 1024 on the 150 m grid, in the
#: factor's reverse Cuthill-McKee order, it keeps a fifth of the exact factor's
#: entries (13 400 of 67 000) for 7.1 iterations a sample against 5.6, and a
#: sample cost 1.5 against 2.2 ms; 3e-2 took 8.9 iterations (1.6 ms), 1e-1 29
#: (measured as ``python -m mjtrack.bench --only 12`` measures them).
PRECONDITIONER_DROP_TOL = 1e-2

#: Graphs of a mean degree above this go unpreconditioned: their plain
#: iteration converges in about as few iterations as the preconditioned one
#: (N = 1024: the 60 m grid, degree 92-131, 14 against 7) while the factor's
#: solve costs twice the Laplacian product, so each sample cost 2x as much
#: (8.4 against 3.9 ms); on the 150 m grid (degree 19) 7 iterations against
#: 35, 2.8 against 5.3 ms (one run, alternating), and a long chain's (degree
#: 2-4), which the plain iteration did not get to at all, converges warm.
PRECONDITION_MAX_DEGREE = 40.0

#: The preconditioner is rebuilt (from the graph of the sample at hand) once the
#: solves since the last build have needed this many iterations more than the
#: first of them did: a build costs about as much as this many iterations at
#: N = 1024 (5-10 ms), so a stale factor is paid for at most twice. Counted in
#: iterations, not timed, so that a run repeats exactly.
REFACTOR_AFTER_EXTRA_ITERATIONS = 40


def ldl_preconditioner(graph: Graph, shift: float) -> kernels.LDLFactor | None:
    """An incomplete L D L^T factor of L_G + shift I (SuperLU's ILU in reverse
    Cuthill-McKee order with diagonal pivots, dropping below
    :data:`PRECONDITIONER_DROP_TOL`), as :func:`.kernels.fiedler`'s
    preconditioner; None where it has no positive D (an ILU of a
    near-singular matrix can lose it) or SuperLU fails: the solve goes
    unpreconditioned. shift > 0 makes the Laplacian definite."""
    from scipy import sparse
    from scipy.sparse.csgraph import reverse_cuthill_mckee
    from scipy.sparse.linalg import spilu

    from . import kernels

    A = (laplacian(graph) + shift * sparse.identity(graph.n, format="csr")).tocsr()
    # Ordered by reverse Cuthill-McKee (bandwidth), not SuperLU's minimum degree (fill): the triangular
    # solves, most of an iteration's time, then walk neighbouring rows, and a sample cost 10 % less at
    # N = 1024 on the 150 m grid (1.37-1.50 against 1.55-1.64 ms alternating; 7.1 iterations against 6.7).
    rcm = reverse_cuthill_mckee(A, symmetric_mode=True)
    try:
        f = spilu(
            A[rcm][:, rcm].tocsc(), drop_tol=PRECONDITIONER_DROP_TOL, fill_factor=10, permc_spec="NATURAL",
            diag_pivot_thresh=0.0, options={"SymmetricMode": True},
        )  # fmt: skip
    except RuntimeError:  # ("Factor is exactly singular")
        return None
    d = f.U.diagonal()
    if not np.array_equal(f.perm_r, f.perm_c) or not (np.isfinite(d).all() and (d > 0).all()):
        return None
    inv = np.empty_like(rcm)  # row i of L_G is row inv[i] of the reordered matrix, perm_c[inv[i]] of the factor
    inv[rcm] = np.arange(rcm.size)
    perm = f.perm_c[inv]
    L = sparse.tril(f.L, -1, format="csc")  # (the unit diagonal is implied)
    R = L.tocsr()
    i64 = np.int64
    return kernels.LDLFactor(
        perm.astype(i64), L.indptr.astype(i64), L.indices.astype(i64), L.data.astype(float),
        R.indptr.astype(i64), R.indices.astype(i64), R.data.astype(float), 1.0 / d,
    )  # fmt: skip


class Connectivity:
    """lambda_2 of a run's successive graphs, exact where sampled, cheap tick to tick.

    Re-solved only when the link set changes (the Laplacian depends on the
    links alone). For teams beyond :data:`DENSE_LAMBDA2_MAX_N`, a graph that
    is not connected has lambda_2 = 0 (one breadth-first pass); for a
    connected one, LOBPCG (compiled: :func:`.kernels.fiedler`) runs on the
    Laplacian in the complement of the constant vector, started from the
    last solve's ``block`` lowest eigenvectors. While the links stay the
    same it needs no iteration. As a team moves, a few links change every
    tick; on a graph of mean degree up to ``precondition_max_degree`` the
    residuals are then preconditioned by an incomplete factor of an earlier
    sample's shifted Laplacian (:func:`ldl_preconditioner`), rebuilt once it
    has cost :data:`REFACTOR_AFTER_EXTRA_ITERATIONS` iterations more than it
    did fresh: at N = 1024 on the 150 m grid about 6 iterations a sample
    where the plain iteration needs about 25-35 (``python -m mjtrack.bench
    --only 12`` prints them, and the time against a cold shift-invert
    Lanczos solve). It stops when the lowest Ritz value's relative error
    estimate (residual^2 / gap / value) is at most ``rtol``, and the value is
    that vector's exact Rayleigh quotient (an upper bound on lambda_2). A
    solve whose estimate is still above 10 ``rtol`` after ``maxiter``
    iterations starts cold from shift-invert Lanczos (the method of
    :func:`algebraic_connectivity`), which also supplies the vectors, and the
    solves after it back off (start cold at once) for a while. The first
    solve, given the positions ``q``, starts from them (x, y and x y,
    centred: the slowest modes of a geometric graph vary smoothly across
    it), and cold only if that does not converge (at N = 1024 unpreconditioned: 25
    iterations, 5 ms, against 26 ms cold on the 150 m grid; 14, 10 ms against
    140 ms on the 60 m one). The preconditioner changes lambda_2 only in the
    digits below ``rtol``; which factor a sample gets depends on iteration
    counts alone, so a run repeats exactly.
    """

    def __init__(
        self, block: int = 3, rtol: float = 1e-10, maxiter: int = 60, precondition_max_degree: float | None = None
    ) -> None:
        """precondition_max_degree: :data:`PRECONDITION_MAX_DEGREE` unless given (0: never precondition)."""
        if not 1 <= block <= _FIEDLER_MAX_BLOCK:
            raise ValueError(f"block must be 1 to {_FIEDLER_MAX_BLOCK}, got {block}")
        self.precondition_max_degree = (
            PRECONDITION_MAX_DEGREE if precondition_max_degree is None else float(precondition_max_degree)
        )
        self._key: tuple[Any, ...] | None = None
        self._value = float("nan")
        self.block, self.rtol, self.maxiter = block, rtol, maxiter
        self._X: np.ndarray | None = None  # (block, N) the last solve's eigenvectors, a row each
        self.cold_starts = 0
        self.iterations = 0  # LOBPCG iterations over all warm solves
        self.factor_builds = 0  # preconditioners built (ldl_preconditioner)
        self._failed = 0  # warm solves in a row that fell back cold
        self._skip = 0  # solves left to start cold without trying warm
        self._factor: kernels.LDLFactor | None = None
        self._factor_n = -1  # the team size the factor is of (-1: none built)
        self._fresh = -1  # iterations of the first solve with this factor (-1: none yet)
        self._extra = 0  # iterations beyond _fresh, summed over the solves since the factor's build

    def __call__(self, graph: Graph, nodes: np.ndarray | None = None, q: np.ndarray | None = None) -> float:
        """lambda_2 of ``graph`` (over ``nodes`` only, if given: see :func:`algebraic_connectivity`);
        q: (N, 2) the agents' positions, m, to start the first solve from (see the class doc)."""
        key = (graph.n, graph.a.tobytes(), graph.b.tobytes(), None if nodes is None else nodes.tobytes())
        if key != self._key:
            if nodes is not None:  # a team with failed UAVs: over the live ones (warm again from the next sample)
                graph = restricted(graph, nodes)
                q = None if q is None else q[nodes]
            if graph.n <= max(DENSE_LAMBDA2_MAX_N, self.block + 2):
                value = algebraic_connectivity(graph)
            else:
                value = self._warm(graph, q)
            self._key, self._value = key, value
        return self._value

    def _warm(self, graph: Graph, q: np.ndarray | None = None) -> float:
        from . import kernels

        n = graph.n
        start = self._X if self._X is not None and self._X.shape[1] == n else None
        seeded = start is None and q is not None and not self._skip
        if seeded:  # the first solve (or the team's size changed): from the positions' smooth modes
            assert q is not None
            c = q - q.mean(axis=0)
            x, y = c.T
            L = max(float(np.abs(c).max()), 1.0)
            modes = [x, y, x * y / L, (x * x - y * y) / L]  # (_FIEDLER_MAX_BLOCK of them)
            start = np.ascontiguousarray(modes[: self.block])
        if self._skip:  # (backing off: see below)
            self._skip -= 1
            start = None
        factor = None
        if start is not None and 2 * graph.n_links <= self.precondition_max_degree * n:
            if self._factor_n != n or self._extra >= REFACTOR_AFTER_EXTRA_ITERATIONS:
                if not kernels.fiedler(graph.a, graph.b, n, None, self.rtol, 0)[0]:
                    return 0.0  # (not connected: lambda_2 = 0, and no factor built for it)
                self._factor, self._factor_n = ldl_preconditioner(graph, self._shift(graph, start)), n
                self._fresh, self._extra = -1, 0
                self.factor_builds += 1
            factor = self._factor
        connected, value, X, iterations, bound = kernels.fiedler(
            graph.a, graph.b, n, start, self.rtol, self.maxiter, factor
        )  # fmt: skip
        if not connected:
            return 0.0
        if start is not None:
            self.iterations += iterations
            if factor is not None:
                if self._fresh < 0:
                    self._fresh = iterations
                self._extra += max(iterations - self._fresh, 0)
            if bound <= 10.0 * self.rtol:
                self._X, self._failed = X, 0
                return max(value, 0.0)
            self._extra = REFACTOR_AFTER_EXTRA_ITERATIONS  # (a fresh factor for the next warm solve)
            # A graph whose warm solve runs out of iterations (a long chain, a sparse grid's clustered
            # lambda_2) is likely to again next tick: the next 1, 2, 4, ... 32 solves start cold at once
            # rather than spend maxiter iterations first, and then it is tried again. (A seed that did
            # not converge is no such sign: the warm starts come from the cold solve's vectors.)
            if not seeded:
                self._failed += 1
                self._skip = min(2 ** (self._failed - 1), 32)
        from scipy.sparse.linalg import eigsh

        self.cold_starts += 1
        vals, vecs = eigsh(laplacian(graph).tocsc(), k=self.block + 1, sigma=-1e-3, which="LM", v0=_arpack_start(n))
        order = np.argsort(vals)
        self._X = np.ascontiguousarray(vecs[:, order[1:]].T)  # (the lowest is the constant vector, lambda_1 = 0)
        return float(max(vals[order[1]], 0.0))

    def _shift(self, graph: Graph, start: np.ndarray) -> float:
        """The preconditioner's shift sigma: a tenth of lambda_2, as far as it is
        known before this solve (the last sample's value, or the start rows'
        lowest Rayleigh quotient, an upper bound on it), so that L_G + sigma I
        is definite and its inverse still separates lambda_2 from the rest."""
        if self._X is not None and self._X.shape[1] == graph.n and self._value > 0.0:
            return 0.1 * self._value
        X = start - start.mean(axis=1, keepdims=True)
        LX = (laplacian(graph) @ X.T).T
        rq = np.einsum("ij,ij->i", X, LX) / np.maximum(np.einsum("ij,ij->i", X, X), 1e-300)
        return 0.1 * max(float(rq.min()), 1e-12)
