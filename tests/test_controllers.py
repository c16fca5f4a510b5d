"""Where the paper's guarantees apply, the flocking baseline, and the safety layer."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT, random_team
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

import mjtrack
from mjtrack.core import reference
from mjtrack.core.control import ControlCommand, PotentialController, phi_a
from mjtrack.core.guarantees import PotentialParams, energy, energy_bound
from mjtrack.core.network import LinkSet, proximity_graph
from mjtrack.core.safety import BarrierFilter, LookaheadFilter

LAYERS = ["lookahead", "cbf"]  # control.safety's filters
PRM = PotentialParams(r=50.0, r_a=120.0, r_c=250.0, R=350.0, eps=0.1, alpha1=20.0, alpha2=20.0, c1=0.04, c2=0.4)


def sig(d, eps=0.1):
    """||z||_sigma as a function of ||z||, written out here."""
    return (np.sqrt(1 + eps * d * d) - 1) / eps


# -- the guarantee monitor ----------------------------------------------------------------------------
def test_energy_bound_by_hand():
    """c* = min(varphi_a(||r||_s), varphi_c(||R||_s)); each bump integrates to 2 alpha L / pi."""
    by_hand = min(2 * 20.0 * (sig(120.0) - sig(50.0)) / np.pi, 2 * 20.0 * (sig(350.0) - sig(250.0)) / np.pi)
    assert energy_bound(PRM) == pytest.approx(by_hand, rel=1e-12)
    assert energy_bound(PRM) == pytest.approx(2816.09, abs=0.01)  # paper defaults (the number)


@pytest.mark.parametrize("d", [80.0, 180.0, 300.0])
def test_energy_of_two_uavs_by_hand(d):
    """Two UAVs d apart on an initial link: x = (-+d/2, 0), v = (p1 - p2) / 2 about the centre, so
    H = V + c1 d^2 / 4 + ||p1 - p2||^2 / 4, V the one pair's potentials (quadrature of phi)."""
    q = np.array([[0.0, 0.0], [d, 0.0]])
    p = np.array([[20.0, 3.0], [25.0, -1.0]])
    g = proximity_graph(q, PRM.R)
    initial = LinkSet(2, np.array([0]), np.array([1]))
    s = sig(d)
    va = quad(lambda z: phi_a(z, 50.0, 120.0, 20.0, 0.1), sig(120.0), s)[0] if s < sig(120.0) else 0.0
    vc = (
        quad(lambda z: 20.0 * np.sin(np.pi * (z - sig(250.0)) / (sig(350.0) - sig(250.0))), sig(250.0), s)[0]
        if s > sig(250.0)
        else 0.0
    )
    dv = p[0] - p[1]
    H = va + vc + 0.04 * d * d / 4 + dv @ dv / 4
    assert energy(q, p, g, initial, PRM) == pytest.approx(H, rel=1e-9)
    assert energy(q, p, g, initial, PRM, as_printed=True) == pytest.approx(H - 0.04 * d * d / 4 + d * d / 4, rel=1e-9)


@pytest.mark.parametrize("path", EXAMPLES, ids=["example1", "example2"])
def test_guarantee_verdicts_on_the_paper_examples(path):
    run = mjtrack.run(mjtrack.load_scenario(path), plant="kinematic")
    m = run.summary
    assert m["guarantee_energy_bound"] == pytest.approx(2816.09, abs=0.01)
    assert m["guarantee_applies"] is False and m["guarantee_verdict"].startswith(
        "the paper's Proposition 3 does not apply to this run because"
    )
    assert not m["guarantee_b_ok"] and m["guarantee_b"] == 0.5 and m["guarantee_b_prime_after_10s"] > 2.5
    assert 0.5 < m["saturated_fraction"] < 0.7 and not m["guarantee_unsaturated"]
    # the speed limits: the kinematic plant clips p_v + a T to [20, 30] m/s, which Eq. (13) does not (counted here)
    v_next, a = run.speed + run.a_cmd * 0.1, run.a_cmd
    by_hand = np.mean(((v_next < 20.0) & (a < 0)) | ((v_next > 30.0) & (a > 0)))
    assert m["guarantee_speed_limited_fraction"] == pytest.approx(by_hand, abs=1e-12) and 0.7 < by_hand < 0.85
    assert "the speed limits [20, 30] m/s cut the commanded acceleration short" in m["guarantee_verdict"]
    assert not m["guarantee_bounded_noise"]
    if path.stem.endswith("1"):
        assert m["guarantee_energy_initial"] == pytest.approx(3559.5, abs=0.1) and not m["guarantee_energy_ok"]
        # (0.998 of the run: said so, not rounded to "100 %")
        assert "slower than the UAVs' minimum 20 m/s in 99.8 % of the run" in m["guarantee_verdict"]
        assert m["guarantee_initial_graph_complete"]
    else:
        assert not m["guarantee_initial_graph_complete"] and "not complete (3 of 6 links)" in m["guarantee_verdict"]


