"""The proximity graph and its neighbourhood sums, on both sides of the dense/tree switch."""

import numpy as np
import pytest

from mjtrack.core.network import (
    CLOSEST_PAIR_DENSE_MAX_N,
    DENSE_MAX_N,
    LinkSet,
    algebraic_connectivity,
    closest_pair,
    link_sum,
    proximity_graph,
    restricted,
)

SIZES = [1, 2, 5, DENSE_MAX_N, DENSE_MAX_N + 1, 200]


def _brute_links(q, R):
    n = len(q)
    return {(a, b) for a in range(n) for b in range(a + 1, n) if np.hypot(*(q[a] - q[b])) <= R}


@pytest.mark.parametrize("n", SIZES)
def test_proximity_graph_equals_brute_force(rng, n):
    q = rng.uniform(0, 1500, (n, 2))
    g = proximity_graph(q, 350.0)
    links = set(zip(g.a.tolist(), g.b.tolist()))
    assert links == _brute_links(q, 350.0) and len(links) == g.n_links
    assert np.all(g.a < g.b)
    np.testing.assert_allclose(g.dist, np.hypot(*(q[g.b] - q[g.a]).T), rtol=1e-12)
    deg = np.zeros(n, int)
    for a, b in links:
        deg[a] += 1
        deg[b] += 1
    np.testing.assert_array_equal(g.degree, deg)
    # the directed view holds each link both ways
    assert sorted(zip(g.i.tolist(), g.j.tolist())) == sorted(links | {(b, a) for a, b in links})


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("d", [2, 4])
def test_link_sum_equals_loop(rng, n, d):
    q = rng.uniform(0, 1500, (n, 2))
    g = proximity_graph(q, 350.0)
    f = rng.normal(size=(g.n_links, d))
    ref = np.zeros((n, d))
    for e, (a, b) in enumerate(zip(g.a, g.b)):
        ref[a] += f[e]
        ref[b] -= f[e]
    np.testing.assert_allclose(link_sum(g, f), ref, rtol=1e-12, atol=1e-12)


def test_boundary_distance_is_a_link():
    q = np.array([[0.0, 0.0], [350.0, 0.0], [700.0, 0.1]])
    g = proximity_graph(q, 350.0)
    assert list(zip(g.a.tolist(), g.b.tolist())) == [(0, 1)]


def test_linkset_membership(rng):
    n = 50
    i, j = rng.integers(0, n, 80), rng.integers(0, n, 80)
    keep = i != j
    ls = LinkSet(n, i[keep], j[keep])
    truth = set(zip(i[keep].tolist(), j[keep].tolist()))
    truth |= {(b, a) for a, b in truth}
    qi, qj = rng.integers(0, n, 500), rng.integers(0, n, 500)
    np.testing.assert_array_equal(ls.contains(qi, qj), [(a, b) in truth for a, b in zip(qi.tolist(), qj.tolist())])


