"""The closed loop: determinism, the paper's claims on both plants, the CLI outputs."""

import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT

import mjtrack
from mjtrack.cli import main
from mjtrack.core.motion import TargetAccelSampler
from mjtrack.sim.scenario import load_scenario

#: Bound on the mean position-estimation error averaged over t >= 10 s. A
#: single measurement at the stand-off range has sigma_0 = 10 m per axis
#: (about 12.5 m of error norm); the team's filtered error must beat one raw
#: measurement, so 10 m. Runs give about 3-4 m.
ERROR_BOUND_M = 10.0


def test_same_seed_identical_different_seed_differs(example1):
    s = example1.with_overrides({"run.duration_s": 20.0})
    a = mjtrack.run(s, plant="mujoco")
    b = mjtrack.run(s, plant="mujoco")
    c = mjtrack.run(s, plant="mujoco", seed=2)
    for f in ("q", "x_hat", "z", "target", "a_cmd", "w_cmd", "a_real", "w_real"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert not np.allclose(a.z, c.z) and not np.allclose(a.target, c.target)
    strip = lambda d: {k: v for k, v in d.items() if k not in ("wall_time_s", "real_time_factor", "kernel_compile_s")}
    assert strip(a.summary) == strip(b.summary)


def test_rng_streams_are_independent(example1):
    """Changing the sensing noise does not move the target (separate streams)."""
    s = example1.with_overrides({"run.duration_s": 5.0})
    a = mjtrack.run(s, plant="kinematic")
    b = mjtrack.run(s.with_overrides({"sensing.sigma0_m": 30.0}), plant="kinematic")
    np.testing.assert_array_equal(a.target[:20], b.target[:20])


#: The README's results table (seed 1, 60 s): mean error t >= 10 s, min pair distance,
#: max initial-link distance (m), min lambda_2, at the precision the README prints.
GOLDEN = {
    ("example1", "kinematic"): (3.05, 116.2, 282.8, 4.00),
    ("example1", "mujoco"): (3.05, 116.1, 282.8, 4.00),
    ("example2", "kinematic"): (3.18, 113.0, 275.9, 0.586),
    ("example2", "mujoco"): (3.18, 112.3, 275.9, 0.586),
}


@pytest.mark.parametrize("path", EXAMPLES, ids=["example1", "example2"])
@pytest.mark.parametrize("plant", ["kinematic", "mujoco"])
def test_paper_claims_hold(path, plant):
    s = load_scenario(path)
    res = mjtrack.run(s, plant=plant)
    m = res.summary
    err, pair, link, lam = GOLDEN[(f"example{path.stem[-1]}", plant)]
    assert round(m["mean_error_after_10s_m"], 2) == err
    assert round(m["min_pair_distance_m"], 1) == pair
    assert round(m["max_initial_link_distance_m"], 1) == link
    assert round(m["min_lambda2"], 3 if lam < 1 else 2) == lam
    assert m["sim_time_s"] == 60.0 and m["plant"] == plant
    assert m["initial_links_kept"] and m["max_initial_link_distance_m"] < s.network.comm_range_m
    assert m["min_pair_distance_m"] > s.network.safety_distance_m
    assert m["mean_error_after_10s_m"] < ERROR_BOUND_M
    assert m["min_lambda2"] > 0  # stays connected
    # The error settles: its late mean is far below its start (P0 gives tens of m).
    err = res.mean_error
    assert err[res.t >= 10].mean() < 0.5 * err[:10].mean()
    # The group keeps pace with the target (Proposition 4): bounded deviation.
    assert m["max_centre_target_distance_m"] < 600


def test_bounded_target_noise_is_bounded():
    for kind in ("truncated_gaussian", "uniform_disk"):
        smp = TargetAccelSampler(kind, 5.0, 7.0, np.random.default_rng(0))
        w = np.array([smp() for _ in range(4000)])
        assert np.linalg.norm(w, axis=1).max() <= 7.0
        assert np.abs(w.mean(axis=0)).max() < 0.3
    g = TargetAccelSampler("gaussian", 5.0, 7.0, np.random.default_rng(0))
    w = np.array([g() for _ in range(4000)])
    assert abs(w.std() - 5.0) < 0.2


def test_cli_run_writes_summary_with_required_keys(tmp_path, capsys):
    out = tmp_path / "e1"
    rc = main(
        [
            "run",
            str(EXAMPLES[0]),
            "--plant",
            "kinematic",
            "--out",
            str(out),
            "--duration",
            "15",
            "--seed",
            "4",
            "--set",
            "estimation.consensus_gain=0.3",
        ]
    )
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "n_uav",
        "seed",
        "plant",
        "sim_time_s",
        "wall_time_s",
        "real_time_factor",
        "mean_error_after_10s_m",
        "final_mean_error_m",
        "min_pair_distance_m",
        "max_initial_link_distance_m",
        "initial_links_kept",
        "min_lambda2",
        "mean_centre_target_distance_m",
        "version_mjtrack",
        "version_mujoco",
    ):
        assert key in summary, key
    assert summary["seed"] == 4 and summary["plant"] == "kinematic" and summary["sim_time_s"] == 15.0
    ran = load_scenario(out / "scenario.toml")
    # what ran, by its digest (the canonical TOML's: `mjtrack scenario FILE | sha256sum`), and what ran it
    assert summary["scenario_sha256"] == ran.sha256() == hashlib.sha256(ran.to_toml().encode()).hexdigest()
    assert summary["scenario_sha256"] != load_scenario(EXAMPLES[0]).sha256()  # (the --set and --seed changed it)
    assert {"version_numba", "version_llvmlite", "version_platform", "version_cpu"} <= set(summary)
    assert ran.estimation.consensus_gain == 0.3 and ran.run.seed == 4
    assert not list(out.glob("*.partial"))
    assert "min pair distance" in capsys.readouterr().out
    # The recorded scenario reproduces the run, with the plant its first line names.
    assert (out / "scenario.toml").read_text().splitlines()[0] == (
        "# ran on the kinematic plant: mjtrack run THIS_FILE --plant kinematic repeats it"
    )
    rc = main(["run", str(out / "scenario.toml"), "--plant", "kinematic", "--out", str(tmp_path / "again")])
    again = json.loads((tmp_path / "again" / "summary.json").read_text())
    assert again["mean_error_after_10s_m"] == summary["mean_error_after_10s_m"]
    # ... and writes the same scenario.toml (its first line not piled up), the same Rerun recording id
    assert (tmp_path / "again" / "scenario.toml").read_text() == (out / "scenario.toml").read_text()
    from rerun.chunk import RrdReader

    ids = [RrdReader(d / "run.rrd").recordings()[0].recording_id for d in (out, tmp_path / "again")]
    assert ids[0] == ids[1], ids