@pytest.mark.parametrize(
    "over, key, words",
    [
        ({}, None, None),
        ({"control.method": "flocking"}, "guarantee_paper_controller", "the flocking controller"),
        ({"control.command_delay_ticks": 2}, "guarantee_paper_controller", "2 ticks late"),
        ({"comms.packet_loss": 0.2}, "guarantee_perfect_network", "imperfect"),
        ({"sensing.detection_probability": 0.9}, "guarantee_perfect_network", "imperfect"),
    ],
)
def test_the_verdict_names_what_the_analysis_does_not_model(over, key, words):
    """Proposition 3 is about the paper's controller on Eq. (10) with every message:
    another controller, late commands or a lossy network each rule it out, by name."""
    m = mjtrack.run(mjtrack.load_scenario(EXAMPLES[0]).with_overrides(over), plant="kinematic", duration_s=3.0).summary
    flags = ("guarantee_paper_controller", "guarantee_perfect_network", "guarantee_ideal_airframe")
    assert all(m[f] is (f != key) for f in flags), {f: m[f] for f in flags}
    if words:
        assert words in m["guarantee_verdict"]


# -- the flocking baseline -------------------------------------------------------------------------------
def _controller(q0, method="paper", **kw):
    prm = dict(
        r=50.0,
        r_a=120.0,
        r_c=250.0,
        R=350.0,
        eps=0.1,
        alpha1=20.0,
        alpha2=20.0,
        c1=0.04,
        c2=0.4,
        b=0.5,
        accel_limits=(-5, 5),
        turn_rate_limits=(-0.3, 0.3),
    )
    prm.update(kw)
    return PotentialController(proximity_graph(q0, 350.0), method=method, **prm)


def test_flocking_is_the_paper_without_the_initial_links(rng):
    """Per agent: Eq. (15) with no attraction and velocity consensus over the current
    neighbours (mjtrack.core.reference); and, where the graph is still G_0, exactly the
    paper's controller with its attraction gain set to zero."""
    n = 20
    q0, q, p, speed, theta, x_hat = random_team(rng, n)
    g = proximity_graph(q, 350.0)
    cmd = _controller(q0, "flocking")(q, p, speed, theta, x_hat, g)
    c = reference.ControlParams(alpha2=0.0)
    nb = reference.neighbours(q, 350.0)
    for i in range(n):
        a, w, _ = reference.control_agent(i, q, p, speed, theta, x_hat[i], nb[i], set(nb[i]), c)
        assert cmd.a[i] == pytest.approx(a, abs=1e-10) and cmd.w[i] == pytest.approx(w, abs=1e-10)
    same = q0 + rng.normal(0, 1e-3, q0.shape)  # the links of G_0 and no others
    g0 = proximity_graph(same, 350.0)
    assert g0.n_links == proximity_graph(q0, 350.0).n_links
    a1 = _controller(q0, "flocking")(same, p, speed, theta, x_hat, g0)
    a2 = _controller(q0, "paper", alpha2=0.0)(same, p, speed, theta, x_hat, g0)
    np.testing.assert_array_equal(a1.a, a2.a)
    np.testing.assert_array_equal(a1.w, a2.w)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 12))
