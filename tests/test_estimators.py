"""The estimators to compare against: local, centralised and the information-weighted consensus filter."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from conftest import EXAMPLES

import mjtrack
from mjtrack.core.estimation import make_estimator
from mjtrack.core.motion import cv_matrices
from mjtrack.core.network import proximity_graph

A, B = cv_matrices(0.1)
Q = 100.0 * np.eye(2)
P0 = np.diag([500.0, 500.0, 50.0, 50.0])
Hm = np.hstack([np.eye(2), np.zeros((2, 2))])


def _priors(rng, n):
    """n initial estimates drawn around the true initial state, as the loop's 'sampled' ones are."""
    return np.array([600.0, 600.0, 15.0, 10.0]) + rng.multivariate_normal(np.zeros(4), P0, size=n)


def _measurements(rng, n, K):
    x = np.array([600.0, 600.0, 15.0, 10.0])
    zs, rhos = [], []
    for _ in range(K):
        x = A @ x + B @ rng.normal(0, 5, 2)
        rho = rng.uniform(80, 400, n)
        zs.append(x[:2] + np.sqrt(rho)[:, None] * rng.standard_normal((n, 2)))
        rhos.append(rho)
    return zs, rhos


def _run(est, zs, rhos, g):
    out = []
    for z, rho in zip(zs, rhos):
        x, M = est.update(z, rho, g)
        out.append((np.array(x), np.array(M)))
        est.predict()
    return out


def test_local_is_the_kcf_without_consensus_exactly(rng):
    n = 6
    q = rng.uniform(0, 500, (n, 2))
    g = proximity_graph(q, 350.0)
    x0 = _priors(rng, n)
    zs, rhos = _measurements(rng, n, 40)
    local = _run(make_estimator("local", A, B, Q, x0, P0), zs, rhos, g)
    kcf0 = _run(make_estimator("kcf", A, B, Q, x0, P0, eps=0.0), zs, rhos, g)
    for (x1, M1), (x2, M2) in zip(local, kcf0):
        np.testing.assert_array_equal(x1, x2)
        np.testing.assert_array_equal(M1, M2)


def textbook_information_filter(x0, P0c, zs, rhos):
    """Stacked measurements H_all (2N x 4), R_all block-diagonal: the information form, written here."""
    x, P = x0.copy(), P0c.copy()
    out = []
    for z, rho in zip(zs, rhos):
        n = len(rho)
        H_all = np.vstack([Hm] * n)
        R_all_inv = np.diag(np.repeat(1.0 / rho, 2))
        Y = np.linalg.inv(P) + H_all.T @ R_all_inv @ H_all
        y = np.linalg.inv(P) @ x + H_all.T @ R_all_inv @ z.reshape(-1)
        M = np.linalg.inv(Y)
        x = M @ y
        out.append((x.copy(), M.copy()))
        x, P = A @ x, A @ M @ A.T + B @ Q @ B.T
    return out


def test_centralized_equals_the_information_filter_on_stacked_measurements(rng):
    n = 5
    x0 = _priors(rng, n)
    zs, rhos = _measurements(rng, n, 60)
    g = proximity_graph(rng.uniform(0, 300, (n, 2)), 350.0)
    got = _run(make_estimator("centralized", A, B, Q, x0, P0), zs, rhos, g)
    ref = textbook_information_filter(x0.mean(axis=0), P0 / n, zs, rhos)
    for (x, M), (xr, Mr) in zip(got, ref):
        assert x.shape == (n, 4) and M.shape == (n, 4, 4)
        np.testing.assert_allclose(x, np.broadcast_to(xr, (n, 4)), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(M, np.broadcast_to(Mr, (n, 4, 4)), rtol=1e-9, atol=1e-9)


def test_centralized_prior_of_one_shared_initial_estimate_is_p0(rng):
    """With initial_estimate = "fixed" (or "truth") every UAV holds one and the
    same estimate: the centralised filter starts from it with P0, not P0 / N
    as it fuses N independent draws (which made it overconfident)."""
    n = 5
    x0 = np.tile([640.0, 570.0, 10.0, 15.0], (n, 1))
    zs, rhos = _measurements(rng, n, 20)
    g = proximity_graph(rng.uniform(0, 300, (n, 2)), 350.0)
    got = _run(make_estimator("centralized", A, B, Q, x0, P0, independent_priors=False), zs, rhos, g)
    ref = textbook_information_filter(x0[0], P0, zs, rhos)
    for (x, M), (xr, Mr) in zip(got, ref):
        np.testing.assert_allclose(x, np.broadcast_to(xr, (n, 4)), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(M, np.broadcast_to(Mr, (n, 4, 4)), rtol=1e-9, atol=1e-9)
    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"estimation.method": "centralized", "estimation.initial_estimate": "fixed",
         "estimation.initial_estimate_value": [640.0, 570.0, 10.0, 15.0], "run.duration_s": 1.0}
    )  # fmt: skip
    parts = mjtrack.Simulation(s, "kinematic").build()
    np.testing.assert_array_equal(parts.estimator.P, P0)