class _Counter:
    """A consumer that counts records; ``kill_at`` sends this process SIGINT mid-call."""

    def __init__(self, kill_at=None, times=1):
        self.n, self.kill_at, self.times, self.finished = 0, kill_at, times, False

    def start(self, header):
        pass

    def __call__(self, rec):
        if rec.k == self.kill_at:
            import os
            import signal

            for _ in range(self.times):
                os.kill(os.getpid(), signal.SIGINT)
        self.n += 1

    def finish(self, end):
        self.finished, self.end = True, end


def test_ctrl_c_stops_between_ticks(example1):
    """SIGINT inside a consumer: the tick still reaches every consumer, then the run stops.

    Holds whatever SIGINT handler the test suite starts with, except an ignored
    SIGINT (a background job, nohup), which the loop respects: the run then
    goes on, as the process asked."""
    import signal

    from mjtrack.sim.loop import Simulation

    before = signal.getsignal(signal.SIGINT)
    sim = Simulation(example1.with_overrides({"run.duration_s": 20.0}), plant="kinematic")
    if before is signal.SIG_IGN:
        first = _Counter(kill_at=10)
        sim.run([first])
        assert first.n == sim.n_ticks and first.end.completed
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        return
    first, second = _Counter(kill_at=10), _Counter()
    with pytest.raises(KeyboardInterrupt):
        sim.run([first, second])
    assert first.n == second.n == sim.ticks_done == 11
    assert first.finished and second.finished and not sim.end.completed and first.end.ticks == 11
    # a second SIGINT interrupts at once, inside the tick
    first, second = _Counter(kill_at=10, times=2), _Counter()
    with pytest.raises(KeyboardInterrupt):
        sim.run([first, second])
    assert first.n == 10 and second.n == 10 and sim.ticks_done == 10
    # the handler the run found is restored afterwards
    assert signal.getsignal(signal.SIGINT) is before