def test_flocking_is_permutation_equivariant(seed, n):
    rng = np.random.default_rng(seed)
    q0, q, p, speed, theta, x_hat = random_team(rng, n)
    perm = rng.permutation(n)
    cmd = _controller(q0, "flocking")(q, p, speed, theta, x_hat, proximity_graph(q, 350.0))
    pc = _controller(q0[perm], "flocking")(
        q[perm], p[perm], speed[perm], theta[perm], x_hat[perm], proximity_graph(q[perm], 350.0)
    )
    np.testing.assert_allclose(pc.a, cmd.a[perm], atol=1e-9)
    np.testing.assert_allclose(pc.w, cmd.w[perm], atol=1e-9)


def test_keys_the_chosen_methods_do_not_use_are_warned_of():
    """flocking has no attraction; without the safety layer its horizon and margin do
    nothing, and the look-ahead has no barrier rate. Changed from their defaults they
    warn (once each); defaults stay quiet."""
    import warnings

    from mjtrack.sim.scenario import SettingWarning

    base = mjtrack.load_scenario(EXAMPLES[0]).with_overrides({"run.duration_s": 1.0})
    s = base.with_overrides(
        {"control.method": "flocking", "control.attraction_gain_mps2": 99.0, "control.safety_horizon_s": 2.0}
    )
    with pytest.warns(SettingWarning) as got:
        mjtrack.Simulation(s, "kinematic")
    said = sorted(str(w.message).split(": ")[1] for w in got if isinstance(w.message, SettingWarning))
    assert said == ["control.attraction_gain_mps2", "control.safety_horizon_s"], said
    with pytest.warns(
        SettingWarning, match="control.safety_gamma_per_s: has no effect with control.safety = .lookahead"
    ):
        mjtrack.Simulation(
            base.with_overrides({"control.safety": "lookahead", "control.safety_gamma_per_s": 1.0}), "kinematic"
        )
    with warnings.catch_warnings():
        warnings.simplefilter("error", SettingWarning)
        mjtrack.Simulation(base.with_overrides({"control.method": "flocking"}), "kinematic")
        for layer in LAYERS:
            mjtrack.Simulation(
                base.with_overrides({"control.safety": layer, "control.safety_margin_m": 5.0}), "kinematic"
            )
        mjtrack.Simulation(
            base.with_overrides({"control.safety": "cbf", "control.safety_gamma_per_s": 1.0}), "kinematic"
        )


# -- the safety layer -------------------------------------------------------------------------------------
def _filter(kind="lookahead"):
    limits = dict(r=50.0, R=350.0, accel_limits=(-5.0, 5.0), turn_rate_limits=(-0.3, 0.3), speed_limits=(20.0, 30.0))
    return LookaheadFilter(**limits) if kind == "lookahead" else BarrierFilter(**limits, period_s=0.1)


@pytest.mark.parametrize("kind", LAYERS)
def test_the_filter_is_silent_when_no_barrier_is_active(rng, kind):
    n = 9
    q = np.stack(np.meshgrid(np.arange(3), np.arange(3)), -1).reshape(-1, 2) * 200.0
    theta = np.zeros(n)  # all flying east together: no pair closes in 4 s, no link stretches
    speed = np.full(n, 25.0)
    p = speed[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)
    x_hat = np.tile([600.0, 300.0, 25.0, 0.0], (n, 1))
    ctl = _controller(q)
    g = proximity_graph(q, 350.0)
    cmd = ctl(q, p, speed, theta, x_hat, g)
    out, active = _filter(kind)(q, p, speed, theta, cmd, g, ctl.initial_link_mask(g))
    assert not active.any()
    assert out.a is cmd.a and out.w is cmd.w  # the very same arrays


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 30),
    spread=st.sampled_from([150.0, 400.0, 1500.0]),
    kind=st.sampled_from(LAYERS),
)
def test_the_filter_never_leaves_the_input_limits(seed, n, spread, kind):
    rng = np.random.default_rng(seed)
    q0, q, p, speed, theta, x_hat = random_team(rng, n, spread)
    ctl = _controller(q0)
    g = proximity_graph(q, 350.0)
    cmd = ctl(q, p, speed, theta, x_hat, g)
    out, active = _filter(kind)(q, p, speed, theta, cmd, g, ctl.initial_link_mask(g))
    assert np.all((out.a >= -5.0) & (out.a <= 5.0) & (out.w >= -0.3) & (out.w <= 0.3))
    np.testing.assert_array_equal(out.a[~active], cmd.a[~active])
    np.testing.assert_array_equal(out.w[~active], cmd.w[~active])


