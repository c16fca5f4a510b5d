"""The compiled per-link kernels (mjtrack.core.kernels) against the plain numpy
code of the small-team path, on random graphs on both sides of DENSE_MAX_N,
with no links at all and with every pair linked."""

import numpy as np
import pytest

from mjtrack.core import kernels
from mjtrack.core.control import PotentialController, sigma_of_distance
from mjtrack.core.guarantees import PotentialParams, _potential
from mjtrack.core.network import (
    DENSE_MAX_N,
    Graph,
    LinkSet,
    disagreement,
    link_diff,
    link_sum,
    proximity_graph,
)
from mjtrack.core.safety import BarrierFilter, LookaheadFilter

R = 350.0
N_SIZES = [2, DENSE_MAX_N, DENSE_MAX_N + 1, 150]


def _layouts(rng, n):
    """(name, q): a random team, one with no links (spread 1 km apart), one
    with every pair linked (inside a 100 m disc), one on exact boundaries."""
    side = np.ceil(np.sqrt(n))
    grid = np.stack([np.arange(n) % side, np.arange(n) // side], axis=1)
    ang = rng.uniform(0, 2 * np.pi, n)
    return [
        ("random", rng.uniform(-800, 1500, (n, 2))),
        ("degree 0", grid * 1000.0 + rng.uniform(-10, 10, (n, 2))),
        ("complete", 100.0 * np.sqrt(rng.uniform(0, 1, n))[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)),
        ("boundaries", grid * R),  # neighbours exactly R apart (and diagonals beyond)
    ]


def _all_pairs(q):
    """The dense reference: every pair a < b within R, lexicographic."""
    a, b = np.triu_indices(len(q), 1)
    dq = q[b] - q[a]
    d = np.hypot(dq[:, 0], dq[:, 1])
    keep = d <= R
    return a[keep], b[keep], dq[keep], d[keep]


def _sparse_graph(q):
    """The same graph without the dense operators (the large-team form), for any N."""
    a, b, dq, d = _all_pairs(q)
    n = len(q)
    return Graph(n, a, b, dq, d, np.bincount(a, minlength=n) + np.bincount(b, minlength=n))


@pytest.mark.parametrize("n", N_SIZES)
def test_cell_list_equals_all_pairs_in_order(rng, n):
    for name, q in _layouts(rng, n):
        a, b, dq, d = kernels.pairs_within(q, R)
        ra, rb, rdq, rd = _all_pairs(q)
        np.testing.assert_array_equal(a, ra, err_msg=name)
        np.testing.assert_array_equal(b, rb, err_msg=name)
        np.testing.assert_array_equal(dq, rdq, err_msg=name)
        np.testing.assert_allclose(d, rd, rtol=4e-16, atol=0, err_msg=name)  # sqrt(x^2 + y^2) vs hypot
        if name == "degree 0":
            assert a.size == 0
        if name == "complete":
            assert a.size == n * (n - 1) // 2
        g = proximity_graph(q, R)  # either path: the same links in the same order
        np.testing.assert_array_equal(g.a, ra)
        np.testing.assert_array_equal(g.b, rb)


@pytest.mark.parametrize("n", N_SIZES)
def test_the_graph_of_the_live_agents_is_the_subgraph(rng, n):
    """proximity_graph(q, R, alive) (in the cell list for large teams) equals
    the whole graph with the links of the agents not alive taken out."""
    from mjtrack.core.network import subgraph

    for name, q in _layouts(rng, n):
        alive = rng.random(n) < 0.7
        g = proximity_graph(q, R)
        want, got = subgraph(g, alive[g.a] & alive[g.b]), proximity_graph(q, R, alive)
        for field in Graph._fields[1:]:
            x, y = getattr(got, field), getattr(want, field)
            if x is None or y is None:
                assert x is y is None, (name, field)
            else:
                np.testing.assert_array_equal(x, y, err_msg=f"{name}: {field}")


def test_cell_list_on_a_huge_spread_and_coincident_points(rng):
    q = np.vstack([rng.uniform(0, 500, (60, 2)), [[1e7, -1e7], [1e7, -1e7], [-3e6, 0.0]]])
    a, b, _, d = kernels.pairs_within(q, R)
    ra, rb, _, rd = _all_pairs(q)
    np.testing.assert_array_equal(a, ra)
    np.testing.assert_array_equal(b, rb)
    assert (60, 61) in set(zip(a.tolist(), b.tolist()))  # the coincident pair, 0 m apart


@pytest.mark.parametrize("n", N_SIZES)
@pytest.mark.parametrize("weighted", [False, True])
def test_disagreement_equals_link_sum_of_differences(rng, n, weighted):
    for name, q in _layouts(rng, n):
        g = proximity_graph(q, R)
        x = rng.normal(size=(n, 4))
        w = rng.uniform(0.1, 1.0, g.n_links) if weighted else None
        ref = np.zeros((n, 4))  # by hand: sum over neighbours j of w_ij (x_j - x_i)
        for e, (i, j) in enumerate(zip(g.a, g.b)):
            we = 1.0 if w is None else w[e]
            ref[i] += we * (x[j] - x[i])
            ref[j] += we * (x[i] - x[j])
        np.testing.assert_allclose(disagreement(g, x, w), ref, rtol=1e-12, atol=1e-12, err_msg=name)
        sg = _sparse_graph(q)  # the compiled pass, whatever N
        f = link_diff(sg, x) if w is None else w[:, None] * link_diff(sg, x)
        np.testing.assert_allclose(disagreement(sg, x, w), link_sum(sg, f), rtol=1e-12, atol=1e-12, err_msg=name)


def _controller(q0, method):
    return PotentialController(
        proximity_graph(q0, R), r=50.0, r_a=120.0, r_c=250.0, R=R, eps=0.1, alpha1=20.0, alpha2=20.0,
        c1=0.04, c2=0.4, b=0.5, accel_limits=(-5.0, 5.0), turn_rate_limits=(-0.3, 0.3), method=method,
    )  # fmt: skip


@pytest.mark.parametrize("n", N_SIZES)
@pytest.mark.parametrize("method", ["paper", "flocking"])
def test_fused_pair_terms_equal_the_numpy_path(rng, n, method):
    for name, q in _layouts(rng, n):
        q0 = q + rng.normal(0, 40, q.shape)  # G_0 differs from G(q)
        ctl = _controller(q0, method)
        sg = _sparse_graph(q)
        p = rng.normal(0, 20, (n, 2))
        mask = ctl.initial_link_mask(sg) if method == "paper" else np.zeros(sg.n_links, bool)
        ref = ctl.potential_force(sg, mask)  # numpy: bands, masks, link_sum
        align = mask if method == "paper" else np.ones(sg.n_links, bool)
        ref = ref + ctl.b * np.sign(link_sum(sg, align[:, None] * link_diff(sg, p)))
        np.testing.assert_allclose(ctl._pair_terms(sg, p), ref, rtol=1e-12, atol=1e-11, err_msg=name)
        terms = kernels.PairTerms(
            0.1, (50.0, 120.0, 250.0, R), (ctl._sr, ctl._sra, ctl._src, ctl._sR), 20.0, 20.0,
            attract=method == "paper", align_all=method != "paper",
        )  # fmt: skip
        force, vel, kmask = kernels.potential_pass(sg.a, sg.b, sg.dq, sg.dist, p, ctl.initial_links.table, n, terms)
        np.testing.assert_array_equal(kmask, ctl.initial_link_mask(sg))
        # the whole command from either graph form (dense operators or not) agrees
        g = proximity_graph(q, R)
        args = (q, p, np.hypot(p[:, 0], p[:, 1]) + 20.0, rng.uniform(-3, 3, n), np.zeros((n, 4)))
        a1, a2 = ctl(*args, g), ctl(*args, sg)
        np.testing.assert_allclose(a1.u, a2.u, rtol=1e-12, atol=1e-11, err_msg=name)


@pytest.mark.parametrize("n", N_SIZES)
def test_message_disagreement_equals_the_inbox_sums(rng, n):
    """The filter's consensus sums over the estimate messages received: the
    compiled pass (large teams) against the inbox's numpy sums, to the bit
    (some UAVs hear nobody; no message at all)."""
    from mjtrack.core.comms import Inbox

    for name, q in _layouts(rng, n):
        g = proximity_graph(q, R)
        keep = rng.random(2 * g.n_links) < 0.6
        i, j = g.i[keep], g.j[keep]
        x_bar = rng.normal(0, 100, (n, 4))
        x = x_bar[j] + rng.normal(0, 5, (j.size, 4))
        box = Inbox(n, i, j, x, np.zeros(j.size))
        dis, degree = kernels.message_disagreement(i, x, x_bar, n)
        np.testing.assert_array_equal(dis, box.sum(x - x_bar[i]) if n > DENSE_MAX_N else dis, err_msg=name)
        np.testing.assert_allclose(dis, box.sum(x - x_bar[i]), rtol=1e-12, atol=1e-9, err_msg=name)
        np.testing.assert_array_equal(degree, box.degree, err_msg=name)
        assert degree.dtype == box.degree.dtype


@pytest.mark.parametrize("n", N_SIZES)
@pytest.mark.parametrize("method", ["paper", "flocking"])
def test_message_terms_equal_the_numpy_path(rng, n, method):
    """The controller's terms from the state messages received: the compiled
    pass (large teams) against the numpy one, on random inboxes (some
    messages lost, some held and stale, some from beyond R)."""
    from mjtrack.core.comms import Inbox

    for name, q in _layouts(rng, n):
        q0 = q + rng.normal(0, 40, q.shape)
        ctl = _controller(q0, method)
        g = proximity_graph(q, R)
        keep = rng.random(2 * g.n_links) < 0.7
        i, j = g.i[keep], g.j[keep]
        p = rng.normal(0, 20, (n, 2))
        x = np.concatenate([q[j] + rng.normal(0, 30, (j.size, 2)), p[j] + rng.normal(0, 2, (j.size, 2))], axis=1)
        box = Inbox(n, i, j, x, rng.integers(0, 3, j.size).astype(float))
        ref = ctl._neighbour_terms(q, p, box)
        np.testing.assert_allclose(ctl._message_terms(q, p, box), ref, rtol=1e-12, atol=1e-11, err_msg=name)
        args = (q, p, np.hypot(p[:, 0], p[:, 1]) + 20.0, rng.uniform(-3, 3, n), np.zeros((n, 4)), g, box)
        np.testing.assert_allclose(ctl(*args).u[:, 0], (ref - 0.04 * q - 0.4 * p)[:, 0], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("n", N_SIZES)
def test_energy_kernel_equals_numpy(rng, n):
    prm = PotentialParams(50.0, 120.0, 250.0, R, 0.1, 20.0, 20.0, 0.04, 0.4)
    for name, q in _layouts(rng, n):
        q0 = q + rng.normal(0, 40, q.shape)
        g0 = proximity_graph(q0, R)
        init = LinkSet(n, g0.a, g0.b)
        sg = _sparse_graph(q)
        s = sigma_of_distance(sg.dist, 0.1)
        from mjtrack.core.control import varphi_a, varphi_c

        ref = float(
            (varphi_a(s, 50.0, 120.0, 20.0, 0.1) + varphi_c(s, 250.0, R, 20.0, 0.1) * init.contains(sg.a, sg.b)).sum()
        )
        assert _potential(sg, init, prm) == pytest.approx(ref, rel=1e-12, abs=1e-9), name


def test_max_link_distance_equals_numpy(rng):
    q = rng.uniform(0, 2000, (5, 80, 2))
    g = _sparse_graph(q[0])
    d0 = q[:, g.b] - q[:, g.a]
    longest, beyond = kernels.max_link_distance(q, g.a, g.b, R=350.0)
    np.testing.assert_allclose(longest, np.hypot(d0[..., 0], d0[..., 1]).max(axis=1))
    np.testing.assert_array_equal(beyond, (np.hypot(d0[..., 0], d0[..., 1]) > 350.0).sum(axis=1))
    assert beyond[0] == 0 < beyond[1:].min() and (kernels.max_link_distance(q, g.a, g.b)[1] == 0).all()  # (R = inf)
    np.testing.assert_array_equal(kernels.max_link_distance(q, g.a[:0], g.b[:0], R=1.0), np.zeros((2, 5)))
    # with failed UAVs: only the links whose two ends are alive at that instant (0 where none is)
    alive = rng.random((5, 80)) < 0.7
    alive[4] = False
    lengths = np.where(alive[:, g.a] & alive[:, g.b], np.hypot(d0[..., 0], d0[..., 1]), 0.0)
    longest, beyond = kernels.max_link_distance(q, g.a, g.b, alive, 350.0)
    np.testing.assert_allclose(longest, lengths.max(axis=1))
    np.testing.assert_array_equal(beyond, (lengths > 350.0).sum(axis=1))
    assert longest[4] == 0.0 and beyond[4] == 0


def test_link_outcomes_equal_a_per_tick_reference(rng):
    """The network's per-tick and per-link records, against numpy tick by tick:
    ticks with no links, with no message used (all NaN ages) and mixed."""
    links = np.array([3, 0, 5, 1, 4])
    delivered = rng.random(2 * links.sum()) < 0.6
    edge_age = np.where(rng.random(delivered.size) < 0.3, np.nan, rng.integers(0, 4, delivered.size).astype(float))
    o = 2 * np.concatenate([[0], np.cumsum(links)])
    edge_age[o[3] : o[4]] = np.nan  # tick 3: nothing used
    ratio, age, ld, la = kernels.link_outcomes(delivered, edge_age, links)
    ref_ld, ref_la = [], []
    for k, L in enumerate(links):
        d, e = delivered[o[k] : o[k + 1]], edge_age[o[k] : o[k + 1]]
        with np.errstate(invalid="ignore"):
            np.testing.assert_equal(ratio[k], d.sum() / (2.0 * L) if L else np.nan)
        np.testing.assert_equal(age[k], np.nanmean(e) if np.isfinite(e).any() else np.nan)
        ref_ld.append(d[:L].astype(np.int64) + d[L:])
        ref_la.append(np.maximum(e[:L], e[L:]))
    np.testing.assert_array_equal(ld, np.concatenate(ref_ld))
    assert ld.dtype == np.int64  # (as the log reader gives u4 fields)
    np.testing.assert_array_equal(la, np.concatenate(ref_la))
    r2, a2, ld2, la2 = kernels.link_outcomes(delivered, edge_age, links, per_link=False)
    np.testing.assert_array_equal(r2, ratio), np.testing.assert_array_equal(a2, age)
    assert ld2.size == la2.size == 0


def _numpy_graph(q):
    """The same graph with the dense link operators (the small-team form, whose
    code paths are numpy), for any N."""
    a, b, dq, d = _all_pairs(q)
    n, L = len(q), a.size
    scatter = np.zeros((n, L))
    scatter[a, np.arange(L)], scatter[b, np.arange(L)] = 1.0, -1.0
    degree = np.bincount(a, minlength=n) + np.bincount(b, minlength=n)
    return Graph(n, a, b, dq, d, degree, scatter, np.ascontiguousarray(-scatter.T))


@pytest.mark.parametrize("n", N_SIZES)
@pytest.mark.parametrize("eps, normalised", [(0.0, True), (0.1, True), (0.1, False)])
def test_compiled_kcf_update_equals_numpy(rng, n, eps, normalised):
    from mjtrack.core.estimation import kcf_update

    for name, q in _layouts(rng, n):
        x_bar = rng.normal(0, 50, (n, 4))
        L = rng.normal(0, 3, (n, 4, 4))
        P = L @ L.transpose(0, 2, 1) + 4.0 * np.eye(4)
        z, rho = rng.normal(0, 50, (n, 2)), rng.uniform(1, 100, n)
        for detected in (None, rng.uniform(size=n) < 0.7):
            zz = z if detected is None else np.where(detected[:, None], z, np.nan)
            ref = kcf_update(x_bar, P, zz, rho, _numpy_graph(q), eps, normalised, detected=detected)
            out = kcf_update(x_bar, P, zz, rho, _sparse_graph(q), eps, normalised, detected=detected)
            for a, b in zip(out, ref, strict=True):
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("n", N_SIZES)
def test_compiled_kcf_predict_equals_numpy(rng, n, monkeypatch):
    from mjtrack.core import estimation

    x_hat = rng.normal(0, 50, (n, 4))
    L = rng.normal(0, 3, (n, 4, 4))
    M = L @ L.transpose(0, 2, 1)
    A = np.eye(4) + rng.normal(0, 0.3, (4, 4))  # any A, not only the constant-velocity one
    W = rng.normal(size=(4, 2))
    BQBt = W @ W.T
    out = estimation.kcf_predict(x_hat, M, A, BQBt)
    monkeypatch.setattr(estimation, "DENSE_MAX_N", 10**9)  # the numpy path at every size
    ref = estimation.kcf_predict(x_hat, M, A, BQBt)
    for a, b in zip(out, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(out[1], out[1].transpose(0, 2, 1))  # exactly symmetric


def test_the_estimate_errors_kernel_equals_numpy(rng):
    """kernels.estimate_errors against numpy: the nested-hypot errors to round-off, the NEES against a
    linear solve (some covariances nearly singular); NaN where M is not positive definite, not a number
    that looks right; a diverged filter's 1e170 m errors stay finite."""
    L = rng.normal(size=(7, 40, 4, 4))
    M = L @ L.transpose(0, 1, 3, 2) + 0.1 * np.eye(4)  # some nearly singular
    target = rng.normal(0, 100, (7, 4))
    x_hat = target[:, None, :] + rng.normal(0, 10, (7, 40, 4))
    eta = x_hat - target[:, None, :]
    err, state, nees = kernels.estimate_errors(x_hat, M, target)
    np.testing.assert_allclose(err, np.hypot(eta[..., 0], eta[..., 1]), rtol=1e-15)
    np.testing.assert_allclose(state, np.linalg.norm(eta, axis=2), rtol=1e-14)
    ref = np.einsum("kni,kni->kn", eta, np.linalg.solve(M, eta[..., None])[..., 0])
    np.testing.assert_allclose(nees, ref, rtol=1e-9)
    M[2, 3] = -np.eye(4)  # not positive definite
    nees = kernels.estimate_errors(x_hat, M, target)[2]
    assert np.isnan(nees[2, 3]) and np.isfinite(np.delete(nees[2], 3)).all()
    x_hat[0, 0] = 1e170
    assert np.isfinite(kernels.estimate_errors(x_hat, M, target)[1][0, 0])


def test_feedback_error_max_kernel_equals_numpy(rng, monkeypatch):
    """The compiled b' (large teams) against the numpy path: every UAV, some failed, a tick with none
    alive (NaN), a NaN estimate (NaN, as max gives)."""
    from mjtrack.core import guarantees

    n = DENSE_MAX_N + 7
    x_hat, target = rng.normal(0, 50, (6, n, 4)), rng.normal(0, 50, (6, 4))
    alive = rng.random((6, n)) > 0.3
    alive[4] = False
    x_hat[5, 3, 2] = np.nan
    for live in (None, alive):
        got = guarantees.feedback_error_max(x_hat, target, 0.3, 0.7, live)
        monkeypatch.setattr(guarantees, "DENSE_MAX_N", 10**9)  # the numpy path
        ref = guarantees.feedback_error_max(x_hat, target, 0.3, 0.7, live)
        monkeypatch.undo()
        np.testing.assert_allclose(got, ref, rtol=1e-15)
        assert np.isnan(got[5]) and (live is None or np.isnan(got[4]))


def test_team_metrics_of_a_large_team_equal_the_numpy_path(rng, monkeypatch):
    from mjtrack.core import metrics

    n = DENSE_MAX_N + 5
    x_hat, target = rng.normal(0, 20, (6, n, 4)), rng.normal(0, 20, (6, 4))
    L = rng.normal(size=(6, n, 4, 4))
    M = L @ L.transpose(0, 1, 3, 2) + np.eye(4)
    out = metrics.estimate_series(x_hat, M, target)
    monkeypatch.setattr(metrics, "DENSE_MAX_N", n)  # the numpy path
    ref = metrics.estimate_series(x_hat, M, target)
    for a, b in zip(out, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9)


def _safety_filter(kind):
    limits = dict(r=50.0, R=R, accel_limits=(-5.0, 5.0), turn_rate_limits=(-0.3, 0.3), speed_limits=(20.0, 30.0))
    return LookaheadFilter(**limits) if kind == "lookahead" else BarrierFilter(**limits, period_s=0.1)


@pytest.mark.parametrize("kind", ["lookahead", "cbf"])
@pytest.mark.parametrize("n", N_SIZES)
def test_compiled_safety_filter_equals_numpy(rng, n, kind):
    """Each filter's kernel against its numpy path, bit for bit: random teams
    (some UAVs filtered), none linked (silent), all within 100 m (every
    barrier at risk, few commands that clear), neighbours exactly R apart; in
    a wind (ground and air velocities differ); nominal commands that are
    candidates (exact ties); and UAVs at their speed limits (the barrier
    filter's clipped acceleration)."""
    saf = _safety_filter(kind)
    seen = set()
    for name, q in _layouts(rng, n):
        for rep in range(4):
            q0 = q + rng.normal(0, 40, q.shape)
            ctl = _controller(q0, "paper")
            g = proximity_graph(q, R)
            theta = rng.uniform(-np.pi, np.pi, n)
            speed = rng.uniform(20.0, 30.0, n)
            if rep == 3:  # at a speed limit, or just past it (a servo's overshoot)
                speed = rng.choice([20.0, 30.0, 19.9, 30.1, 25.0], n)
            p = speed[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)
            if rep == 1:  # in a wind: air-relative speed and heading, ground velocity p (a drift in each path)
                p = p + rng.normal(0, 5, 2) + rng.normal(0, 0.5, (n, 2))
            cmd = ctl(q, p, speed, theta, np.tile([600.0, 300.0, 20.0, 0.0], (n, 1)), g)
            if rep == 2:  # nominal commands among the candidates': ties in the distance from nominal
                cmd = cmd._replace(a=rng.choice([-5.0, 0.0, 5.0], n), w=rng.choice([-0.3, 0.0, 0.15, 0.3], n))
            mask = ctl.initial_link_mask(g)
            (ref, ref_on), (out, on) = (
                f(q, p, speed, theta, cmd, g, mask) for f in (saf._filter_numpy, saf._filter_compiled)
            )
            np.testing.assert_array_equal(on, ref_on, err_msg=name)
            np.testing.assert_array_equal(out.a, ref.a, err_msg=name)
            np.testing.assert_array_equal(out.w, ref.w, err_msg=name)
            assert (out.a is cmd.a) == (ref.a is cmd.a), name  # silent: the very same arrays, either path
            assert (out.unresolved is None) == (ref.unresolved is None), name
            if ref.unresolved is not None:
                np.testing.assert_array_equal(out.unresolved, ref.unresolved, err_msg=name)
                if ref.unresolved.any():
                    seen.add("unresolved")
            seen.add("silent" if ref.a is cmd.a else "filtered" if on.any() else "no better command")
    assert "silent" in seen and ("filtered" in seen or n == 2)  # (two UAVs: too few for random states to need it)
    assert "unresolved" in seen or n == 2  # (the 100 m layout: commands that clear every barrier are few)


def _dense_laplacian(a, b, n):
    L = np.zeros((n, n))
    L[a, b] = L[b, a] = -1.0
    L[np.arange(n), np.arange(n)] = -L.sum(axis=1)
    return L


@pytest.mark.parametrize("block", [1, 2, 3, kernels.FIEDLER_MAX_BLOCK])
def test_fiedler_lobpcg_equals_a_dense_eigen_solve(rng, block):
    """The compiled LOBPCG of Connectivity, started from random vectors (the
    hardest start: no warm block) and from its own last block after links
    changed, against numpy's dense eigvalsh: lambda_2 to 1e-9 relative, the
    block orthonormal and orthogonal to the constant vector."""
    n = 120
    for layout, q in _layouts(rng, n):
        a, b, *_ = kernels.pairs_within(q, R)
        ref = np.linalg.eigvalsh(_dense_laplacian(a, b, n))
        connected, lam, X, it, bound = kernels.fiedler(a, b, n, rng.normal(size=(block, n)), 1e-11, 5000)
        assert connected == (ref[1] > 1e-9), layout
        if not connected:
            assert lam == 0.0 and it == 0
            continue
        assert bound <= 1e-10
        assert lam == pytest.approx(ref[1], rel=1e-9), layout
        assert np.allclose(X @ X.T, np.eye(block), atol=1e-8) and np.allclose(X.sum(axis=1), 0.0, atol=1e-8)
        moved = q + rng.normal(0.0, 15.0, q.shape)  # a few links change
        a2, b2, *_ = kernels.pairs_within(moved, R)
        ref2 = np.linalg.eigvalsh(_dense_laplacian(a2, b2, n))[1]
        ok2, lam2, *_ = kernels.fiedler(a2, b2, n, X, 1e-11, 5000)
        if ok2:
            assert lam2 == pytest.approx(ref2, rel=1e-9), layout


def _graph_of(a, b, n):
    from mjtrack.core.network import Graph

    deg = np.bincount(a, minlength=n) + np.bincount(b, minlength=n)
    return Graph(n, a, b, np.zeros((a.size, 2)), np.ones(a.size), deg)


def test_the_preconditioner_is_the_inverse_of_the_shifted_laplacian(rng, monkeypatch):
    """The LDL^T preconditioner of fiedler: with nothing dropped, T applied to a
    block equals a dense solve of (L_G + sigma I) (the permutation, both
    triangular solves and D taken right); incomplete (the default drop
    tolerance), T is still symmetric positive definite, as LOBPCG needs."""
    from mjtrack.core import network

    n = 150
    a, b, *_ = kernels.pairs_within(rng.uniform(0, 1600, (n, 2)), R)
    g, sigma = _graph_of(a, b, n), 0.05
    A = _dense_laplacian(a, b, n) + sigma * np.eye(n)
    B = rng.normal(size=(kernels.FIEDLER_MAX_BLOCK, n))
    incomplete = network.ldl_preconditioner(g, sigma)
    monkeypatch.setattr(network, "PRECONDITIONER_DROP_TOL", 0.0)
    exact = network.ldl_preconditioner(g, sigma)
    assert exact is not None and incomplete is not None
    assert incomplete.Li.size < exact.Li.size  # (something was dropped)
    TB = B.copy()
    kernels._precondition(exact, TB, 0, B.shape[0])
    assert np.allclose(TB, np.linalg.solve(A, B.T).T, rtol=1e-10, atol=1e-12)
    T = np.eye(n)
    for r in range(0, n, kernels.FIEDLER_MAX_BLOCK):  # T column by column, from the identity's rows
        kernels._precondition(incomplete, T, r, min(r + kernels.FIEDLER_MAX_BLOCK, n))
    assert np.allclose(T, T.T, atol=1e-12) and np.linalg.eigvalsh(0.5 * (T + T.T)).min() > 0


def test_preconditioned_fiedler_equals_a_dense_eigen_solve(rng):
    """fiedler with a preconditioner, the factor of the graph itself and the
    factor of another graph (stale: links moved), from random starts and from
    its own block: lambda_2 to 1e-9 relative of numpy's dense eigvalsh, in
    fewer iterations than without one; a factor of another team size is refused."""
    from mjtrack.core import network

    n = 120
    for layout, q in _layouts(rng, n):
        a, b, *_ = kernels.pairs_within(q, R)
        ref = np.linalg.eigvalsh(_dense_laplacian(a, b, n))[1]
        if ref < 1e-9:  # (not connected: no solve, with or without a factor)
            continue
        moved = q + rng.normal(0.0, 15.0, q.shape)
        a2, b2, *_ = kernels.pairs_within(moved, R)
        ref2 = np.linalg.eigvalsh(_dense_laplacian(a2, b2, n))[1]
        own = network.ldl_preconditioner(_graph_of(a, b, n), 0.1 * ref)
        assert own is not None
        X0 = rng.normal(size=(3, n))
        ok, lam, X, it, bound = kernels.fiedler(a, b, n, X0, 1e-11, 5000, own)
        *_, it_plain, _ = kernels.fiedler(a, b, n, X0, 1e-11, 5000)
        assert ok and bound <= 1e-10 and lam == pytest.approx(ref, rel=1e-9), layout
        assert it <= it_plain, layout
        if ref2 > 1e-9:  # the next graph, with this one's (stale) factor and block
            ok2, lam2, *_ = kernels.fiedler(a2, b2, n, X, 1e-11, 5000, own)
            assert ok2 and lam2 == pytest.approx(ref2, rel=1e-9), layout
    with pytest.raises(ValueError, match="factor"):
        path = np.arange(n - 2)
        kernels.fiedler(a, b, n, X0, 1e-8, 10, network.ldl_preconditioner(_graph_of(path, path + 1, n - 1), 0.1))


def test_connectivity_without_its_preconditioner(rng, monkeypatch):
    """Where the factor cannot be built (SuperLU fails, or an incomplete D has
    lost its sign), Connectivity solves unpreconditioned: the same lambda_2."""
    import scipy.sparse.linalg

    from mjtrack.core import network

    def fail(*args, **kwargs):
        raise RuntimeError("Factor is exactly singular")

    monkeypatch.setattr(scipy.sparse.linalg, "spilu", fail)
    n = 150
    conn = network.Connectivity()
    for k in range(4):
        q = rng.uniform(0, 1600, (n, 2))
        g = network.proximity_graph(q, R)
        ref = np.linalg.eigvalsh(_dense_laplacian(g.a, g.b, n))[1]
        assert conn(g, q=q) == pytest.approx(max(ref, 0.0), rel=1e-9, abs=1e-9), k
    assert conn.factor_builds >= 1 and conn._factor is None


def test_fiedler_of_a_path_and_bad_blocks():
    """A path graph's lambda_2 = 2 (1 - cos(pi / n)); the connectivity test
    alone with no block; a block of the wrong shape is refused; the block
    limit network.py keeps (not importing numba) is the kernel's."""
    from mjtrack.core import network

    n = 200
    a, b = np.arange(n - 1), np.arange(1, n)
    ok, lam, *_ = kernels.fiedler(a, b, n, np.random.default_rng(1).normal(size=(3, n)), 1e-12, 20000)
    assert ok and lam == pytest.approx(2 * (1 - np.cos(np.pi / n)), rel=1e-9)
    # a start block without 3 independent centred rows, or not finite: no value, an infinite bound (the
    # caller's cold start), not a crash ("cannot assign slice of shape (3, 200) from (2, 200)")
    r = np.random.default_rng(2).normal(size=(3, n))
    for bad in (
        r[[0, 0, 1]],
        np.vstack([r[:2], r[0] + 5.0]),
        np.vstack([r[:2], np.ones(n)]),
        np.where(r > 2, np.nan, r),
    ):
        ok, lam, X, it, bound = kernels.fiedler(a, b, n, bad, 1e-10, 50)
        assert ok and np.isnan(lam) and bound == np.inf and it == -1
    assert kernels.fiedler(a, b, n, None, 1e-8, 10)[:2][0] is True
    assert kernels.fiedler(a[1:], b[1:], n, None, 1e-8, 10)[:2] == (False, 0.0)
    for shape in ((0, n), (kernels.FIEDLER_MAX_BLOCK + 1, n), (3, n - 1)):
        with pytest.raises(ValueError, match="block"):
            kernels.fiedler(a, b, n, np.ones(shape), 1e-8, 10)
    assert network._FIEDLER_MAX_BLOCK == kernels.FIEDLER_MAX_BLOCK
    with pytest.raises(ValueError, match="block"):
        network.Connectivity(block=kernels.FIEDLER_MAX_BLOCK + 1)


def test_the_neighbour_list_equals_a_fresh_proximity_graph_every_tick(rng):
    """NeighbourList (the Verlet list of the loop) against proximity_graph on
    every tick of a long random motion of 200 agents: smooth turns at 20-45
    m/s (faster than any UAV, so the skin runs out every few ticks), a few
    jumps of hundreds of metres, and agents failing (the alive mask): the
    same links, in the same order, with the same q_b - q_a, lengths and
    degrees, bit for bit; and it searched far less often than every tick."""
    from mjtrack.core.network import NeighbourList

    n, ticks, T = 200, 600, 0.1
    q = rng.uniform(0, 2500, (n, 2))
    heading, speed = rng.uniform(-np.pi, np.pi, n), rng.uniform(20, 45, n)
    nl = NeighbourList(R)
    alive = np.ones(n, bool)
    for k in range(ticks):
        heading += rng.normal(0, 0.05, n)
        q = q + T * speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], 1)
        if k % 97 == 50:  # a jump: one agent teleports (the skin can't cover it)
            q[rng.integers(n)] += rng.uniform(-600, 600, 2)
        if k % 150 == 149:
            alive[rng.integers(n)] = False
        live = None if alive.all() else alive
        got, ref = nl(q, live), proximity_graph(q, R, live)
        for f in ("a", "b", "dq", "dist", "degree"):
            np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f"{f} at tick {k}")
    assert 10 < nl.searches < ticks / 3, nl.searches


def test_a_run_with_the_neighbour_list_equals_one_that_searches_every_tick(monkeypatch):
    """The loop's graphs come from NeighbourList: a 48-UAV run (with a UAV failing and
    the safety layer on) gives the very same ticks as one whose graphs are searched
    afresh every tick."""
    from conftest import ROOT

    import mjtrack
    import mjtrack.sim.loop as loop

    s = mjtrack.load_scenario(ROOT / "scenarios" / "team_size_grid.toml").without_sweep()
    s = s.with_overrides(
        {
            "uavs.grid.count": 48,
            "run.duration_s": 30.0,
            "control.safety": "cbf",
            "faults.uav_failures": [{"uav": 7, "t_s": 12.0}],
        }
    )
    ours = mjtrack.run(s, plant="kinematic")

    class Fresh:
        def __init__(self, R):
            self.R = R

        def __call__(self, q, alive=None):
            return proximity_graph(q, self.R, alive)

    monkeypatch.setattr(loop, "NeighbourList", Fresh)
    fresh = mjtrack.run(s, plant="kinematic")
    for f in ("q", "p", "x_hat", "a_cmd", "w_cmd", "n_links", "min_pair_distance"):
        np.testing.assert_array_equal(getattr(ours.ticks, f), getattr(fresh.ticks, f), err_msg=f)
    timing = {"wall_time_s", "real_time_factor", "kernel_compile_s"}
    assert {k: v for k, v in ours.summary.items() if k not in timing} == {
        k: v for k, v in fresh.summary.items() if k not in timing
    }


def test_compile_time_counts_a_nested_compilation_once(monkeypatch):
    """A kernel compiled inside another's compilation (one it calls) is part of the outer one: counted
    once, and a display hears of the outer only (its note went blank while the outer still compiled)."""
    import time

    from mjtrack.core import compiling

    heard: list[str | None] = []
    monkeypatch.setattr(compiling, "listeners", [heard.append])
    before = compiling.seconds()
    compiling.started("outer")
    compiling.started("inner")
    time.sleep(0.02)
    compiling.ended()
    assert heard == ["outer"] and compiling.seconds() - before >= 0.02  # (still under way: counted so far)
    compiling.ended()
    took = compiling.seconds() - before
    assert heard == ["outer", None] and 0.02 <= took < 1.0
    time.sleep(0.01)
    assert compiling.seconds() - before == took  # (nothing under way: the total stands)


def test_a_runs_compile_time_is_measured_and_said(tmp_path):
    """numba's compilations of mjtrack's kernels inside a run (a cache miss: here a kernel new to this
    process) are the run's ``kernel_compile_s``, part of its loop time, kept in its log's end record and
    said beside the loop's time; a user's own numba function does not count, and a run that compiles
    nothing says nothing of it."""
    import math

    import numba
    from conftest import ROOT

    import mjtrack
    from mjtrack.cli.progress import times_line
    from mjtrack.record import Recorders
    from mjtrack.sim import Simulation
    from mjtrack.sim.records import RunEnd

    def fresh(ours: bool):
        def twice_plus_one(x):
            return x * 2.0 + 1.0

        if ours:  # (one of mjtrack's kernels, as numba sees them, new to this process: compiled, not cached)
            twice_plus_one.__module__ = kernels.__name__
        return numba.njit(twice_plus_one)

    class CompilesOnce:
        def __init__(self, ours: bool = True):
            self.ours = ours

        def start(self, header):
            self.done = False

        def __call__(self, rec):
            if not self.done:
                self.done = True
                fresh(self.ours)(float(rec.t))

        def finish(self, end):
            pass

    s = mjtrack.load_scenario(ROOT / "scenarios" / "paper_example1.toml")
    sim = Simulation(s, "kinematic", duration_s=2.0)
    summary = sim.run([CompilesOnce(), Recorders(tmp_path, ("mcap",))])
    assert 0.0 < summary["kernel_compile_s"] == sim.end.compile_s < summary["wall_time_s"]
    assert mjtrack.load_run(tmp_path / "run.mcap").end.compile_s == sim.end.compile_s
    assert math.isnan(RunEnd.from_metadata({"completed": "true", "ticks": "3"}).compile_s)  # (a log from before)
    line = times_line(2.0, 1.0, 3.0, 0.6)
    assert "loop 1.00 s (2.0x real time, 0.600 s of it compiling the large-team kernels" in line, line
    assert "compiling" not in times_line(2.0, 1.0, 3.0, 0.0) and "compiling" not in times_line(2.0, 1.0, 3.0, None)
    assert Simulation(s, "kinematic", duration_s=2.0).run()["kernel_compile_s"] == 0.0
    assert Simulation(s, "kinematic", duration_s=2.0).run([CompilesOnce(ours=False)])["kernel_compile_s"] == 0.0