class _SignalAtFinish(_Counter):
    """A consumer that sends this process ``sig`` ``times`` times as the run's files are finished."""

    def __init__(self, times=1, sig=None):
        import signal

        super().__init__(times=times)
        self.sig = signal.SIGINT if sig is None else sig

    def finish(self, end):
        import os

        for _ in range(self.times):
            os.kill(os.getpid(), self.sig)
        super().finish(end)


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_a_signal_while_the_files_are_finished_waits_for_them(example1, tmp_path, signame):
    """One SIGINT after the last tick (the video's last frames rendering) is
    deferred like one in the loop: every consumer finishes, the video is whole,
    and the run then stops (RunInterrupted) with end.completed true. It was
    taken for a second signal: the video was aborted, left .partial. Two
    signals there still stop the video at once."""
    import signal

    import av

    from mjtrack.record import VideoOptions, VideoRecorder
    from mjtrack.sim.loop import RunInterrupted, Simulation

    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        pytest.skip("SIGINT is ignored in this process (a background job): nothing to defer")
    s = example1.with_overrides({"run.duration_s": 3.0})
    opts = VideoOptions(width=160, height=120, fps=5, camera="topdown")
    video = VideoRecorder(tmp_path / "a.mp4", opts)
    sim, last = Simulation(s, plant="kinematic"), _Counter()
    sig = getattr(signal, signame)
    with pytest.raises(RunInterrupted) as stopped:
        sim.run([_SignalAtFinish(sig=sig), video, last])
    assert stopped.value.signum == sig
    assert sim.end.completed and last.finished and sim.ticks_done == sim.n_ticks
    with av.open(str(tmp_path / "a.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == 15  # 3 s at 5 fps
    video = VideoRecorder(tmp_path / "b.mp4", opts)
    with pytest.raises(KeyboardInterrupt):
        Simulation(s, plant="kinematic").run([_SignalAtFinish(times=2, sig=sig), video])
    assert not (tmp_path / "b.mp4").exists() and (tmp_path / "b.mp4.partial").exists()


def test_team_series_equals_per_tick_reference(rng):
    """team_series over K ticks against a plain loop over ticks and pairs."""
    from mjtrack.core.metrics import team_series, team_tick
    from mjtrack.core.network import proximity_graph

    K, n, R = 7, 6, 300.0
    q = rng.uniform(0, 700, (K, n, 2))
    q[3] = np.stack([np.arange(n) * 1000.0, np.zeros(n)], axis=1)  # 1 km apart: no links at all
    target = rng.normal(300, 50, (K, 4))
    x_hat = rng.normal(300, 50, (K, n, 4))
    g0 = proximity_graph(q[0], R)
    graphs = [proximity_graph(q[k], R) for k in range(K)]
    lam = rng.uniform(0, 1, K)
    L = rng.normal(size=(K, n, 4, 4))
    M = L @ L.transpose(0, 1, 3, 2) + 5 * np.eye(4)
    s = team_series(q, target, x_hat, M, graphs, g0, lam)
    for k in range(K):
        err = [np.hypot(*(x_hat[k, i, :2] - target[k, :2])) for i in range(n)]
        pairs = [(np.hypot(*(q[k, i] - q[k, j])), i, j) for i in range(n) for j in range(i + 1, n)]
        d, i, j = min(pairs)
        link0 = max(np.hypot(*(q[k, a] - q[k, b])) for a, b in zip(g0.a, g0.b))
        centre = np.hypot(*(q[k].mean(axis=0) - target[k, :2]))
        np.testing.assert_allclose(s.error[k], err, rtol=1e-12)
        eta = [x_hat[k, i] - target[k] for i in range(n)]  # the paper's eta_i, full state
        np.testing.assert_allclose(s.state_error[k], [np.sqrt(e @ e) for e in eta], rtol=1e-12)
        np.testing.assert_allclose(s.nees[k], [e @ np.linalg.inv(M[k, i]) @ e for i, e in enumerate(eta)], rtol=1e-9)
        assert s.mean_state_error[k] == pytest.approx(np.mean(s.state_error[k])) and s.mean_nees[k] == pytest.approx(
            np.mean(s.nees[k])
        )
        assert s.mean_error[k] == pytest.approx(np.mean(err), rel=1e-12)
        assert s.min_pair_distance[k] == pytest.approx(d, rel=1e-12) and tuple(s.min_pair[k]) == (i, j)
        assert s.max_initial_link_distance[k] == pytest.approx(link0, rel=1e-12)
        assert s.centre_target_distance[k] == pytest.approx(centre, rel=1e-12)
        assert s.n_links[k] == graphs[k].n_links and s.lambda2[k] == lam[k]
        one = team_tick(q[k], target[k], x_hat[k], M[k], graphs[k], g0, lam[k])
        assert all(np.array_equal(a, b) for a, b in zip(one, s.at(k)))
    assert graphs[3].n_links == 0  # the tree found the closest pair
    assert s.pairs_within_r is None and s.initial_links_beyond_R is None  # (no r and R given: not counted)
    # how far the two safety claims fail: pairs within r and initial links beyond R, tick by tick, against
    # every pair; a small team (numpy) and a large one (the compiled pass), one UAV failed in the large one
    for n, r, side in ((6, 150.0, 700.0), (40, 60.0, 1600.0)):
        q = rng.uniform(0, side, (K, n, 2))
        g0, graphs = proximity_graph(q[0], R), [proximity_graph(q[k], R) for k in range(K)]
        alive = np.ones((K, n), bool)
        if n > 6:
            alive[4:, 7] = False
            graphs = [proximity_graph(q[k], R, alive[k]) for k in range(K)]
        x, P = rng.normal(300, 50, (K, n, 4)), np.broadcast_to(np.eye(4), (K, n, 4, 4))
        s = team_series(q, target, x, P, graphs, g0, lam, alive if n > 6 else None, bands=(r, R))
        for k in range(K):
            live = alive[k]
            pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if live[i] & live[j]]
            near = sum(np.hypot(*(q[k, i] - q[k, j])) <= r for i, j in pairs)
            far = sum(np.hypot(*(q[k, a] - q[k, b])) > R for a, b in zip(g0.a, g0.b) if live[a] & live[b])
            assert (s.pairs_within_r[k], s.initial_links_beyond_R[k]) == (near, far), (n, k)
        assert s.pairs_within_r.max() > 0 and s.initial_links_beyond_R.max() > 0  # (the case has both)


def test_a_steps_records_team_is_over_the_live_uavs(example1):
    """``rec.team`` from ``Simulation.steps()`` gives what the summary, the log and
    RunData give once a UAV has failed: the metrics over the live UAVs."""
    s = example1.with_overrides({"faults.uav_failures": [{"uav": 2, "t_s": 3.0}], "run.duration_s": 6.0})
    run = mjtrack.run(s, plant="kinematic")
    recs = list(mjtrack.Simulation(s, "kinematic").steps())
    fields = ("mean_error", "mean_state_error", "mean_nees", "max_initial_link_distance", "centre_target_distance")
    for name in fields:
        a = np.array([getattr(r.team, name) for r in recs])
        b = np.array([getattr(tk, name) for tk in run.ticks])
        np.testing.assert_allclose(a, b, rtol=1e-12, err_msg=name)
    all_uavs = np.mean([np.hypot(*(r.truth.q.mean(axis=0) - r.truth.target[:2])) for r in recs[40:]])
    assert not np.isclose(all_uavs, np.mean([r.team.centre_target_distance for r in recs[40:]]))  # (it differs)


def test_run_with_progress_shows_simulated_time_and_changes_nothing(monkeypatch, capsys):
    """``Simulation.run(progress=True)`` draws the command line's display (plain
    lines off a terminal) in simulated seconds, and the run's numbers are the same."""
    monkeypatch.setenv("MJTRACK_PROGRESS", "lines")
    monkeypatch.setenv("MJTRACK_PROGRESS_EVERY", "1e-9")  # (a line on every update)
    s = mjtrack.load_scenario(EXAMPLES[0])
    quiet = mjtrack.Simulation(s, "kinematic", duration_s=3.0).run()
    capsys.readouterr()
    shown = mjtrack.Simulation(s, "kinematic", duration_s=3.0).run(progress=True)
    err = capsys.readouterr().err.splitlines()
    assert err and err[-1].startswith("progress: paper_example1 [kinematic]  100%  3.0/3.0 s simulated")
    same = {**quiet, **{k: shown[k] for k in ("wall_time_s", "real_time_factor", "kernel_compile_s")}}
    assert json.dumps(shown, sort_keys=True) == json.dumps(same, sort_keys=True)  # (NaN for "after 10 s" keys)


@pytest.mark.parametrize(
    "kw, key",
    [
        ({"seed": 1.7}, "run.seed"),
        ({"seed": True}, "run.seed"),
        ({"seed": "3"}, "run.seed"),
        ({"seed": -1}, "run.seed"),
        ({"seed": 2**64}, "run.seed"),
        ({"duration_s": float("nan")}, "run.duration_s"),
        ({"duration_s": 1e12}, "run.duration_s"),
        ({"duration_s": 0.05}, "run.duration_s"),
    ],
)
def test_the_api_s_seed_and_duration_are_checked_as_the_scenario_s_keys(kw, key):
    """``seed=`` and ``duration_s=`` of Simulation / mjtrack.run get the
    scenario's own checks (they ran as seed 1 for 1.7 or True, or started a
    1e12 s run), in one line naming the key."""
    from mjtrack.sim.scenario import ScenarioError

    with pytest.raises(ScenarioError) as e:
        mjtrack.run(EXAMPLES[0], plant="kinematic", **kw)
    assert key in str(e.value) and "\n" not in str(e.value)


def test_numpy_integers_are_seeds():
    """A seed from numpy (a loop over np.arange) is an integer seed, as before."""
    a = mjtrack.run(EXAMPLES[0], plant="kinematic", seed=np.int64(3), duration_s=np.float64(1.0)).summary
    b = mjtrack.run(EXAMPLES[0], plant="kinematic", seed=3, duration_s=1.0).summary
    assert a["seed"] == 3 and type(a["seed"]) is int
    assert a["final_mean_error_m"] == b["final_mean_error_m"] and a["min_pair_distance_m"] == b["min_pair_distance_m"]


def test_the_summary_in_memory_is_summary_json_and_run_metrics(tmp_path):
    """A run shorter than 10 s has no error after 10 s: mjtrack.run's summary, summary.json and
    run_metrics of the log say it alike (None), and agree on every other key (the times aside)."""
    from mjtrack.cli import main

    assert main(["run", str(EXAMPLES[0]), "--plant", "kinematic", "--duration", "6", "--out", str(tmp_path)]) == 0
    res = mjtrack.run(EXAMPLES[0], plant="kinematic", duration_s=6.0)
    written = json.loads((tmp_path / "summary.json").read_text())
    again = mjtrack.run_metrics(tmp_path / "run.mcap")  # (a path: read whole, as load_run reads it)
    assert res.summary["mean_error_after_10s_m"] is None and res.summary["nees_mean"] is None
    timing = {"wall_time_s", "real_time_factor", "kernel_compile_s"}
    for k, v in res.summary.items():
        if k not in timing:
            assert written[k] == v, k
            assert again[k] == pytest.approx(v, rel=1e-12) if isinstance(v, float) else again[k] == v, k


def test_bad_arguments_to_run_and_run_metrics_say_what_they_need(tmp_path):
    from mjtrack.record import Recorders

    with pytest.raises(TypeError, match=r"run\(consumers=...\) takes a list or tuple of consumers, got Recorders"):
        mjtrack.run(EXAMPLES[0], plant="kinematic", duration_s=1.0, consumers=Recorders(tmp_path))
    with pytest.raises(TypeError, match="run_metrics needs a RunData .* or a log's path, got 3"):
        mjtrack.run_metrics(3)
    for load in (mjtrack.load_scenario, mjtrack.load_run):  # (pathlib's own said "expected str, bytes or ...")
        with pytest.raises(TypeError, match=rf"{load.__name__}: a file's path \(a str or os.PathLike\), got int"):
            load(3)
    # a bad seed or duration is the argument's, not the scenario file's (it read "grid16.toml: run.seed: ...")
    from mjtrack.sim.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=r"paper_example1.toml with seed=30.0: run.seed: Input should be a valid"):
        mjtrack.run(EXAMPLES[0], "kinematic", 30.0)
    with pytest.raises(ScenarioError, match=r"with duration_s=-1.0: run.duration_s: Input should be greater than 0"):
        mjtrack.run(EXAMPLES[0], "kinematic", duration_s=-1.0)