def test_the_filter_turns_two_head_on_uavs_apart():
    q = np.array([[0.0, 0.0], [240.0, 0.0]])
    theta = np.array([0.0, np.pi])  # head on, closing at 50 m/s: inside r in under 4 s
    speed = np.full(2, 25.0)
    p = speed[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)
    ctl = _controller(q, b=0.0)
    g = proximity_graph(q, 350.0)
    cmd = ctl(q, p, speed, theta, np.tile([120.0, 0.0, 0.0, 0.0], (2, 1)), g)
    out, active = _filter()(q, p, speed, theta, cmd, g, ctl.initial_link_mask(g))
    assert active.all() and np.abs(out.w).min() > 0.1  # both turn


@pytest.mark.parametrize(("kind", "free"), [("lookahead", 240.0), ("cbf", 200.0)])
def test_the_filter_says_when_no_command_keeps_every_barrier(kind, free):
    """Two UAVs 30 m apart flying straight at each other: inside r already, no command keeps the r barrier, so
    the layer flies the least bad and marks both unresolved; ``free`` m apart it can part them, and nothing is
    marked. Each candidate of UAV 0 given as its nominal command: none is left alone (none clears)."""
    for gap, stuck in ((30.0, True), (free, False)):
        q = np.array([[0.0, 0.0], [gap, 0.0]])
        theta = np.array([0.0, np.pi])
        speed = np.full(2, 25.0)
        p = speed[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)
        ctl = _controller(q, b=0.0)
        g = proximity_graph(q, 350.0)
        cmd = ctl(q, p, speed, theta, np.tile([120.0, 0.0, 0.0, 0.0], (2, 1)), g)
        out, active = _filter(kind)(q, p, speed, theta, cmd, g, ctl.initial_link_mask(g))
        assert out.unresolved is not None and out.unresolved.tolist() == [stuck, stuck], (kind, gap)
        if stuck:  # every candidate command of UAV 0, UAV 1 flying straight: all come within r of it
            f = _filter(kind)
            for a, w in zip(f.cand_a, f.cand_w):
                one = cmd._replace(a=np.array([a, cmd.a[1]]), w=np.array([w, cmd.w[1]]))
                again, _ = f(q, p, speed, theta, one, g, ctl.initial_link_mask(g))
                assert again.unresolved is not None and again.unresolved[0], (kind, a, w)


def test_a_log_without_the_unresolved_field_says_not_known():
    """A log written before safety_unresolved_count (simulated: the column dropped) of a run with a layer:
    run_metrics says its fraction is not known (None), not 0; without a layer it is 0 (nothing to resolve).
    Likewise the closest approach to a failed UAV: None, not a count of 0, without min_failed_distance."""
    from mjtrack.analysis.metrics import run_metrics
    from mjtrack.sim.fields import TickBatch
    from mjtrack.sim.results import RunData

    def older(run, *names):
        cols = {f: getattr(run.ticks, f) for f in run.ticks.fields if f not in names}
        return RunData(run.header, run.end, TickBatch(run.ticks.k, run.ticks.t, cols, run.ticks.link_offsets))

    s = mjtrack.load_scenario(ROOT / "scenarios" / "grid16.toml").with_overrides({"run.duration_s": 8.0})
    safe = mjtrack.run(s.with_overrides({"control.safety": "cbf"}), plant="kinematic", covariances=True)
    assert run_metrics(safe)["safety_unresolved_fraction"] == pytest.approx(safe.safety_unresolved.mean())
    assert (
        run_metrics(older(safe, "safety_unresolved", "safety_unresolved_count"))["safety_unresolved_fraction"] is None
    )
    bare = mjtrack.run(s, plant="kinematic", covariances=True)
    assert run_metrics(older(bare, "safety_unresolved", "safety_unresolved_count"))["safety_unresolved_fraction"] == 0
    m = run_metrics(older(bare, "min_failed_distance"))
    assert m["ticks_closer_than_r_to_failed"] is None and m["min_distance_to_failed_m"] is None
    assert run_metrics(bare)["ticks_closer_than_r_to_failed"] == 0  # (known: no UAV failed)