@pytest.mark.parametrize("n", [6, 256, 300])
def test_algebraic_connectivity_of_a_path(n):
    """Path graph P_n: lambda_2 = 2 (1 - cos(pi / n)) (256 agents, the dense
    solve's largest and its smallest connected lambda_2: 1.5e-4); split in
    two, or in many pieces, exactly 0 (the dense solve gave 5e-17)."""
    q = np.stack([np.arange(n) * 100.0, np.zeros(n)], axis=1)
    assert algebraic_connectivity(proximity_graph(q, 150.0)) == pytest.approx(2 * (1 - np.cos(np.pi / n)), rel=1e-6)
    q[n // 2 :, 0] += 1000.0
    assert algebraic_connectivity(proximity_graph(q, 150.0)) == 0.0
    rng = np.random.default_rng(n)
    for _ in range(20):  # random teams in two clusters far apart
        c = rng.uniform(0, 400, (n, 2)) + np.where(np.arange(n) < n // 3, 0.0, 5000.0)[:, None]
        assert algebraic_connectivity(proximity_graph(c, 150.0)) == 0.0


def test_connectivity_cache_is_exact(rng):
    """Connectivity re-solves only when the link set changes, and always equals a fresh solve."""
    from mjtrack.core.network import Connectivity

    conn = Connectivity()
    q = rng.uniform(0, 600, (12, 2))
    calls = []
    import mjtrack.core.network as net

    real = net.algebraic_connectivity
    net.algebraic_connectivity = lambda g: calls.append(1) or real(g)
    try:
        g1 = proximity_graph(q, 350.0)
        v1 = conn(g1)
        v1b = conn(proximity_graph(q + 1e-3, 350.0))  # same links, moved a millimetre
        q2 = q.copy()
        q2[0] += 5000.0  # UAV 0 leaves: links change
        v2 = conn(proximity_graph(q2, 350.0))
    finally:
        net.algebraic_connectivity = real
    assert len(calls) == 2
    assert v1 == v1b == real(g1)
    assert v2 == real(proximity_graph(q2, 350.0)) == pytest.approx(0.0, abs=1e-9)


def test_complete_graph_arrays_are_shared_read_only():
    q = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    g1, g2 = proximity_graph(q, 350.0), proximity_graph(q + 1.0, 350.0)
    assert g1.a is g2.a and g1.degree is g2.degree
    with pytest.raises(ValueError):
        g1.degree[0] = 7


def _dense_lambda2(g):
    L = np.zeros((g.n, g.n))
    L[g.i, g.j] = -1.0
    L[np.arange(g.n), np.arange(g.n)] = g.degree
    return max(float(np.linalg.eigvalsh(L)[1]), 0.0)


def test_warm_started_lambda2_equals_dense_solves_over_a_moving_team(rng):
    """Connectivity's LOBPCG path (N > DENSE_LAMBDA2_MAX_N), tick after tick of
    a drifting team that splits in two and joins again, against a dense
    eigen-solve of every graph."""
    from mjtrack.core.network import DENSE_LAMBDA2_MAX_N, Connectivity

    n = 150
    assert n > DENSE_LAMBDA2_MAX_N
    q = rng.uniform(0, 1600, (n, 2))
    v = rng.normal(0, 6, (n, 2))
    conn = Connectivity()
    seen_zero = seen_positive = 0
    for k in range(60):
        q = q + v
        if 20 <= k < 30:  # pull the two halves apart: disconnected for a while
            q[: n // 2, 0] -= 60.0
        if 30 <= k < 40:
            q[: n // 2, 0] += 60.0
        g = proximity_graph(q, 350.0)
        lam, ref = conn(g), _dense_lambda2(g)
        assert lam == pytest.approx(ref, rel=1e-9, abs=1e-9), k
        seen_zero += ref < 1e-9
        seen_positive += ref > 1e-3
    assert seen_zero and seen_positive  # both cases were met
    assert conn.cold_starts <= 3  # the warm start did the work


@pytest.mark.parametrize("layout", ["grid", "random", "chain"])
def test_the_first_lambda2_starts_from_the_positions(rng, layout):
    """Given the positions, the first solve starts LOBPCG from their smooth modes
    (x, y, x y) instead of a cold shift-invert solve: the same lambda_2 as a dense
    eigen-solve, with no cold start, also over the live UAVs; on a long chain too
    (lambda_2 about 1e-4), where the plain iteration did not get there: the
    preconditioner (a factor of this graph's Laplacian) does."""
    from mjtrack.core.network import DENSE_LAMBDA2_MAX_N, Connectivity

    if layout == "grid":
        q = 150.0 * np.stack(np.meshgrid(np.arange(20), np.arange(20)), -1).reshape(-1, 2).astype(float)
    elif layout == "random":
        q = rng.uniform(0, 1600, (200, 2))
    else:
        q = np.stack([100.0 * np.arange(300), rng.normal(0, 5, 300)], axis=1)
    n = q.shape[0]
    assert n > DENSE_LAMBDA2_MAX_N
    g = proximity_graph(q, 350.0)
    conn = Connectivity()
    assert conn(g, q=q) == pytest.approx(_dense_lambda2(g), rel=1e-9, abs=1e-12)
    assert conn.cold_starts == 0
    assert conn.factor_builds == 1  # (each of these is sparse enough to be preconditioned)
    alive = np.ones(n, bool)
    alive[rng.choice(n, 5, replace=False)] = False
    if layout != "chain":  # (a chain with failures falls apart)
        live = Connectivity()
        g = proximity_graph(q, 350.0, alive)
        assert live(g, alive, q) == pytest.approx(_dense_lambda2(restricted(g, alive)), rel=1e-9, abs=1e-12)
        assert live.cold_starts == 0


def test_warm_started_lambda2_over_the_live_uavs(rng):
    """With failed UAVs, lambda_2 over the live ones: warm-started tick after
    tick too (it was a cold solve every sample, 11 ms at N = 1024), equal to
    a dense solve of the live team's Laplacian; a new failure starts cold once."""
    from mjtrack.core.network import DENSE_LAMBDA2_MAX_N, Connectivity

    n = 150
    assert n > DENSE_LAMBDA2_MAX_N
    q = rng.uniform(0, 1400, (n, 2))
    v = rng.normal(0, 6, (n, 2))
    conn = Connectivity()
    alive = np.ones(n, bool)
    for k in range(40):
        q = q + v
        if k in (5, 25):
            alive[rng.choice(np.flatnonzero(alive), 3, replace=False)] = False
        g = proximity_graph(q, 350.0, alive)
        lam = conn(g, alive)
        ref = _dense_lambda2(restricted(g, alive))
        assert lam == pytest.approx(ref, rel=1e-9, abs=1e-9), k
        assert lam == pytest.approx(algebraic_connectivity(g, alive), rel=1e-9, abs=1e-9), k
    assert conn.cold_starts <= 3  # the first solve and one after each new failure
    assert conn._X is not None and conn._X.shape[1] == alive.sum()  # (warm: vectors of the live team kept)


def test_warm_lambda2_of_a_long_chain_is_exact_too(rng):
    """A jittered chain of 300 (lambda_2 about 2e-4), drawn afresh every tick:
    the warm start's test is relative to lambda_2 (an absolute residual of
    1e-5 passed values 3e-4 off). Without a preconditioner such a chain ran
    out of iterations and went cold; with one every solve after the first
    (cold: no positions given) is warm, and the factor is rebuilt as it goes
    stale (a factor of this tick's chain: 3 iterations; of one drawn 2 ticks
    before: about 28), so the solves average well under maxiter."""
    from mjtrack.core.network import Connectivity

    n = 300
    x = np.arange(n) * 100.0
    conn = Connectivity()
    for k in range(40):
        q = np.stack([x + rng.normal(0, 10, n), rng.normal(0, 10, n)], axis=1)
        g = proximity_graph(q, 195.0)
        ref = _dense_lambda2(g)
        assert ref < 1e-3
        assert conn(g) == pytest.approx(ref, rel=1e-9, abs=1e-15), k
    assert conn.cold_starts == 1
    assert conn.factor_builds >= 5 and conn.iterations < 40 * conn.maxiter / 2


@pytest.mark.parametrize("seed", range(4))
def test_lambda2_of_random_graphs_equals_dense_solve(seed):
    """Random graphs (G(n, p), including disconnected ones and a complete
    one) through Connectivity, cold and warm, and algebraic_connectivity."""
    from mjtrack.core.network import Connectivity, Graph

    r = np.random.default_rng(seed)
    conn = Connectivity()
    for n, p in ((300, 0.02), (300, 0.004), (300, 0.05), (80, 1.0), (300, 0.021)):
        a, b = np.triu_indices(n, 1)
        keep = r.uniform(size=a.size) < p
        a, b = a[keep], b[keep]
        g = Graph(
            n, a, b, np.zeros((a.size, 2)), np.ones(a.size), np.bincount(a, minlength=n) + np.bincount(b, minlength=n)
        )
        ref = _dense_lambda2(g)
        assert conn(g) == pytest.approx(ref, rel=1e-9, abs=1e-9)
        assert algebraic_connectivity(g) == pytest.approx(ref, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("n", [2, 3, 50, CLOSEST_PAIR_DENSE_MAX_N, CLOSEST_PAIR_DENSE_MAX_N + 1])
def test_closest_pair_equals_a_kd_tree(rng, n):
    """All pairs up to CLOSEST_PAIR_DENSE_MAX_N agents, a k-d tree beyond: both against scipy's cKDTree."""
    from scipy.spatial import cKDTree

    q = rng.uniform(-3000.0, 3000.0, (n, 2))
    i, j, d = closest_pair(q)
    dist, idx = cKDTree(q).query(q, k=2)
    k = int(np.argmin(dist[:, 1]))
    assert d == pytest.approx(dist[k, 1], rel=1e-12)
    assert {i, j} == {k, int(idx[k, 1])} and i < j
    assert np.hypot(*(q[j] - q[i])) == pytest.approx(d, rel=1e-12)


def test_closest_pair_of_coinciding_agents_and_bad_input():
    for n in (3, CLOSEST_PAIR_DENSE_MAX_N + 44):  # both paths: every agent at one point
        i, j, d = closest_pair(np.zeros((n, 2)))
        assert i < j and d == 0.0
    with pytest.raises(ValueError, match="finite"):
        closest_pair(np.array([[0.0, 0.0], [np.nan, 1.0]]))
    with pytest.raises(ValueError, match="at least 2"):
        closest_pair(np.zeros((1, 2)))