def test_a_bad_duration_or_seed_option_names_the_option(capsys):
    from mjtrack.cli import main

    for args, said in (
        (
            ["--duration", "-1"],
            "error: --duration: Input should be greater than 0, got -1.0 (it sets run.duration_s of",
        ),
        (["--duration", "0.05"], "error: --duration: must be a positive integer multiple of timing.sensor_period_s"),
        (["--seed", "-1"], "error: --seed: Input should be greater than or equal to 0, got -1 (it sets run.seed of"),
    ):
        assert main(["run", str(EXAMPLES[0]), "--plant", "kinematic", *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith(said) and err.count("\n") == 1, err


def test_a_lone_uav_has_no_closest_pair():
    """One UAV: no pair, so no closest pair nor a time of it (it said [0, 0] at t = 0)."""
    s = load_scenario(EXAMPLES[0]).with_overrides({"uavs.positions_m": [[0.0, 0.0]]})
    summary = mjtrack.run(s, plant="kinematic", duration_s=2.0).summary
    assert summary["min_pair"] is None and summary["min_pair_distance_time_s"] is None
    assert summary["min_pair_distance_m"] is None  # (inf: none, as summary.json says it)
    raw = mjtrack.Simulation(s, plant="kinematic", duration_s=2.0).run()  # (the loop's own dict: the numbers)
    assert raw["min_pair_distance_m"] == float("inf") and math.isnan(raw["min_pair_distance_time_s"])


def test_the_logs_scenario_is_the_one_that_ran(tmp_path):
    """The scenario text in the logs (and summary) carries the API's seed and
    duration, so re-running ``load_run(...).scenario`` repeats the run."""
    from mjtrack.record import Recorders

    res = mjtrack.run(EXAMPLES[0], plant="kinematic", seed=7, duration_s=3.0, consumers=[Recorders(tmp_path)])
    log = mjtrack.load_run(tmp_path / "run.mcap")
    assert (log.scenario.run.seed, log.scenario.run.duration_s) == (7, 3.0)
    again = mjtrack.run(log.scenario, plant="kinematic")
    assert again.summary["final_mean_error_m"] == res.summary["final_mean_error_m"]


def test_api_misuse_says_what_is_wanted():
    """Wrong types get a message that says what is wanted (they were
    AttributeErrors from deep inside: "'int' object has no attribute 'split'")."""
    from mjtrack.sim.scenario import ScenarioError

    s = load_scenario(EXAMPLES[0])
    for bad in (5, None, [3]):
        with pytest.raises(TypeError, match=r'overrides: a dict \{"a.b": value\}'):
            s.with_overrides(bad)
    with pytest.raises(ScenarioError, match="an override's key is a dotted string"):
        s.with_overrides({1: 2})
    with pytest.raises(TypeError, match="scenario: a Scenario .* or a scenario file's path, got dict"):
        mjtrack.run({"a": 1})
    with pytest.raises(TypeError, match="plant: 'mujoco', 'kinematic' or a Plant"):
        mjtrack.Simulation(s, plant=3)
    for every in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="lambda2_every: a whole number of ticks >= 1"):
            mjtrack.Simulation(s, "kinematic", lambda2_every=every)
    assert mjtrack.Simulation(str(EXAMPLES[0]), "kinematic").n_ticks == s.n_ticks  # a path, as mjtrack.run takes
    r = mjtrack.run(s, plant="kinematic", duration_s=1.0)
    with pytest.raises(AttributeError, match="runs with faults only"):
        r.ticks.alive


def test_run_parts_serve_one_run():
    """A second pass over the same RunParts started from the initial positions
    with the random streams and filters moved on (trajectories 313 m apart, no
    error): it is refused."""
    sim = mjtrack.Simulation(load_scenario(EXAMPLES[0]), "kinematic", duration_s=1.0)
    parts = sim.build()
    first = [r.x_hat for r in sim.steps(parts)]
    with pytest.raises(RuntimeError, match="these RunParts have run already"):
        next(sim.steps(parts))
    again = [r.x_hat for r in sim.steps(sim.build())]  # fresh parts: the same run
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))