def test_rerun_rings_the_uavs_whose_safety_layer_gave_up(tmp_path):
    """world/uavs/unresolved in run.rrd holds, at each tick, the positions of the UAVs marked
    safety_unresolved there (read back with Rerun's own reader); a run without a layer logs no such entity."""
    from test_record import _rrd_rows

    from mjtrack.cli import main

    grid = ROOT / "scenarios" / "grid16.toml"
    args = ["run", str(grid), "--plant", "kinematic", "--duration", "30", "--no-mcap"]
    assert main([*args, "--set", "control.safety=cbf", "--out", str(tmp_path / "cbf")]) == 0
    cbf = mjtrack.load_scenario(grid).with_overrides({"control.safety": "cbf"})
    mem = mjtrack.run(cbf, "kinematic", duration_s=30.0)
    got = _rrd_rows(tmp_path / "cbf" / "run.rrd", "/world/uavs/unresolved", "Points2D:positions")
    stuck = mem.safety_unresolved
    assert stuck.any()
    t_ns = np.round(mem.t * 1e9).astype(np.int64)
    for k in [int(np.argmax(stuck.sum(axis=1))), 0, len(mem.t) - 1]:
        pts = np.array(got.get(int(t_ns[k]), [])).reshape(-1, 2)
        np.testing.assert_allclose(pts, mem.q[k][stuck[k]], rtol=1e-6)
    assert main([*args, "--out", str(tmp_path / "bare")]) == 0
    assert not _rrd_rows(tmp_path / "bare" / "run.rrd", "/world/uavs/unresolved", "Points2D:positions")


def _closest_approach(d, dv, H, samples=200_001):
    """min over t in [0, H] of |d + t dv| by dense sampling: not the closed form."""
    t = np.linspace(0.0, H, samples)[:, None]
    return np.hypot(*(d + t * dv).T).min()


def test_the_barrier_half_plane_is_the_derivative_of_the_closest_approach(rng):
    """BarrierFilter's row n . u_a <= bound is h' + gamma h >= 0 with h' the rate
    of change of the closest approach (r barrier) and of the link's length H_R
    ahead (R barrier) when UAV a accelerates by u and b flies straight: checked
    against a finite difference of both distances, computed here by dense
    sampling and by hand, over random pairs."""
    f = _filter("cbf")
    checked = {0: 0, 1: 0}
    for _ in range(60):
        q = np.array([[0.0, 0.0], rng.uniform(-300, 300, 2)])
        p = rng.uniform(-30, 30, (2, 2))
        g = proximity_graph(q, 350.0)
        if not g.n_links:
            continue
        link, nx, ny, bound = f.barriers(g, p, np.ones(1, bool))
        n_r = f.barriers(g, p, np.zeros(1, bool))[0].size  # the r rows come first
        d, dv = q[1] - q[0], p[1] - p[0]
        for k in range(link.size):
            r_row = k < n_r
            n_ = np.array([nx[k], ny[k]])
            u = rng.uniform(-5, 5, 2)
            eps = 1e-4  # a's velocity changes by u eps: the pair's relative velocity by -u eps
            if r_row:
                h = lambda dv_: _closest_approach(d + eps * dv_, dv_, 4.0) - 60.0
                h0 = _closest_approach(d, dv, 4.0) - 60.0
                lever = min(-(d @ dv) / (dv @ dv), 4.0)  # t*, clipped to the horizon
            else:
                h = lambda dv_: 340.0 - np.hypot(*(d + eps * dv_ + 1.0 * dv_))
                h0 = 340.0 - np.hypot(*(d + dv))
                lever = 1.0
            rate = (h(dv - u * eps) - h0) / eps  # h' under u
            assert rate == pytest.approx(n_ @ dv - lever * (n_ @ u), abs=2e-2 * (1 + abs(rate)))
            assert bound[k] == pytest.approx((n_ @ dv + 0.5 * h0) / lever, rel=1e-6, abs=1e-6)
            checked[0 if r_row else 1] += 1
    assert checked[0] > 5 and checked[1] > 5, checked