def test_a_shadow_that_diverges_is_said_once_and_the_run_goes_on():
    from mjtrack.sim.loop import ShadowDivergedWarning

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"estimation.initial_covariance_diag": [1e-320] * 4, "estimation.shadow": ["icf"], "run.duration_s": 2.0}
    )
    with pytest.warns(ShadowDivergedWarning, match="the shadow estimator icf diverged at t = 0.0 s") as rec:
        m = mjtrack.Simulation(s, "kinematic").run()
    assert sum(isinstance(w.message, ShadowDivergedWarning) for w in rec) == 1
    assert m["completed"] and np.isfinite(m["final_mean_error_m"])


def test_icf_with_one_uav_is_its_local_filter(rng):
    x0 = _priors(rng, 1)
    zs, rhos = _measurements(rng, 1, 40)
    g = proximity_graph(np.zeros((1, 2)), 350.0)
    icf = _run(make_estimator("icf", A, B, Q, x0, P0, iterations=3), zs, rhos, g)
    local = _run(make_estimator("local", A, B, Q, x0, P0), zs, rhos, g)
    for (x1, M1), (x2, M2) in zip(icf, local):
        np.testing.assert_allclose(x1, x2, rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(M1, M2, rtol=1e-9, atol=1e-8)


def test_icf_approaches_centralized(rng):
    """On a complete graph one round of Metropolis averaging is exact (weights
    1/N): the ICF then equals the centralised filter started from the same
    prior information, to 1e-9. On a path graph (diameter 5) 200 rounds reach
    that average to 1e-6 m while 2 rounds stay metres off; and against the
    centralised filter that fuses the N priors (P0 / N) the difference decays
    with the prior's weight: below 1 m after 3 s, 0.01 m after 10 s."""
    from mjtrack.core.estimation import CentralizedKalmanFilter

    n = 6
    complete = proximity_graph(np.stack([np.arange(n) * 20.0, np.zeros(n)], axis=1), 350.0)
    path = proximity_graph(np.stack([np.arange(n) * 300.0, np.zeros(n)], axis=1), 350.0)
    assert complete.n_links == n * (n - 1) // 2 and path.n_links == n - 1
    x0 = _priors(rng, n)
    zs, rhos = _measurements(rng, n, 100)
    icf = _run(make_estimator("icf", A, B, Q, x0, P0, iterations=1), zs, rhos, complete)
    same_prior = _run(CentralizedKalmanFilter.create(A, B, Q, x0, P0, fuse_priors=False), zs, rhos, complete)
    fused = _run(make_estimator("centralized", A, B, Q, x0, P0), zs, rhos, complete)
    for (x, M), (xc, Mc) in zip(icf, same_prior):
        np.testing.assert_allclose(x, xc, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(M, Mc, rtol=1e-9, atol=1e-9)
    many = _run(make_estimator("icf", A, B, Q, x0, P0, iterations=200), zs, rhos, path)
    few = _run(make_estimator("icf", A, B, Q, x0, P0, iterations=2), zs, rhos, path)
    assert max(np.abs(m[0] - c[0]).max() for m, c in zip(many, icf)) < 1e-6
    assert max(np.abs(f[0] - c[0]).max() for f, c in zip(few, icf)) > 1.0
    assert np.abs(icf[30][0] - fused[30][0]).max() < 1.0 and np.abs(icf[99][0] - fused[99][0]).max() < 0.01


def test_icf_is_local(rng):
    """A UAV's ICF update reads only its neighbours (per round; here one round)."""
    n = 20
    q = rng.uniform(0, 1500, (n, 2))
    g = proximity_graph(q, 350.0)
    i = int(np.argmax(g.degree))
    nb = set(g.j[g.i == i].tolist())
    far = [k for k in range(n) if k != i and k not in nb]
    x0 = _priors(rng, n)
    zs, rhos = _measurements(rng, n, 1)
    a = make_estimator("icf", A, B, Q, x0, P0, iterations=1).update(zs[0], rhos[0], g)
    z2 = zs[0].copy()
    z2[far] += 500.0
    b = make_estimator("icf", A, B, Q, x0, P0, iterations=1).update(z2, rhos[0], g)
    np.testing.assert_array_equal(a[0][i], b[0][i])
    assert not np.allclose(a[0][far], b[0][far])


# -- in the loop: the method, shadows, their records, and the consistency check ----------------------


def test_shadows_do_not_change_the_run(example1):
    s = example1.with_overrides({"run.duration_s": 20.0})
    plain = mjtrack.run(s, plant="kinematic", covariances=True)
    shadowed = mjtrack.run(
        s.with_overrides({"estimation.shadow": ["centralized", "local", "icf"]}), plant="kinematic", covariances=True
    )
    for f in plain.fields:
        np.testing.assert_array_equal(getattr(plain, f), getattr(shadowed, f), err_msg=f)
    assert shadowed.ticks.methods == ("centralized", "local", "icf") and not plain.ticks.methods
    cen = shadowed.ticks.estimator("centralized")
    assert cen.x_hat.shape == (200, 4, 4) and (cen.x_hat == cen.x_hat[:, :1]).all()  # every UAV's is the one estimate
    m = shadowed.summary
    assert (
        m["shadow_centralized_mean_error_after_10s_m"]
        <= m["mean_error_after_10s_m"]
        <= m["shadow_local_mean_error_after_10s_m"]
    )


@pytest.mark.parametrize("method", ["local", "centralized", "icf"])
def test_the_controller_follows_the_chosen_estimator(method, example1):
    s = example1.with_overrides({"run.duration_s": 12.0, "estimation.method": method})
    r = mjtrack.run(s, plant="kinematic")
    assert r.header.estimator == method and r.summary["estimator"] == method
    assert r.summary["mean_error_after_10s_m"] < 10.0
    if method == "centralized":
        assert (r.x_hat == r.x_hat[:, :1]).all()


def test_consistency_with_the_true_process_noise():
    """Q matched to the target's true acceleration variance (5^2): the
    centralised filter and the ICF are consistent; the KCF is pessimistic,
    because its covariance is the local posterior, which consensus never shrinks."""
    verdicts: dict[str, list[str]] = {}
    for seed in range(3):
        s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
            {"estimation.process_noise_q": 25.0, "run.seed": seed, "estimation.shadow": ["centralized", "icf"]}
        )
        m = mjtrack.run(s, plant="kinematic").summary
        for key in ("", "shadow_centralized_", "shadow_icf_"):
            verdicts.setdefault(key or "kcf", []).append(m[f"{key}nees_verdict"])
            lo, hi = m[f"{key}nees_band"]
            assert 0 < lo < 4 < hi
    assert verdicts == {
        "kcf": ["pessimistic"] * 3,
        "shadow_centralized_": ["consistent"] * 3,
        "shadow_icf_": ["consistent"] * 3,
    }


def test_state_error_and_shadows_in_the_log(tmp_path, example1):
    from mjtrack.record import Recorders

    s = example1.with_overrides({"run.duration_s": 15.0, "estimation.shadow": ["centralized"]})
    mjtrack.run(s, plant="kinematic", consumers=[Recorders(tmp_path, ("mcap",))])
    log = mjtrack.load_run(tmp_path / "run.mcap")
    eta = log.x_hat - log.target[:, None, :]  # from the logged states, directly
    np.testing.assert_allclose(log.state_error, np.linalg.norm(eta, axis=2), rtol=1e-12)
    np.testing.assert_allclose(log.mean_state_error, np.linalg.norm(eta, axis=2).mean(axis=1), rtol=1e-12)
    nees = np.einsum("kni,kni->kn", eta, np.linalg.solve(log.M, eta[..., None])[..., 0])
    np.testing.assert_allclose(log.nees, nees, rtol=1e-9)
    cen = log.ticks.estimator("centralized")
    np.testing.assert_allclose(cen.error, np.linalg.norm(cen.x_hat[..., :2] - log.target[:, None, :2], axis=2))
    m = mjtrack.run_metrics(log)
    assert m["shadow_centralized_mean_error_after_10s_m"] == pytest.approx(cen.mean_error[log.t >= 10].mean())
    frame = log.frame("estimators")
    assert set(frame.method) == {"centralized"} and len(frame) == len(log.t) * 4 and "state_error" in frame


def test_mean_and_stderr_of_a_correlated_series():
    """AR(1) with coefficient a: integrated autocorrelation time (1 + a) / (1 - a)."""
    from mjtrack.core.metrics import mean_and_stderr

    rng = np.random.default_rng(3)
    a, K = 0.9, 200_000
    e = rng.standard_normal(K)
    x = np.empty(K)
    x[0] = e[0]
    for k in range(1, K):
        x[k] = a * x[k - 1] + e[k]
    mean, se = mean_and_stderr(x)
    var = 1 / (1 - a * a)
    assert se == pytest.approx(np.sqrt(var * (1 + a) / (1 - a) / K), rel=0.1)
    white = rng.standard_normal(K)
    assert mean_and_stderr(white)[1] == pytest.approx(1 / np.sqrt(K), rel=0.1)


def test_the_nees_verdict_does_not_call_an_untestable_series_consistent():
    """A mean within 1.96 standard errors of 4 is consistent only where that
    interval is narrower than 4 itself; a diverging filter's NEES (1e12 with a
    standard error of 1e12, or a spread that overflows) is ``unknown``."""
    from mjtrack.core.metrics import mean_and_stderr, nees_verdict

    assert nees_verdict(4.3, 0.5) == "consistent"
    assert nees_verdict(1.0, 0.2) == "pessimistic" and nees_verdict(30.0, 5.0) == "optimistic"
    assert nees_verdict(2.77e12, 1.57e12) == "unknown"  # (passes the mean test only by its width)
    assert nees_verdict(float("nan"), 0.1) == nees_verdict(5.0, float("inf")) == "unknown"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # (no overflow warning either)
        mean, se = mean_and_stderr(np.array([1.0, 3.0, 1e200, 2e300, 4.0, 1e250]))
    assert mean == pytest.approx(2e300 / 6) and se == math.inf
    assert nees_verdict(mean, se) == "unknown"


def test_a_diverged_filters_full_state_error_stays_finite():
    """estimate_series: errors of 1e170 m (a diverged filter) give finite
    position and full-state errors, the latter the 4-vector's length."""
    from mjtrack.core.metrics import estimate_series

    x_hat = np.array([[[3e170, 4e170, 0.0, 0.0], [1.0, 2.0, 2.0, 4.0]]])  # (K = 1, N = 2, 4)
    M = np.broadcast_to(np.eye(4), (1, 2, 4, 4)).copy()
    est = estimate_series(x_hat, M, np.zeros((1, 4)))
    assert est.error[0, 0] == pytest.approx(5e170) and est.state_error[0, 0] == pytest.approx(5e170)
    assert est.state_error[0, 1] == pytest.approx(5.0) and np.isfinite(est.mean_state_error).all()


def test_the_nees_band_is_the_chi_square_quantiles():
    """nees_band (computed without scipy.stats) against scipy.stats.chi2 and a table value."""
    from scipy.stats import chi2

    from mjtrack.core.metrics import chi2_quantile, nees_band

    for n in (1, 4, 16, 1024):
        want = chi2.ppf([0.025, 0.975], 4 * n) / n
        np.testing.assert_allclose(nees_band(n), want, rtol=1e-12)
    assert nees_band(1) == pytest.approx((0.4844, 11.1433), abs=1e-4)  # chi^2(4) table
    # both tails and the middle, 1 to 16384 degrees of freedom (N = 4096 UAVs)
    for k in (1, 2, 3, 5, 16, 99, 100, 1000, 16384):
        for p in (1e-300, 1e-30, 1e-6, 0.001, 0.025, 0.3, 0.5, 0.7, 0.975, 0.999, 1 - 1e-6):
            assert chi2_quantile(p, k) == pytest.approx(chi2.ppf(p, k), rel=1e-12), (p, k)
    with pytest.raises(ValueError, match="0 < p < 1"):
        chi2_quantile(1.0, 4)


def test_the_nees_band_follows_the_uavs_alive():
    """Two of four UAVs fail at 1 s: the team mean NEES averages the two left,
    so each tick is judged against the band of two UAVs (chi^2(8) / 2), not four."""
    from mjtrack.core.metrics import nees_band

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"run.duration_s": 20.0, "faults.uav_failures": [{"uav": 1, "t_s": 1.0}, {"uav": 2, "t_s": 1.0}]}
    )
    run = mjtrack.run(s, plant="kinematic")
    m = run.summary
    lo, hi = nees_band(2)
    assert m["nees_band"] == pytest.approx([lo, hi]) and lo == pytest.approx(1.09, abs=0.01)
    late = run.t >= 10.0
    a = np.array([tk.mean_nees for tk in run.ticks])[late]
    assert m["nees_inside_band_fraction"] == pytest.approx(np.mean((a >= lo) & (a <= hi)))