def test_the_git_revision_is_the_packages_own_checkout(tmp_path):
    """The revision recorded in every output: a checkout with the package at its
    top gives its hash, "-dirty" for an untracked module in the package too (git
    describe --dirty ignores those); a copy installed inside another repository
    (a project's .venv) records no revision, not that repository's."""
    import shutil
    import subprocess
    import sys

    src = Path(mjtrack.__file__).parent
    git = ["git", "-c", "user.email=t@example.com", "-c", "user.name=t", "-c", "init.defaultBranch=main"]

    def revision(root: Path) -> str | None:
        code = "import json; from mjtrack.sim.provenance import versions; print(json.dumps(versions()))"
        out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(root)}, cwd=root,
                             capture_output=True, text=True, check=True).stdout  # fmt: skip
        return json.loads(out).get("git_revision")

    def repo(path: Path) -> str:
        subprocess.run([*git, "init", "-q", str(path)], check=True)
        subprocess.run([*git, "-C", str(path), "add", "-A"], check=True)
        subprocess.run([*git, "-C", str(path), "commit", "-q", "-m", "x"], check=True)
        return subprocess.run([*git, "-C", str(path), "rev-parse", "--short=7", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()  # fmt: skip

    checkout = tmp_path / "checkout"
    shutil.copytree(src, checkout / "mjtrack", ignore=shutil.ignore_patterns("__pycache__"))
    (checkout / "notes.txt").write_text("x")
    head = repo(checkout)
    assert revision(checkout) == head
    # a tracked file touched (its stat changed, not its content): the same revision, and the index is not
    # rewritten (git describe --dirty refreshed it under .git/index.lock, which a killed lookup left behind)
    index = checkout / ".git" / "index"
    os.utime(checkout / "mjtrack" / "__init__.py", ns=(1, 1))
    before = index.stat().st_mtime_ns
    assert revision(checkout) == head and index.stat().st_mtime_ns == before
    assert not (checkout / ".git" / "index.lock").exists()
    (checkout / "scratch.txt").write_text("")  # untracked outside the package: not the package's change
    assert revision(checkout) == head
    (checkout / "notes.txt").write_text("y")  # a tracked file changed anywhere in the checkout
    assert revision(checkout) == head + "-dirty"
    (checkout / "notes.txt").write_text("x")
    assert revision(checkout) == head
    (checkout / "mjtrack" / "zz_new.py").write_text("")
    assert revision(checkout) == head + "-dirty"
    project = tmp_path / "project"  # an install inside another repository
    (project / "src").mkdir(parents=True)
    (project / "src" / "app.py").write_text("")
    repo(project)
    shutil.copytree(src, project / ".venv" / "site-packages" / "mjtrack", ignore=shutil.ignore_patterns("__pycache__"))
    assert revision(project / ".venv" / "site-packages") is None


def test_the_git_lookup_takes_no_index_lock(tmp_path):
    """git status runs with GIT_OPTIONAL_LOCKS=0 and no describe runs (it
    refreshed the index under .git/index.lock, and a command that ended
    before it killed it: the lock stayed, and the user's next commit failed,
    "Unable to create .git/index.lock: File exists"). A stand-in git records
    the calls and the environment they get (the real index is checked in the
    test above)."""
    import subprocess
    import sys

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "git"
    fake.write_text(f'#!/bin/sh\necho "$GIT_OPTIONAL_LOCKS $1" >> {tmp_path / "calls"}\nexit 1\n')
    fake.chmod(0o755)
    code = "import json; from mjtrack.sim.provenance import versions; print(json.dumps(versions()))"
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert "git_revision" not in json.loads(out)
    assert sorted((tmp_path / "calls").read_text().split("\n")[:-1]) == ["0 rev-parse", "0 status"]


def test_the_batch_consumers_share_one_batching_and_the_summary_is_the_same(monkeypatch):
    """A run with several TickConsumers batches each tick once for all of them and
    its summary (which then takes its team metrics from those batches): the summary
    and the team series equal a run's without them, key for key, in a run with
    faults and shadow estimators; a collector that did not ask for M keeps none of
    the shared batches' M, and a consumer used on its own batches its records itself."""
    from mjtrack.sim.fields import TickBatch
    from mjtrack.sim.loop import Simulation
    from mjtrack.sim.results import TickCollector

    s = load_scenario(ROOT / "scenarios" / "lossy_swarm16.toml").with_overrides(
        {"run.duration_s": 32.0, "estimation.shadow": ["centralized", "local"]}  # (UAV 9 fails at 30 s)
    )
    plain_sim = Simulation(s, "kinematic")
    plain = plain_sim.run()
    ticks = []
    build = TickBatch.from_records.__func__

    def counted(cls, recs, *a, **kw):
        ticks.append(len(recs))
        return build(cls, recs, *a, **kw)

    monkeypatch.setattr(TickBatch, "from_records", classmethod(counted))
    with_m, without = TickCollector(covariances=True), TickCollector()
    sim = Simulation(s, "kinematic")
    shared = sim.run([with_m, without])
    assert sum(ticks) == sim.n_ticks == len(with_m.ticks) == len(without.ticks)  # each tick batched once
    assert "M" in with_m.ticks.fields and "M" not in without.ticks.fields
    assert "centralized/M" in with_m.ticks.columns and "centralized/M" not in without.ticks.columns
    assert shared.keys() == plain.keys()
    for k in plain:
        if not k.startswith("wall") and k not in ("real_time_factor", "kernel_compile_s"):
            assert shared[k] == plain[k] or (shared[k] != shared[k] and plain[k] != plain[k]), k  # (NaN = NaN)
    for f in plain_sim.team_series._fields:
        np.testing.assert_array_equal(getattr(sim.team_series, f), getattr(plain_sim.team_series, f), err_msg=f)
    for name, col in without.ticks.columns.items():
        np.testing.assert_array_equal(col, with_m.ticks.columns[name], err_msg=name)
    # on its own (no loop to share with), a TickConsumer batches its records itself: the same ticks
    ticks.clear()
    alone = TickCollector()
    own = Simulation(s, "kinematic")
    parts = own.build()
    alone.start(parts.header)
    for rec in own.steps(parts):
        alone(rec)
    alone.finish(sim.end)
    assert sum(ticks) == sim.n_ticks
    for name, col in without.ticks.columns.items():
        np.testing.assert_array_equal(alone.ticks.columns[name], col, err_msg=name)


def test_each_batch_consumer_keeps_its_own_batch_size_records_and_ticks():
    """Beside one that asks for 10 ticks, a TickConsumer of 100 still ships 100 at a
    time (the loop's batches are the smallest asked for, gathered up to each size);
    one that overrides __call__ gets every record there; and one that fails on a
    batch does not cost the others theirs (each gets every tick, as with its own)."""
    from mjtrack.sim.batching import TickConsumer
    from mjtrack.sim.loop import Simulation
    from mjtrack.sim.results import TickCollector

    class Sizes(TickConsumer):
        def __init__(self, batch, fail_at=None):
            self.batch, self.fail_at = batch, fail_at

        def open(self, header):
            self.sizes = []

        def ship(self, batch):
            self.sizes.append(len(batch))
            if len(self.sizes) == self.fail_at:
                raise RuntimeError("a sink failed")

        def close(self, end):
            self.closed = True

    class Records(Sizes):
        def __call__(self, rec):
            self.records = getattr(self, "records", 0) + 1

    s = load_scenario(EXAMPLES[0]).with_overrides({"run.duration_s": 25.0})  # 250 ticks
    big, small, own = Sizes(100), Sizes(10), Records(25)
    Simulation(s, "kinematic").run([big, small, own])
    assert big.sizes == [100, 100, 50] and small.sizes == [10] * 25
    assert own.records == 250 and own.sizes == [] and own.closed
    boom, col = Sizes(10, fail_at=3), TickCollector()
    sim = Simulation(s, "kinematic")
    with pytest.raises(RuntimeError, match="a sink failed"):
        sim.run([boom, col])
    assert len(col.ticks) == 30 and boom.closed  # (the failing batch's ticks included, then both finished)