def test_the_barrier_turns_two_nearly_head_on_uavs_apart():
    """Closing at 50 m/s, 5 m off each other's line, 150 m apart: the straight
    lines pass 5 m apart in 3 s. Both turn, each away from the other (the
    half-plane's normal is across the line: turning is what clears it)."""
    q = np.array([[0.0, 0.0], [150.0, 5.0]])
    theta = np.array([0.0, np.pi])
    speed = np.full(2, 25.0)
    p = speed[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)
    g = proximity_graph(q, 350.0)
    cmd = _controller(q, b=0.0)(q, p, speed, theta, np.tile([75.0, 2.5, 0.0, 0.0], (2, 1)), g)
    cmd = cmd._replace(a=np.zeros(2), w=np.zeros(2))
    out, active = _filter("cbf")(q, p, speed, theta, cmd, g, np.ones(1, bool))
    assert active.all()
    assert out.w[0] < -0.05 and out.w[1] < -0.05  # UAV 0 (below, flying +x) turns right; UAV 1 (flying -x) too


def test_the_barrier_parts_two_uavs_on_an_exact_collision_course():
    """Head on along the y axis, 340 m apart: p_ab has no x part to the bit (cos(pi/2) is
    the same for both). Beyond H (t* = 6.8 s) the closest approach lies along the line and
    the barrier brakes both; once they are within H of it, c is exactly 0 and its normal
    undefined, and the r barrier pushes across p_ab, each UAV to its own side. Flown through
    a unicycle (Eq. 10, written here) with the filter alone in the loop, the pair stays
    above r (it came to 0.6 m when such a pair had no r barrier)."""
    f = _filter("cbf")
    q = np.array([[0.0, 0.0], [0.0, 340.0]])
    theta = np.array([np.pi / 2, -np.pi / 2])
    speed = np.full(2, 25.0)
    p = speed[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)
    assert p[1, 0] - p[0, 0] == 0.0
    g = proximity_graph(q, 350.0)
    cmd0 = _controller(q, b=0.0)(q, p, speed, theta, np.tile([0.0, 170.0, 0.0, 0.0], (2, 1)), g)
    cmd0 = cmd0._replace(a=np.zeros(2), w=np.zeros(2))
    out, active = f(q, p, speed, theta, cmd0, g, np.ones(1, bool))
    assert active.all() and (out.a < 0.0).all()
    closest, turned = np.inf, []
    for _ in range(150):  # 15 s at T = 0.1 s
        g = proximity_graph(q, 350.0)
        cmd, _ = f(q, p, speed, theta, cmd0, g, np.ones(g.n_links, bool))
        turned.append(cmd.w.copy())
        speed = np.clip(speed + cmd.a * 0.1, 20.0, 30.0)
        theta = theta + cmd.w * 0.1
        p = speed[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)
        q = q + p * 0.1
        closest = min(closest, float(np.hypot(*(q[1] - q[0]))))
    assert closest > 50.0, closest
    w = np.array(turned)
    assert (w > 0.0).all(axis=1).any()  # both turn left, each to its own side of the line


def test_the_barrier_screen_covers_speeds_beyond_the_limits():
    """Within the limits any command gives |u| <= u_max = hypot(a_max, p_v,max w_max); a
    UAV past a speed limit is pulled back within the tick (T = 0.1 s), so the screen's
    bound grows with it: 30.5 m/s turns harder than u_max allows, 19 m/s accelerates at
    10 m/s^2."""
    f = _filter("cbf")
    assert f.screen_bound(np.array([20.0, 25.0, 30.0])) == pytest.approx(np.hypot(5.0, 9.0))
    assert f.screen_bound(np.array([30.5])) == pytest.approx(np.hypot(5.0, 30.5 * 0.3))
    assert f.screen_bound(np.array([19.0, 25.0])) == pytest.approx(np.hypot(10.0, 9.0))
    ux, uy = f.accelerations(np.array([19.0]), np.ones(1), np.zeros(1), np.array([-5.0]), np.array([0.3]))
    assert np.hypot(ux, uy)[0] == pytest.approx(np.hypot(10.0, 19.0 * 0.3))


