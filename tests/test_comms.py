"""Imperfect networks and sensors: packets, losses, latency, failures, missed detections."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT

import mjtrack
from mjtrack.core import reference
from mjtrack.core.comms import LinkFailure, Network, fade_probability
from mjtrack.core.estimation import kcf_update
from mjtrack.core.motion import cv_matrices
from mjtrack.core.network import DENSE_MAX_N, proximity_graph, subgraph

T = 0.1


def _net(n=6, seed=0, **kw):
    return Network(n, T, 350.0, np.random.default_rng(seed), (("state", "state"), ("est", "estimate")), **kw)


def _line(n=6, spacing=100.0):
    """n UAVs on a line: a fixed graph with links up to 350 m."""
    q = np.stack([spacing * np.arange(n), np.zeros(n)], axis=1)
    return q, proximity_graph(q, 350.0)


# -- the network alone ------------------------------------------------------------------------------
def test_gilbert_elliott_has_the_configured_rate_and_bursts():
    """One long fixed-seed sample on a fixed graph: the long-run loss rate and the
    mean burst length are the configured ones (within 4 standard errors)."""
    p, L, K = 0.3, 6.0, 20000
    q, g = _line(4)
    net = _net(4, packet_loss=p, loss_model="gilbert_elliott", mean_burst_ticks=L)
    lost = np.stack([~net.exchange(k, g, np.zeros((4, 8))).delivered for k in range(K)])  # (K, E)
    lam = (
        1 - p / (L * (1 - p)) - 1 / L
    )  # the chain's autocorrelation: var of the mean inflates by (1 + lam) / (1 - lam)
    se = np.sqrt(p * (1 - p) * (1 + lam) / (1 - lam) / (K * lost.shape[1]))
    assert abs(lost.mean() - p) < 4 * se, (lost.mean(), se)
    bursts = []
    for e in range(lost.shape[1]):  # lengths of the runs of consecutive losses
        x = np.concatenate([[0], lost[:, e].astype(int), [0]])
        starts, ends = np.flatnonzero(np.diff(x) == 1), np.flatnonzero(np.diff(x) == -1)
        bursts += list(ends - starts)
    bursts = np.asarray(bursts)
    assert abs(bursts.mean() - L) < 4 * bursts.std() / np.sqrt(bursts.size), bursts.mean()  # geometric, mean L


@pytest.mark.parametrize("compiled", [True, False])
def test_an_alternating_chain_starts_each_link_at_the_long_run_rate(compiled):
    """packet_loss 0.5 with bursts of one tick is a chain that alternates Good and
    Bad every tick (lambda = -1): a link new in range starts Bad with probability
    0.5 (its own phase), not every link Good on the same ticks whatever the seed."""
    from mjtrack.core import comms, kernels

    assert comms._NEVER == kernels.NEVER_TICK  # (the two paths' "never drawn")
    q, g = _line(6)
    first = []
    for seed in range(60):
        net = _net(6, seed, packet_loss=0.5, loss_model="gilbert_elliott", mean_burst_ticks=1.0, compiled=compiled)
        lost = np.stack([~net.exchange(k, g, np.zeros((6, 8))).delivered for k in range(4)])  # (4, E)
        np.testing.assert_array_equal(lost[1:], ~lost[:-1])  # then each link alternates
        first.append(lost[0])
    first = np.concatenate(first).astype(float)
    assert abs(first.mean() - 0.5) < 4 * np.sqrt(0.25 / first.size), first.mean()


def test_iid_losses_are_independent_across_links_and_ticks():
    p, K = 0.4, 20000
    q, g = _line(4)
    net = _net(4, packet_loss=p)
    lost = np.stack([~net.exchange(k, g, np.zeros((4, 8))).delivered for k in range(K)]).astype(float)
    assert abs(lost.mean() - p) < 4 * np.sqrt(p * (1 - p) / lost.size)
    c = np.corrcoef(lost.T)  # across links
    off = c[~np.eye(c.shape[0], dtype=bool)]
    assert np.abs(off).max() < 4 / np.sqrt(K)
    lag = [np.corrcoef(lost[:-1, e], lost[1:, e])[0, 1] for e in range(lost.shape[1])]  # across ticks
    assert np.abs(lag).max() < 4 / np.sqrt(K)


def test_range_fading_and_link_failures():
    assert fade_probability(np.array([0.0, 200.0, 275.0, 350.0, 400.0]), 200.0, 350.0) == pytest.approx(
        [1.0, 1.0, 0.5, 0.0, 0.0]
    )
    q, g = _line(4)  # links at 100, 200, 300 m
    net = _net(4, fade_start_m=150.0)
    got = np.stack([net.exchange(k, g, np.zeros((4, 8))).delivered for k in range(4000)]).mean(axis=0)
    want = fade_probability(np.concatenate([g.dist, g.dist]), 150.0, 350.0)
    np.testing.assert_allclose(got, want, atol=0.04)
    net = _net(4, link_failures=[LinkFailure(1, 2, 3, 5)])
    for k in range(7):
        ex = net.exchange(k, g, np.zeros((4, 8)))
        pair = (g.a == 1) & (g.b == 2)
        through = ex.delivered[: g.n_links].astype(int) + ex.delivered[g.n_links :]
        assert through[pair] == (0 if 3 <= k < 5 else 2)
        assert (through[~pair] == 2).all()


def test_gilbert_elliott_with_fading_from_one_draw():
    """Bursts and fading decided by one draw per packet: each link delivers
    (1 - p) f(d) of its packets, the chain keeps its bursts (its state is
    the Good/Bad of the draw alone), and fading is independent of it (a
    Good packet fades with probability 1 - f(d), whatever the chain did the
    tick before)."""
    p, L, K = 0.3, 5.0, 20000
    q, g = _line(4)  # links at 100, 200, 300 m: f = 1, 0.85, 0.15 with fading from 150 m
    net = _net(4, packet_loss=p, loss_model="gilbert_elliott", mean_burst_ticks=L, fade_start_m=150.0)
    got = np.stack([net.exchange(k, g, np.zeros((4, 8))).delivered for k in range(K)])  # (K, E)
    f = fade_probability(np.concatenate([g.dist, g.dist]), 150.0, 350.0)
    np.testing.assert_allclose(got.mean(axis=0), (1 - p) * f, atol=0.03)
    near = got[:, g.dist.size :][:, 0]  # a 100 m link (f = 1): the chain alone, bursts of mean L
    x = np.concatenate([[0], (~near).astype(int), [0]])
    bursts = np.flatnonzero(np.diff(x) == -1) - np.flatnonzero(np.diff(x) == 1)
    assert abs(bursts.mean() - L) < 4 * bursts.std() / np.sqrt(bursts.size), bursts.mean()
    far = int(np.argmin(f))  # the 300 m link
    good_before = got[:-1, far]  # delivered at k - 1: the chain was Good then
    rate = got[1:, far][good_before].mean()  # P(delivered | delivered the tick before)
    chain_stays_good = 1 - p / (L * (1 - p))
    assert abs(rate - chain_stays_good * f[far]) < 0.03, (rate, chain_stays_good * f[far])


def test_latency_delivers_the_packets_of_d_ticks_before():
    """With latency d every packet arrives d ticks after it was sent, as it was
    sent (drop); nothing arrives before tick d."""
    d, n = 3, 5
    q, g = _line(n)
    net = _net(n, latency_ticks=d, stale="drop")
    sent = []
    for k in range(10):
        pay = np.random.default_rng(k).normal(size=(n, 8))
        sent.append(pay)
        ex = net.exchange(k, g, pay)
        box = ex.inboxes["est"]
        if k < d:
            assert box.i.size == 0
            continue
        assert box.i.size == 2 * g.n_links and (box.age == d).all()
        np.testing.assert_array_equal(box.x, sent[k - d][box.j, 4:8])
        np.testing.assert_array_equal(ex.inboxes["state"].x, sent[k - d][box.j, 0:4])


def test_hold_bridges_a_lost_packet_with_the_last_one_predicted_forward():
    n = 3
    q, g = _line(n)
    net = _net(n, stale="hold", max_age_ticks=4, link_failures=[LinkFailure(0, 1, 2, 100)])
    pay = np.zeros((n, 8))
    pay[:, 2:4] = [1.0, -2.0]  # the state's velocity: positions move by age T p
    pay[:, 0] = np.arange(n) * 10.0
    for k in range(8):
        box = net.exchange(k, g, pay).inboxes["state"]
        held = (box.i == 0) & (box.j == 1)
        if k < 2:  # fresh
            assert held.sum() == 1 and box.age[held] == 0
        elif k <= 1 + 4:  # the packet of tick 1, held and predicted forward
            age = k - 1
            assert box.age[held] == age
            np.testing.assert_allclose(box.x[held][0], [10.0 + age * T * 1.0, -age * T * 2.0, 1.0, -2.0])
        else:  # older than max_age_ticks: forgotten
            assert not held.any()
        other = (box.i == 0) & (box.j == 2)
        assert other.sum() == 1 and box.age[other] == 0  # 0 - 2 (200 m) is not failed


@pytest.mark.parametrize("n", [4, DENSE_MAX_N, DENSE_MAX_N + 1, 150])  # both sides of the dense/sparse switch
@pytest.mark.parametrize(
    "kw",
    [
        dict(packet_loss=0.3),
        dict(packet_loss=0.3, loss_model="gilbert_elliott", mean_burst_ticks=5.0, fade_start_m=250.0, latency_ticks=2),
        dict(packet_loss=0.2, loss_model="gilbert_elliott", mean_burst_ticks=3.0, stale="hold", max_age_ticks=4,
             link_failures=[LinkFailure(0, 2, 3, 30), LinkFailure(3, 1, 10, 12)]),
        dict(packet_loss=0.1, fade_start_m=200.0, latency_ticks=1, stale={"estimate": "hold"}, channels=["state"]),
        dict(packet_loss=0.5, loss_model="gilbert_elliott", latency_ticks=3, stale={"state": "hold"}, max_age_ticks=5),
        dict(packet_loss=1.0, loss_model="gilbert_elliott", stale="hold"),
        dict(packet_loss=0.5, loss_model="gilbert_elliott", mean_burst_ticks=1.0),
    ],
)  # fmt: skip
def test_the_compiled_exchange_equals_the_numpy_steps(n, kw):
    """kernels.link_exchange (every run's exchange) against the numpy path of
    Network on random moving teams whose links come, go and come back, and
    whose UAV 1 falls silent: every output identical, tick by tick."""
    blocks = (("state", "state"), ("est", "estimate"), ("est2", "estimate"))
    out = []
    for compiled in (True, False):
        rng = np.random.default_rng(7)
        net = Network(n, T, 350.0, np.random.default_rng(8), blocks, compiled=compiled, **kw)
        q = rng.uniform(0, 800 if n < 20 else 2500, (n, 2))
        ticks = []
        for k in range(40):
            q = q + rng.normal(0, 40, (n, 2))
            g = proximity_graph(q, 350.0)
            if k >= 20:
                g = subgraph(g, (g.a != 1) & (g.b != 1))
            ticks.append(net.exchange(k, g, rng.normal(size=(n, 12))))
        out.append(ticks)
    used = 0
    for c, r in zip(*out):
        np.testing.assert_array_equal(c.delivered, r.delivered)
        np.testing.assert_array_equal(c.edge_age, r.edge_age)
        assert c.inboxes.keys() == r.inboxes.keys()
        for name, box in c.inboxes.items():
            ref = r.inboxes[name]
            if box is None or ref is None:
                assert box is ref is None
                continue
            for field in ("i", "j", "x", "age"):
                np.testing.assert_array_equal(getattr(box, field), getattr(ref, field), err_msg=f"{name}.{field}")
            f = np.random.default_rng(0).normal(size=(box.i.size, 3))
            np.testing.assert_allclose(box.sum(f), ref.sum(f), rtol=1e-12, atol=1e-12)
            used += box.i.size
    assert (used > 0) == (kw["packet_loss"] < 1.0)


# -- the filter and the controller with messages ----------------------------------------------------
def test_the_consensus_uses_the_priors_received(rng):
    """kcf_update with an inbox equals the per-agent reference run with each
    neighbour's prior as UAV i received it (here: 2 ticks old, some lost)."""
    n = 12
    q = rng.uniform(0, 700, (n, 2))
    g = proximity_graph(q, 350.0)
    x_old, x_now = (np.hstack([rng.normal(600, 20, (n, 2)), rng.normal(10, 3, (n, 2))]) for _ in range(2))
    Lm = rng.normal(size=(n, 4, 4))
    P = Lm @ Lm.transpose(0, 2, 1) * 50 + 10 * np.eye(4)
    z, rho = rng.normal(600, 20, (n, 2)), rng.uniform(50, 500, n)
    net = _net(n, seed=3, latency_ticks=2, packet_loss=0.3, stale="drop")
    for k, x in enumerate([x_old, x_now, x_now]):
        box = net.exchange(k, g, np.concatenate([np.zeros((n, 4)), x], axis=1)).inboxes["est"]
    assert 0 < box.i.size < 2 * g.n_links  # some lost
    x_hat, M = kcf_update(x_now, P, z, rho, g, 0.5, True, box)
    for i in range(n):
        heard = sorted(box.j[box.i == i].tolist())
        mix = x_old.copy()  # what i knows of its neighbours: their priors of two ticks before
        mix[i] = x_now[i]  # and its own, now
        x_ref, M_ref = reference.kcf_update_agent(i, mix, P, z, rho, heard, 0.5, True)
        np.testing.assert_allclose(x_hat[i], x_ref, rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(M[i], M_ref, rtol=1e-8, atol=1e-8)


def test_the_controller_uses_the_states_received(rng):
    from mjtrack.core.control import PotentialController

    n = 10
    q0 = rng.uniform(0, 600, (n, 2))
    g0 = proximity_graph(q0, 350.0)
    q = q0 + rng.normal(0, 20, (n, 2))
    g = proximity_graph(q, 350.0)
    p = rng.normal(0, 15, (n, 2))
    speed, theta = np.hypot(p[:, 0], p[:, 1]) + 20.0, rng.uniform(-np.pi, np.pi, n)
    x_hat = np.hstack([rng.normal(600, 20, (n, 2)), rng.normal(10, 3, (n, 2))])
    c = reference.ControlParams()
    ctl = PotentialController(
        g0, r=c.r, r_a=c.r_a, r_c=c.r_c, R=c.R, eps=c.eps, alpha1=c.alpha1, alpha2=c.alpha2,
        c1=c.c1, c2=c.c2, b=c.b, accel_limits=c.accel_limits, turn_rate_limits=c.turn_rate_limits,
    )  # fmt: skip
    stale = np.concatenate([q - p * 0.3, p], axis=1)  # what was sent 3 ticks ago (positions 0.3 s behind)
    net = _net(n, seed=5, stale="hold", packet_loss=0.5)
    for k in range(4):  # some packets of tick 0 are still held at tick 3, brought forward by 0.3 s
        state = stale if k == 0 else np.concatenate([q, p], axis=1)
        box = net.exchange(k, g, np.concatenate([state, np.zeros((n, 4))], axis=1)).inboxes["state"]
    assert (box.age > 0).any() and box.i.size < 2 * g.n_links + 1
    cmd = ctl(q, p, speed, theta, x_hat, g, box)
    initial = [set(x) for x in reference.neighbours(q0, 350.0)]
    for i in range(n):
        mine = box.i == i
        qm, pm = q.copy(), p.copy()
        qm[box.j[mine]], pm[box.j[mine]] = box.x[mine, :2], box.x[mine, 2:]
        a, w, _ = reference.control_agent(
            i, qm, pm, speed, theta, x_hat[i], sorted(box.j[mine].tolist()), initial[i], c
        )
        assert cmd.a[i] == pytest.approx(a, abs=1e-9) and cmd.w[i] == pytest.approx(w, abs=1e-9)


# -- whole runs -------------------------------------------------------------------------------------
def _runs(overrides, duration=20.0, plant="kinematic", scenario=None):
    s = mjtrack.load_scenario(scenario or EXAMPLES[1]).with_overrides({"run.duration_s": duration, **overrides})
    return mjtrack.run(s, plant=plant, covariances=True)


def test_everything_off_is_bit_identical(tmp_path):
    """A scenario that spells out the defaults of [comms], [faults] and the new
    [sensing] keys runs exactly as one without them: summary and MCAP payloads."""
    from mcap.reader import make_reader

    from mjtrack.cli import main

    text = EXAMPLES[1].read_text()
    spelled = tmp_path / "spelled.toml"
    spelled.write_text(
        text.replace("[sensing]", "[sensing]\ndetection_probability = 1.0")
        + '\n[comms]\npacket_loss = 0.0\nloss_model = "gilbert_elliott"\nstale_state = "drop"\nlatency_ticks = 0\n'
        + "\n[faults]\nlink_failures = []\nuav_failures = []\n"
    )
    payloads, summaries = [], []
    for k, path in enumerate((EXAMPLES[1], spelled)):
        out = tmp_path / f"r{k}"
        assert (
            main(["run", str(path), "--plant", "kinematic", "--duration", "10", "--out", str(out), "--no-rerun"]) == 0
        )
        with open(out / "run.mcap", "rb") as f:
            msgs = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]
        payloads.append([m for m in msgs if m[0] != "/scene"])
        import json

        s = json.loads((out / "summary.json").read_text())
        # (the digest tells the two scenarios apart: the spelled one sets a loss model and a stale-state rule
        # that do nothing without loss, but are settings all the same)
        other = ("wall_time_s", "real_time_factor", "kernel_compile_s", "scenario_file", "scenario_sha256")
        summaries.append({k2: v for k2, v in s.items() if k2 not in other})
    assert payloads[0] == payloads[1] and len(payloads[0]) > 100
    assert summaries[0] == summaries[1]
    assert summaries[0]["message_delivery_ratio"] == 1.0 and summaries[0]["uavs_failed"] == 0


@pytest.mark.parametrize("stale", ["drop", "hold"])
def test_losing_every_estimate_message_is_no_consensus(stale):
    lossy = _runs({"comms.packet_loss": 1.0, "comms.channels": ["estimate"], "comms.stale_estimate": stale})
    alone = _runs({"estimation.consensus_gain": 0.0})
    np.testing.assert_array_equal(lossy.x_hat, alone.x_hat)
    np.testing.assert_array_equal(lossy.q, alone.q)
    assert lossy.summary["message_delivery_ratio"] == 0.0
    assert lossy.summary["mean_message_age_ticks"] is None  # (NaN: as summary.json says it)


def test_no_detection_is_prediction_alone():
    run = _runs({"sensing.detection_probability": 0.0, "estimation.consensus_gain": 0.0}, duration=5.0)
    A, B = cv_matrices(T)
    BQBt = B @ (100.0 * np.eye(2)) @ B.T
    M = run.M
    for k in range(1, M.shape[0]):
        np.testing.assert_allclose(M[k], A @ M[k - 1] @ A.T + BQBt, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(run.M[0], np.broadcast_to(np.diag([500.0, 500, 50, 50]), (4, 4, 4)))
    assert np.isnan(run.z).all() and not run.detected.any() and np.isfinite(run.x_hat).all()
    assert run.summary["detection_ratio"] == 0.0
    # with consensus on and half the detections, nothing turns NaN either, and the ratio is about 1/2
    half = _runs({"sensing.detection_probability": 0.5})
    assert np.isfinite(half.x_hat).all() and abs(half.summary["detection_ratio"] - 0.5) < 0.05
    np.testing.assert_array_equal(np.isnan(half.z[..., 0]), ~half.detected)


def test_a_failed_uav_leaves_the_graph_and_the_claims():
    run = _runs({"faults.uav_failures": [{"uav": 2, "t_s": 5.0}]}, duration=30.0)
    k0 = 50
    assert run.alive[:k0].all() and not run.alive[k0:, 2].any() and run.alive[k0:, [0, 1, 3]].all()
    for k in (k0, k0 + 100, len(run.t) - 1):  # its links are gone
        i, j = run.ticks[k].link_i, run.ticks[k].link_j
        assert 2 not in i and 2 not in j
    np.testing.assert_allclose(run.speed[k0 + 1 :, 2], run.speed[k0, 2])  # it holds speed and heading
    np.testing.assert_allclose(run.heading[k0 + 1 :, 2], run.heading[k0, 2])
    assert not run.a_cmd[k0:, 2].any() and not run.w_cmd[k0:, 2].any()
    live = run.alive
    np.testing.assert_allclose(run.mean_error, np.where(live, run.error, 0).sum(1) / live.sum(1))
    assert run.summary["uavs_failed"] == 1 and np.isfinite(run.x_hat).all()
    # the claims are about the live UAVs: links to the failed one, and pairs with it, do not count
    h = run.header
    d = np.linalg.norm(run.q[:, h.initial_j] - run.q[:, h.initial_i], axis=2)  # (K, L0)
    both = run.alive[:, h.initial_i] & run.alive[:, h.initial_j]
    assert run.summary["max_initial_link_distance_m"] == pytest.approx(np.where(both, d, 0).max())
    assert (~both[k0:]).any() and (both[:k0]).all()
    live_ids = [0, 1, 3]
    pairs = [(a, b) for a in live_ids for b in live_ids if a < b]
    closest = min(np.linalg.norm(run.q[k0:, a] - run.q[k0:, b], axis=1).min() for a, b in pairs)
    assert run.min_pair_distance[k0:].min() == pytest.approx(closest)
    # ... and how close they came to the failed one, which flies on: measured apart, pair by pair here
    near = np.min([np.linalg.norm(run.q[:, a] - run.q[:, 2], axis=1) for a in live_ids], axis=0)  # (K,)
    assert np.isnan(run.min_failed_distance[:k0]).all()
    np.testing.assert_allclose(run.min_failed_distance[k0:], near[k0:], rtol=1e-12)
    m, k = run.summary, k0 + int(np.argmin(near[k0:]))
    assert m["min_distance_to_failed_m"] == pytest.approx(near[k]) and m["min_distance_to_failed_time_s"] == run.t[k]
    below = near[k0:] <= h.r
    assert m["ticks_closer_than_r_to_failed"] == int(below.sum())
    assert m["first_closer_than_r_to_failed_time_s"] == (run.t[k0 + int(np.argmax(below))] if below.any() else None)
    # lambda_2 of the live team (with the silent UAV counted it would be 0: an isolated vertex)
    tk = run.ticks[-1]
    Lap = np.zeros((3, 3))
    idx = {u: c for c, u in enumerate(live_ids)}
    for a, b in zip(tk.link_i, tk.link_j):
        Lap[idx[a], idx[b]] = Lap[idx[b], idx[a]] = -1.0
    Lap[np.diag_indices(3)] = -Lap.sum(axis=1)
    assert run.lambda2[-1] == pytest.approx(np.linalg.eigvalsh(Lap)[1]) and run.lambda2[-1] > 0


@pytest.mark.parametrize("plant", ["kinematic", "mujoco"])
def test_a_failed_uav_flies_none_of_its_delayed_commands(plant):
    """With control.command_delay_ticks, the commands still on their way to a
    UAV when it fails are not flown: it holds speed and heading from its
    failure on, as without the delay (it went on manoeuvring for the 15
    ticks of its queue, w_real up to 0.19 rad/s, while a_cmd said 0)."""
    run = _runs({"faults.uav_failures": [{"uav": 0, "t_s": 3.0}], "control.command_delay_ticks": 15}, 6.0, plant)
    k0 = 30
    assert not run.alive[k0:, 0].any() and run.alive[:k0, 0].all()
    # (a_real, w_real at tick k: what the UAV flew over the step that ended there; on MuJoCo the servos
    # settle within a tick or two, as they do for a failure without the delay)
    settled = k0 + (1 if plant == "kinematic" else 3)
    tol = 0.0 if plant == "kinematic" else 2e-3
    assert np.abs(run.a_real[settled:, 0]).max() <= tol and np.abs(run.w_real[settled:, 0]).max() <= tol
    assert run.a_real[k0:, 1:].any()  # (the others still fly their delayed commands)


def test_faults_are_deterministic_and_leave_the_other_streams_alone():
    over = {
        "comms.packet_loss": 0.4,
        "comms.loss_model": "gilbert_elliott",
        "comms.latency_ticks": 2,
        "comms.fade_start_m": 250.0,
        "sensing.detection_probability": 0.8,
    }
    a, b = _runs(over), _runs(over)
    for name in ("q", "x_hat", "z", "link_delivered", "link_age", "detected"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    clean = _runs({})
    np.testing.assert_array_equal(a.target, clean.target)  # the target's stream is not shifted
    seen = a.detected
    noise = lambda r: (r.z - r.target[:, None, :2]) / np.sqrt(r.rho)[..., None]
    np.testing.assert_allclose(noise(a)[seen], noise(clean)[seen], rtol=1e-9)  # nor the sensors'


def test_closest_to_failed_against_brute_force_on_both_sides_of_its_tree():
    """closest_to_failed: numpy pairs up to CLOSEST_TO_FAILED_DENSE_MAX_PAIRS, a k-d tree beyond, against the
    distance of every live-failed pair; NaN on a tick with nobody failed or nobody alive."""
    from mjtrack.core import metrics

    rng = np.random.default_rng(5)
    for n, p_fail in ((6, 0.3), (40, 0.5), (700, 0.2)):  # 700 x 0.2: ~78 000 pairs, past the switch
        q = rng.uniform(-2000.0, 2000.0, (5, n, 2))
        alive = rng.random((5, n)) > p_fail
        alive[0], alive[1] = True, False  # nobody failed; nobody alive
        alive[2, :] = True
        alive[2, 3] = False  # one failed
        got = metrics.closest_to_failed(q, alive)
        assert np.isnan(got[:2]).all()
        for k in range(2, 5):
            live, dead = q[k, alive[k]], q[k, ~alive[k]]
            ref = np.sqrt(((live[:, None, :] - dead[None, :, :]) ** 2).sum(-1)).min()
            assert got[k] == pytest.approx(ref, rel=1e-12), (n, k)
    assert (alive[3:].sum(axis=1) * (~alive[3:]).sum(axis=1) > metrics.CLOSEST_TO_FAILED_DENSE_MAX_PAIRS).all()


def test_the_faults_are_logged_and_read_back(tmp_path):
    from mjtrack.cli import main

    out = tmp_path / "run"
    args = ["run", str(EXAMPLES[1]), "--plant", "kinematic", "--duration", "20", "--out", str(out), "--no-rerun"]
    sets = ["comms.packet_loss=0.5", "comms.latency_ticks=1", "faults.uav_failures=[{uav = 1, t_s = 8.0}]"]
    assert main([*args, *(x for s in sets for x in ("--set", s))]) == 0
    log = mjtrack.load_run(out / "run.mcap")
    mem = _runs({"comms.packet_loss": 0.5, "comms.latency_ticks": 1, "faults.uav_failures": [{"uav": 1, "t_s": 8.0}]})
    names = ("alive", "detected", "link_delivered", "link_age", "delivery_ratio", "message_age", "uavs_alive")
    for name in (*names, "min_failed_distance"):
        np.testing.assert_array_equal(getattr(log, name), getattr(mem, name), err_msg=name)
    for name in log.fields:  # (the same types too: link_delivered was uint32 in memory, int64 from the log)
        assert getattr(log, name).dtype == getattr(mem, name).dtype, name
    m = mjtrack.run_metrics(log)
    keys = ("message_delivery_ratio", "mean_message_age_ticks", "uavs_failed", "detection_ratio")
    for key in (*keys, "min_distance_to_failed_m", "ticks_closer_than_r_to_failed"):
        assert m[key] == pytest.approx(mem.summary[key]), key
    assert 0.4 < m["message_delivery_ratio"] < 0.6 and m["uavs_failed"] == 1
    # the packets counted from the log's links (each link's 0, 1 or 2 directions delivered), not a mean of the
    # ticks' ratios: the ticks after UAV 1 failed have fewer links and count for fewer packets
    sent = 2 * np.size(log.link_delivered)
    assert m["message_delivery_ratio"] == pytest.approx(np.sum(log.link_delivered) / sent, rel=1e-12)
    assert mem.summary["message_delivery_ratio"] == pytest.approx(np.sum(log.link_delivered) / sent, rel=1e-12)


def test_bad_comms_and_faults_are_one_line(tmp_path):
    from mjtrack.sim.scenario import ScenarioError

    s = mjtrack.load_scenario(EXAMPLES[1])
    for over, key, words in [
        ({"comms.packet_loss": 1.5}, "comms.packet_loss", "less than or equal"),
        ({"comms.loss_model": "gilbert_elliott", "comms.mean_burst_ticks": 2.0, "comms.packet_loss": 0.9},
         "comms.packet_loss", "at most"),
        ({"comms.fade_start_m": 400.0}, "comms.fade_start_m", "below"),
        ({"comms.channels": ["estimate", "estimate"]}, "comms.channels", "twice"),
        ({"faults.uav_failures": [{"uav": 9, "t_s": 1.0}]}, "faults.uav_failures.0.uav", "0..3"),
        ({"faults.link_failures": [{"a": 1, "b": 1, "t_s": 1.0, "duration_s": 2.0}]}, "faults.link_failures.0", "two"),
        ({"comms.latency_ticks": 2, "estimation.method": "icf"}, "comms.latency_ticks", "ICF"),
        ({"sensing.detection_probability": -0.1}, "sensing.detection_probability", "greater"),
        ({"comms.latency_ticks": 12}, "comms.max_age_ticks", "at least comms.latency_ticks = 12"),  # (held states)
    ]:  # fmt: skip
        with pytest.raises(ScenarioError) as e:
            s.with_overrides(over)
        assert key in str(e.value) and words in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_a_team_that_fails_after_10_s_is_still_judged_on_the_ticks_before():
    """Ticks with no live UAV have no error or centre (NaN): the claims about the
    time after 10 s are judged over the ticks that have them, not left unjudged."""
    s = mjtrack.load_scenario(EXAMPLES[0])
    run = mjtrack.run(s.with_overrides({"faults.uav_failures": [{"uav": u, "t_s": 20.0} for u in range(4)]}),
                      plant="kinematic", duration_s=30.0)  # fmt: skip
    m = mjtrack.run_metrics(run)
    assert np.isnan(run.mean_error[-1]) and np.isfinite(m["max_mean_error_after_10s_m"])
    assert m["claims"]["bounded_error"]["holds"] is not None
    assert m["claims"]["group_follows_target"]["holds"] is not None


def test_faults_that_the_run_ends_before_are_warned_of():
    import warnings

    from mjtrack.sim import Simulation

    s = mjtrack.load_scenario(EXAMPLES[1])  # 0.1 s ticks
    late = s.with_overrides({"comms.latency_ticks": 50, "comms.max_age_ticks": 50,
                             "faults.uav_failures": [{"uav": 1, "t_s": 5.0}],
                             "faults.link_failures": [{"a": 0, "b": 1, "t_s": 4.95, "duration_s": 1.0}]})  # fmt: skip
    with pytest.warns(UserWarning) as got:
        Simulation(late, "kinematic", duration_s=5.0)
    said = [str(w.message) for w in got]
    assert len(said) == 3 and all(m.startswith(str(s.source)) for m in said)
    assert "comms.latency_ticks: 50 ticks is not less than the run's 50" in said[0]
    assert "faults.uav_failures.0.t_s: 5 s is at or after the run's end (5 s)" in said[1]
    assert "faults.link_failures.0.t_s" in said[2]  # (4.95 s: its tick, 50, is past the last)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Simulation(late, "kinematic", duration_s=5.1)  # each happens in the last tick: no warning
    with pytest.warns(UserWarning, match="control.command_delay_ticks: 50 ticks is not less than the run's 50"):
        Simulation(s.with_overrides({"control.command_delay_ticks": 50}), "kinematic", duration_s=5.0)
    brief = s.with_overrides({"faults.link_failures": [{"a": 0, "b": 1, "t_s": 0.05, "duration_s": 0.01}]})
    with pytest.warns(UserWarning, match=r"faults.link_failures.0.duration_s: 0.01 s from 0.05 s covers no tick"):
        Simulation(brief, "kinematic", duration_s=2.0)  # (down over the ticks in [0.05, 0.06): none)


def test_the_lossy_swarm_shows_its_faults():
    run = mjtrack.run(ROOT / "scenarios" / "lossy_swarm16.toml", plant="kinematic", duration_s=40.0)
    s = run.summary
    assert s["uavs_failed"] == 1 and 0.3 < s["message_delivery_ratio"] < 0.95
    assert s["mean_message_age_ticks"] >= 1 and np.isfinite(run.x_hat).all()


def test_rerun_shows_the_lost_links_and_the_failed_uav(tmp_path):
    from test_record import _rrd_rows

    from mjtrack.cli import main

    out = tmp_path / "run"
    path = ROOT / "scenarios" / "lossy_swarm16.toml"
    assert main(["run", str(path), "--plant", "kinematic", "--duration", "35", "--out", str(out), "--no-mcap"]) == 0
    mem = mjtrack.run(path, plant="kinematic", duration_s=35.0)
    lost = _rrd_rows(out / "run.rrd", "/world/links/lost", "LineStrips2D:strips")
    failed = _rrd_rows(out / "run.rrd", "/world/uavs/failed", "Points2D:positions")
    t_ns = np.round(mem.t * 1e9).astype(np.int64)
    for k in (20, 200, 320):
        tk = mem.ticks[k]
        assert len(lost.get(int(t_ns[k]), [])) == int((tk.link_delivered < 2).sum())
        want = mem.q[k][~mem.alive[k]]
        np.testing.assert_allclose(np.array(failed.get(int(t_ns[k]), [])).reshape(-1, 2), want, rtol=1e-6)
    assert (~mem.alive[320]).sum() == 1  # UAV 9, from 30 s


def test_held_messages_survive_any_allowed_latency():
    """With latency d and max_age_ticks = d (the least allowed), held states are
    still used: every neighbour's state reaches the controller, d ticks old."""
    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"comms.latency_ticks": 12, "comms.max_age_ticks": 12, "comms.channels": ["state"]}
    )
    sim = mjtrack.Simulation(s, "kinematic", duration_s=3.0)
    p = sim.build()
    for k, rec in enumerate(sim.steps(p)):
        if k == 25:
            break
    assert rec.faults is not None and rec.faults.exchange is not None
    box = rec.faults.exchange.inboxes["state"]
    assert box is not None and box.i.size == rec.graph.i.size  # every directed link's state is used
    assert np.all(box.age == 12)


@pytest.mark.parametrize("n", [4, 36])  # both sides of DENSE_MAX_N = 32 (the compiled per-link passes beyond)
def test_every_team_metric_is_over_the_live_uavs(n, tmp_path):
    """After a UAV fails, the summary's metrics leave it out, computed directly
    from the records here: initial links, shadow estimators, the guarantee's b'
    and energy terms, the saturation fraction; analyze recomputes the same."""
    from mjtrack.core.guarantees import feedback_error

    over = {
        "faults.uav_failures": [{"uav": 2, "t_s": 3.0}],
        "estimation.shadow": ["local"],
    }
    if n > 4:
        over |= {"uavs.positions_m": None, "uavs.grid": {"count": n, "spacing_m": 150.0, "centre_m": [300.0, 300.0]}}
    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides({"run.duration_s": 15.0, **over})
    out = tmp_path
    sim = mjtrack.Simulation(s, "kinematic")
    from mjtrack.record import Recorders

    summary = sim.run([Recorders(out, ("mcap",))])
    run = mjtrack.load_run(out / "run.mcap")
    live, h = run.alive, run.header
    k0 = 30
    assert not live[k0:, 2].any() and live[:k0].all()
    d = np.linalg.norm(run.q[:, h.initial_j] - run.q[:, h.initial_i], axis=2)
    both = live[:, h.initial_i] & live[:, h.initial_j]
    assert summary["max_initial_link_distance_m"] == pytest.approx(np.where(both, d, 0).max())
    late = run.t >= 10.0
    err = run.ticks.estimator("local").error  # (K, N)
    want = (np.where(live, err, 0).sum(1) / live.sum(1))[late].mean()
    assert summary["shadow_local_mean_error_after_10s_m"] == pytest.approx(want)
    fe = feedback_error(run.x_hat, run.target, s.control.c1, s.control.c2)
    assert summary["guarantee_b_prime_after_10s"] == pytest.approx(np.where(live, fe, 0).max(1)[late].max())
    assert not run.saturated[~live].any()  # a failed UAV has no command to clip
    assert summary["saturated_fraction"] == pytest.approx(run.saturated[live].mean())
    m = mjtrack.run_metrics(run)
    for key in ("max_initial_link_distance_m", "shadow_local_mean_error_after_10s_m", "guarantee_b_prime_after_10s",
                "guarantee_energy_max", "saturated_fraction"):  # fmt: skip
        assert m[key] == pytest.approx(summary[key], rel=1e-9), key


def test_the_order_of_the_channels_changes_nothing():
    """``comms.channels`` is a set: the same run, the same records and summary, in either order."""
    over = {"comms.packet_loss": 0.5, "comms.stale_estimate": "drop", "comms.stale_state": "hold"}
    a = _runs({**over, "comms.channels": ["estimate", "state"]})
    b = _runs({**over, "comms.channels": ["state", "estimate"]})
    for name in ("q", "x_hat", "link_age", "message_age"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.summary["mean_message_age_ticks"] == b.summary["mean_message_age_ticks"]


def test_a_team_whose_every_uav_fails_runs_and_says_n_a(tmp_path, capsys):
    """Every UAV failed at t = 0: no numpy warning (the energy's max over no live
    tick) and the closest pair is "n/a", not "inf m (> r: yes)"."""
    import warnings

    from mjtrack.cli import main

    f = tmp_path / "allfail.toml"
    f.write_text(
        "[run]\nname = 'allfail'\nduration_s = 2.0\n[uavs]\npositions_m = [[0.0, 0.0], [200.0, 0.0]]\n"
        "[faults]\nuav_failures = [{uav = 0, t_s = 0.0}, {uav = 1, t_s = 0.0}]\n"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        rc = main(["run", str(f), "--plant", "kinematic", "--no-progress"])
    out = capsys.readouterr().out
    assert rc == 0 and "min pair distance                      n/a   (never two live UAVs)" in out, out


def test_ticks_with_no_live_uav_count_for_nothing():
    """With every UAV failed from 12 s of 14, the NEES band fraction is over the
    ticks that have a NEES (it counted the rest as outside: 0.225 against
    0.45), and failed from 1 s of 12 it is NaN, as nees_mean is; b' is NaN on
    a tick with no UAV alive, as the energy is (it was 0), so b' after 10 s is NaN."""
    from mjtrack.core.metrics import nees_bands

    fail = lambda t: [{"uav": u, "t_s": t} for u in range(4)]
    run = _runs({"faults.uav_failures": fail(12.0)}, 14.0, scenario=EXAMPLES[0])
    late = run.t >= 10.0
    a = run.ticks.mean_nees[late]
    has = np.isfinite(a)
    assert has.any() and not has.all()
    lo, hi = nees_bands(np.maximum(run.alive.sum(1), 1)[late])
    expect = ((a >= lo) & (a <= hi))[has].mean()
    assert run.summary["nees_inside_band_fraction"] == pytest.approx(expect)
    assert np.isnan(run.ticks.feedback_error_max[~run.alive.any(1)]).all()
    gone = _runs({"faults.uav_failures": fail(1.0)}, 12.0, scenario=EXAMPLES[0])
    assert gone.summary["nees_mean"] is None and gone.summary["nees_inside_band_fraction"] is None
    assert gone.summary["guarantee_b_prime_after_10s"] is None


def test_the_n_a_after_10_s_says_why(tmp_path, capsys):
    """A 12 s run whose every UAV failed at 1 s: 'no UAV alive after 10 s'
    from run and analyze (they said 'no tick after 10 s' and 'shorter than
    10 s'); a 5 s run: 'no tick after 10 s'."""
    from mjtrack.cli import main

    f = tmp_path / "allfail.toml"
    f.write_text(
        "[run]\nname = 'allfail'\nduration_s = 12.0\n[uavs]\npositions_m = [[0.0, 0.0], [200.0, 0.0]]\n"
        "[faults]\nuav_failures = [{uav = 0, t_s = 1.0}, {uav = 1, t_s = 1.0}]\n"
    )
    assert main(["run", str(f), "--plant", "kinematic", "--no-progress", "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "mean estimation error after 10 s       n/a   (no UAV alive after 10 s)\n" in out, out
    # (the claims judged after 10 s say the same: they said "no tick after 10 s")
    assert "max mean error after 10 s              n/a   (no UAV alive after 10 s)\n" in out, out
    assert "centre-target after 10 s (mean)        n/a   (no UAV alive after 10 s)\n" in out, out
    assert main(["analyze", str(tmp_path / "o" / "run.mcap"), "--out", str(tmp_path / "a"), "--no-progress"]) == 0
    assert "mean error after 10 s n/a (no UAV alive after 10 s)" in capsys.readouterr().out
    assert main(["run", str(EXAMPLES[0]), "--duration", "5", "--plant", "kinematic", "--no-progress"]) == 0
    assert "n/a   (no tick after 10 s; final " in capsys.readouterr().out
    # 10.2 s of 0.3 s ticks: 34 ticks, the last at 9.9 s (longer than 10 s, but no tick after it)
    args = ["run", str(EXAMPLES[0]), "--duration", "10.2", "--set", "timing.sensor_period_s=0.3"]
    assert main([*args, "--plant", "kinematic", "--no-progress"]) == 0
    assert "n/a   (no tick after 10 s; final " in capsys.readouterr().out


def test_a_team_failed_from_the_start_says_n_a_not_nan():
    """Every UAV failed at t = 0: no energy to bound, and the verdict says so in words (it read 'H = nan')."""
    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"run.duration_s": 2.0, "faults.uav_failures": [{"uav": i, "t_s": 0.0} for i in range(4)]}
    )
    out = mjtrack.Simulation(s, "kinematic").run()
    assert "nan" not in out["guarantee_verdict"] and "n/a (no UAV alive)" in out["guarantee_verdict"]


def test_the_reported_age_is_of_the_messages_the_run_uses():
    """A centralized filter shares no estimates: the age the run reports is the held
    states' (it was the unused estimate channel's, 0), the same as with the state
    channel alone faulted; the draws, and so the deliveries, are the same."""
    from mjtrack.sim import Simulation

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"run.seed": 5, "estimation.method": "centralized", "comms.packet_loss": 0.5, "comms.stale_state": "hold",
         "comms.max_age_ticks": 6}
    )  # fmt: skip
    both = Simulation(s, "kinematic", duration_s=20.0).run()
    state = Simulation(s.with_overrides({"comms.channels": ["state"]}), "kinematic", duration_s=20.0).run()
    assert both["mean_message_age_ticks"] > 0.5
    assert both["mean_message_age_ticks"] == state["mean_message_age_ticks"]
    assert both["message_delivery_ratio"] == state["message_delivery_ratio"]


def test_held_estimates_with_only_the_icf_sharing_them_are_warned_of():
    """The ICF uses only this tick's messages: comms.stale_estimate = "hold" does nothing where
    it is the only estimator sharing estimates (said once, naming the key), and is quiet beside a KCF."""
    import warnings

    from mjtrack.sim import Simulation
    from mjtrack.sim.scenario import SettingWarning

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"estimation.method": "icf", "comms.packet_loss": 0.4, "comms.stale_estimate": "hold"}
    )
    with pytest.warns(SettingWarning, match="comms.stale_estimate: has no effect with the ICF"):
        Simulation(s, "kinematic", duration_s=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SettingWarning)
        Simulation(s.with_overrides({"estimation.shadow": ["kcf"]}), "kinematic", duration_s=1.0)
