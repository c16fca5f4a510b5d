"""The proximity graph G(q) of Section 2: who hears whom.

Edges (i, j) with ||q_i - q_j|| <= R, i != j. The graph is held as a directed
edge list with both directions present: the first half holds each link once
as (a, b) with a < b, the second half the same links reversed, so pairwise
quantities can be computed once per link and mirrored. An agent's
neighbourhood sums are ``bincount`` s over the links (:func:`link_sum`),
never a dense N x N pass.
Neighbour search uses a k-d tree (``scipy.spatial.cKDTree``), O(N log N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

__all__ = ["Graph", "proximity_graph", "link_sum", "laplacian", "algebraic_connectivity",
           "pair_keys", "LinkSet"]


@dataclass(frozen=True)
class Graph:
    """A proximity graph over N agents as directed edges j -> i.

    Attributes:
        n: number of agents N.
        i: (E,) receiving agent of each directed edge; edges e and e + E/2
           are the two directions of one link, and i[e] < j[e] for e < E/2.
        j: (E,) sending agent (a neighbour of i).
        dist: (E,) ||q_j - q_i||, m.
        degree: (N,) |N_i|.
    """

    n: int
    i: np.ndarray
    j: np.ndarray
    dist: np.ndarray
    degree: np.ndarray

    @property
    def n_links(self) -> int:
        """Number of undirected links."""
        return int(self.i.size // 2)

    def undirected(self) -> tuple[np.ndarray, np.ndarray]:
        """(i, j) with i < j, one entry per link (the first half of the edges)."""
        h = self.i.size // 2
        return self.i[:h], self.j[:h]


def pair_keys(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """Unique int64 key of each directed pair (i, j)."""
    return i.astype(np.int64) * n + j


class LinkSet:
    """A fixed set of undirected links with O(1) membership per pair.

    An N^2-bit table (N = 1024 needs 128 KiB), so a lookup over all edges of
    a graph is two gathers and a shift, with no sorting or hashing.
    i, j: (L,) the links' agents (either order).
    """

    def __init__(self, n: int, i: np.ndarray, j: np.ndarray):
        self.n = n
        table = np.zeros(n * n, dtype=bool)
        table[pair_keys(i, j, n)] = True
        table[pair_keys(j, i, n)] = True
        self._bits = np.packbits(table, bitorder="little")
        self.i, self.j = np.asarray(i).copy(), np.asarray(j).copy()
        self.size = int(self.i.size)

    def contains(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """(E,) bool: (i[e], j[e]) is one of the links."""
        keys = pair_keys(np.asarray(i), np.asarray(j), self.n)
        return (self._bits[keys >> 3] >> (keys & 7).astype(np.uint8)) & 1 == 1


def proximity_graph(q: np.ndarray, R: float) -> Graph:
    """G(q): edges between agents at most R (m) apart. q: (N, 2), m."""
    n = q.shape[0]
    # (L, 2) with a < b, in the tree's deterministic order: same q, same edge order.
    pairs = cKDTree(q).query_pairs(R, output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    i = np.concatenate([a, b])
    j = np.concatenate([b, a])
    dq = q[b] - q[a]
    d = np.sqrt(dq[:, 0] ** 2 + dq[:, 1] ** 2)
    dist = np.concatenate([d, d])
    degree = np.bincount(i, minlength=n)
    return Graph(n, i, j, dist, degree)


def link_sum(graph: Graph, f: np.ndarray, n: int | None = None) -> np.ndarray:
    """Neighbourhood sums of an odd pair quantity, from one value per link.

    For each link (a, b) (a < b, the graph's first half of edges) ``f`` holds
    the value at a, and b gets -f: out[a] += f, out[b] -= f. Every pair sum
    of the loop is of this kind (q_ab terms, p_b - p_a, x_b - x_a), so it is
    computed once per link, never per directed edge.

    f: (L, d). Returns (N, d).
    """
    n = graph.n if n is None else n
    a, b = graph.undirected()
    # One bincount per column (2x faster than one over flattened indices at L = 10k).
    return np.stack([np.bincount(a, weights=f[:, c], minlength=n) - np.bincount(b, weights=f[:, c], minlength=n)
                     for c in range(f.shape[1])], axis=1)


def laplacian(graph: Graph) -> sparse.csr_matrix:
    """L = Delta - A (Section 2), sparse (N, N)."""
    A = sparse.csr_matrix((np.ones(graph.i.size), (graph.i, graph.j)), shape=(graph.n, graph.n))
    return sparse.diags(graph.degree.astype(float)) - A


def algebraic_connectivity(graph: Graph) -> float:
    """lambda_2(L), the second-smallest Laplacian eigenvalue; 0 iff disconnected.

    Dense ``eigvalsh`` up to 256 agents; beyond, the graph is checked for
    connectivity first (0 if not) and lambda_2 comes from shift-invert Lanczos
    on the sparse Laplacian.
    """
    n = graph.n
    if n < 2:
        return 0.0
    if n <= 256:
        L = np.zeros((n, n))
        L[graph.i, graph.j] = -1.0
        L[np.arange(n), np.arange(n)] = graph.degree
        return float(max(np.linalg.eigvalsh(L)[1], 0.0))
    L = laplacian(graph)
    ncomp, _ = csgraph.connected_components(L, directed=False)
    if ncomp > 1:
        return 0.0
    from scipy.sparse.linalg import eigsh

    vals = eigsh(L.tocsc(), k=2, sigma=-1e-3, which="LM", return_eigenvectors=False)
    return float(max(np.sort(vals)[1], 0.0))