@pytest.mark.parametrize("n", [2, 40])  # numpy, compiled
def test_the_lookahead_screen_covers_speeds_beyond_the_limits(rng, n, monkeypatch):
    """A UAV beyond a speed limit is clipped back at once, a jump no acceleration
    limit bounds: the screen must still keep every link some command could break.
    The filter with its screen equals one that screens nothing, on random states
    with speeds of 5-60 m/s (limits 20-30), and on a pair the fixed bound missed
    (5 m/s clipped to 20 m/s carries UAV 1 60 m further along its track in 4 s)."""
    f = _filter("lookahead")
    cases = [(np.array([[0.0, 0.0], [239.0, 123.0]]), np.array([60.0, 5.0]), np.array([-2.94, 0.94]))] if n == 2 else []
    for _ in range(40):
        q = rng.uniform(0, 300 if n == 2 else 1500, (n, 2))
        cases.append((q, rng.uniform(5.0, 60.0, n), rng.uniform(-np.pi, np.pi, n)))
    for q, speed, theta in cases:
        p = speed[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)
        g = proximity_graph(q, 350.0)
        init = np.ones(g.a.size, bool)
        cmd = ControlCommand(np.zeros((len(q), 2)), np.zeros(len(q)), np.zeros(len(q)), np.zeros(len(q), bool))
        out, active = f(q, p, speed, theta, cmd, g, init)
        with monkeypatch.context() as m:
            m.setattr(LookaheadFilter, "thresholds", lambda self, speed: (np.inf, -np.inf))  # every link at risk
            ref, ref_active = f(q, p, speed, theta, cmd, g, init)
        np.testing.assert_array_equal(active, ref_active)
        np.testing.assert_array_equal(out.a, ref.a)
        np.testing.assert_array_equal(out.w, ref.w)


@pytest.mark.parametrize("kind", LAYERS)
def test_the_filter_predicts_ground_paths_in_a_wind(kind):
    """Speed and heading are air-relative in a wind, the neighbours' p over the
    ground: each UAV's own path drifts with the air. Two UAVs in trail 80 m
    apart at the same airspeed and heading in a 10 m/s tailwind keep their
    distance (silent, as in still air); the one behind at 30 m/s against 20
    m/s closes to 40 m in 4 s (inside r + margin = 60 m): it acts."""
    wind = np.array([10.0, 0.0])
    q = np.array([[0.0, 0.0], [80.0, 0.0]])
    theta = np.zeros(2)
    ctl = _controller(q, b=0.0)
    g = proximity_graph(q, 350.0)
    x_hat = np.tile([2000.0, 0.0, 25.0, 0.0], (2, 1))
    for speed, acts in ((np.array([25.0, 25.0]), [False, False]), (np.array([30.0, 20.0]), [True, True])):
        p = speed[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1) + wind
        cmd = ctl(q, p, speed, theta, x_hat, g)
        cmd = cmd._replace(a=np.zeros(2), w=np.zeros(2))  # (hold speed and heading: the barrier alone decides)
        out, active = _filter(kind)(q, p, speed, theta, cmd, g, ctl.initial_link_mask(g))
        assert active.tolist() == acts, speed
        if acts[0]:
            assert out.a[0] < 0.0 or abs(out.w[0]) > 0.0  # the one behind slows or turns away


@pytest.mark.slow
def test_the_safety_layer_keeps_r_on_the_16_uav_grid(tmp_path):
    """scenarios/grid16.toml: the paper's controller alone brings pairs within r;
    with either safety filter at least 19 of 20 seeds keep every pair above r, on
    both plants (the 80 runs as a sweep on two workers, the seeds a sweep runs)."""
    from mjtrack.experiments.sweep import Sweep, parse_grid, run_sweep

    s = mjtrack.load_scenario(ROOT / "scenarios" / "grid16.toml")
    for plant in ("kinematic", "mujoco"):
        assert not mjtrack.run(s, plant=plant).summary["safety_distance_kept"], plant
    sweep = Sweep(s, 20, parse_grid([f"control.safety={','.join(LAYERS)}"]), ["kinematic", "mujoco"])
    rows = run_sweep(sweep, tmp_path, engine="local", workers=2, progress=False)["rows"]
    assert (rows.status == "ok").all() and len(rows) == 80
    kept = rows.groupby(["param.control.safety", "plant"])["safety_distance_kept"].agg(["sum", "size"])
    assert (kept["size"] == 20).all() and (kept["sum"] >= 19).all(), kept


def test_the_safety_layer_says_where_it_acted(tmp_path):
    """safety_active per UAV-tick: logged, counted in the summary, read back from the
    MCAP log by analyze; zero without the layer; a filtered command differs from
    what the controller alone commands on the same state."""
    from mjtrack.analysis.metrics import run_metrics
    from mjtrack.analysis.runlog import load_run
    from mjtrack.cli import main

    s = mjtrack.load_scenario(ROOT / "scenarios" / "grid16.toml").with_overrides({"run.duration_s": 15.0})
    bare = mjtrack.run(s, plant="kinematic")
    assert not bare.ticks.safety_active.any() and bare.summary["safety_active_fraction"] == 0
    safe = mjtrack.run(s.with_overrides({"control.safety": "lookahead"}), plant="kinematic")
    act = safe.ticks.safety_active
    assert act.shape == (150, 16) and act.any()
    np.testing.assert_array_equal(safe.ticks.safety_active_count, act.sum(axis=1))
    assert safe.summary["safety_active_fraction"] == pytest.approx(act.mean())
    assert (safe.summary["controller"], safe.summary["safety"]) == ("paper", "lookahead")
    # both runs are identical up to the first tick the filter acts
    k = int(np.argmax(act.any(axis=1)))
    np.testing.assert_array_equal(bare.ticks.q[: k + 1], safe.ticks.q[: k + 1])
    i = act[k]
    assert np.all(
        (bare.ticks.a_cmd[k, i] != safe.ticks.a_cmd[k, i]) | (bare.ticks.w_cmd[k, i] != safe.ticks.w_cmd[k, i])
    )
    # written to the log and read back
    out = tmp_path / "run"
    assert (
        main(
            [
                "run",
                str(ROOT / "scenarios" / "grid16.toml"),
                "--plant",
                "kinematic",
                "--duration",
                "15",
                "--set",
                "control.safety=lookahead",
                "--out",
                str(out),
                "--no-rerun",
            ]
        )
        == 0
    )
    logged = load_run(out / "run.mcap")
    np.testing.assert_array_equal(logged.ticks.safety_active, act)
    assert run_metrics(logged)["safety_active_fraction"] == pytest.approx(act.mean())
    # ... and where it found no command that keeps every barrier (a subset of the UAV-ticks it looked at)
    stuck = safe.ticks.safety_unresolved
    assert not bare.ticks.safety_unresolved.any() and bare.summary["safety_unresolved_fraction"] == 0
    np.testing.assert_array_equal(logged.ticks.safety_unresolved, stuck)
    np.testing.assert_array_equal(safe.ticks.safety_unresolved_count, stuck.sum(axis=1))
    assert safe.summary["safety_unresolved_fraction"] == pytest.approx(stuck.mean())
    assert run_metrics(logged)["safety_unresolved_fraction"] == pytest.approx(stuck.mean())


def test_a_command_delay_shifts_the_commands_the_plant_gets():
    """With control.command_delay_ticks = d the plant flies the controller's
    commands d ticks late (and holds speed and heading before the first):
    replaying the delayed run's commands, shifted by d, through a fresh
    kinematic plant gives its trajectory exactly."""
    from mjtrack.sim.plants import make_plant

    d = 3
    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides({"run.duration_s": 10.0, "control.command_delay_ticks": d})
    run = mjtrack.run(s, plant="kinematic")
    plant = make_plant("kinematic", s)
    state = plant.reset()
    zero = np.zeros(s.n_uav)
    for k in range(len(run.t) - 1):
        np.testing.assert_array_equal(state.q, run.q[k])
        a, w = (run.a_cmd[k - d], run.w_cmd[k - d]) if k >= d else (zero, zero)
        state = plant.step(a, w, run.target_accel[k])
    np.testing.assert_array_equal(state.q, run.q[-1])
    np.testing.assert_allclose(run.speed[: d + 1], 21.0)  # held until the first command arrives
    bare = mjtrack.run(s.with_overrides({"control.command_delay_ticks": 0}), plant="kinematic")
    assert not np.array_equal(bare.q[d + 1 :], run.q[d + 1 :])
