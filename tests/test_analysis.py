"""Post-analysis from logs: synthetic logs with known answers, and real runs."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd
import pytest
from conftest import EXAMPLES, ROOT

import mjtrack
from mjtrack.analysis import LogError, load_run, run_metrics
from mjtrack.cli import main
from mjtrack.core.metrics import team_tick
from mjtrack.core.network import algebraic_connectivity, proximity_graph
from mjtrack.record import Recorders
from mjtrack.record.mcap_writer import McapSink
from mjtrack.sim.fields import TickBatch
from mjtrack.sim.loop import Simulation
from mjtrack.sim.provenance import versions
from mjtrack.sim.records import RunEnd, RunHeader

T = 0.1
TEXT = EXAMPLES[0].read_text()  # sigma_0 = 10 m, R = 350 m, r = 50 m, r_a = 120 m


def synthetic_log(path, q_of_t, n_ticks=200, error_m=2.0, safety="none"):
    """A log of 4 UAVs whose positions follow q_of_t(t) -> (4, 2); every
    estimate sits error_m east of the target (constant error by construction);
    ``safety``: the safety layer its header names."""
    q0 = q_of_t(0.0)
    g0 = proximity_graph(q0, 350.0)
    i0, j0 = g0.undirected()
    h = RunHeader(
        scenario_name="synthetic",
        scenario_file="<synthetic>",
        scenario_toml=TEXT,
        seed=7,
        plant="kinematic",
        model="",
        n=4,
        T=T,
        n_ticks=n_ticks,
        altitude_m=100.0,
        R=350.0,
        r=50.0,
        r_a=120.0,
        initial_i=i0.copy(),
        initial_j=j0.copy(),
        lambda2_every=1,
        versions=versions(),
        safety=safety,
    )
    sink = McapSink(path, h)
    init = set(zip(i0.tolist(), j0.tolist()))
    for k in range(n_ticks):
        t = k * T
        q = q_of_t(t)
        target = np.array([500.0 + 10 * t, 500.0, 10.0, 0.0])
        x_hat = np.tile(target + [error_m, 0, 0, 0], (4, 1))
        g = proximity_graph(q, 350.0)
        i, j = g.undirected()
        team = team_tick(q, target, x_hat, np.tile(np.eye(4) * 4.0, (4, 1, 1)), g, g0, algebraic_connectivity(g))
        z4 = np.zeros(4)
        cols = dict(
            q=q,
            p=np.zeros((4, 2)),
            speed=np.full(4, 25.0),
            heading=z4,
            a_cmd=z4,
            w_cmd=z4,
            a_real=z4,
            w_real=z4,
            u=np.zeros((4, 2)),
            x_hat=x_hat,
            M=np.tile(np.eye(4) * 4.0, (4, 1, 1)),
            M_trace=np.full(4, 16.0),
            z=q * 0,
            rho=np.ones(4),
            error=team.error,
            state_error=team.state_error,
            nees=team.nees,
            degree=g.degree,
            saturated=np.zeros(4, bool),
            safety_active=np.zeros(4, bool),
            target=target,
            target_accel=np.zeros(2),
            mean_error=team.mean_error,
            mean_state_error=team.mean_state_error,
            mean_nees=team.mean_nees,
            energy=0.0,
            feedback_error_max=0.0,
            min_pair_distance=team.min_pair_distance,
            min_pair=np.array(team.min_pair),
            max_initial_link_distance=team.max_initial_link_distance,
            lambda2=team.lambda2,
            n_links=team.n_links,
            centre_target_distance=team.centre_target_distance,
            saturated_count=0,
            safety_active_count=0,
        )
        cols = {name: np.asarray(v)[None] for name, v in cols.items()}
        cols |= dict(
            link_i=i, link_j=j, link_dist=g.dist, link_initial=np.array([(a, b) in init for a, b in zip(i, j)], bool)
        )
        sink.write(TickBatch(np.array([k]), np.array([t]), cols, np.array([0, i.size])))
    sink.close(RunEnd(completed=True, ticks=n_ticks, wall_time_s=1.0))


def square(side):
    return np.array([[0, 0], [side, 0], [side, side], [0, side]], float)


def test_pair_crossing_r_at_a_known_time(tmp_path):
    # UAV 1 moves towards UAV 0 at 10 m/s from 200 m: 50 m (= r) at t = 15 s, then stops at 40 m.
    def q_of_t(t):
        q = square(200.0) + [1000, 1000]
        q[1, 0] -= min(10.0 * t, 160.0)
        return q

    synthetic_log(tmp_path / "x.mcap", q_of_t)
    m = run_metrics(load_run(tmp_path / "x.mcap"))
    assert m["min_pair"] == [0, 1]
    assert m["min_pair_distance_m"] == pytest.approx(40.0)
    assert m["min_pair_distance_time_s"] == pytest.approx(16.0)  # first tick at the closest distance
    assert m["safety_distance_kept"] is False and m["claim_no_pair_closer_than_r"] is False
    assert m["claims"]["no_pair_closer_than_r"]["holds"] is False


def test_link_breaking_at_a_known_tick(tmp_path):
    # UAV 3 flies away along +y at 16 m/s from a 200 m square. Link 0-3 (200 + 16 t)
    # passes R = 350 m at t = 9.375 s: last tick 9.3 s. Link 1-3 (diagonal,
    # sqrt(200^2 + (200 + 16 t)^2)) passes R at t = 5.45 s: last tick 5.4 s.
    def q_of_t(t):
        q = square(200.0)
        q[3, 1] += 16.0 * t
        return q

    synthetic_log(tmp_path / "x.mcap", q_of_t, n_ticks=120)
    run = load_run(tmp_path / "x.mcap")
    links = run.frame("links")
    for (i, j), last in (((0, 3), 9.3), ((1, 3), 5.4)):
        assert links[(links.i == i) & (links.j == j)].t.max() == pytest.approx(last)
    n = dict(zip(np.round(run.t, 1), run.n_links))
    assert (n[5.4], n[5.5], n[9.3], n[9.4]) == (6, 5, 5, 4)
    m = run_metrics(run)
    assert m["initial_links_kept"] is False and m["claim_links_kept"] is False
    assert m["max_initial_link_distance_m"] == pytest.approx(np.hypot(200, 200 + 16 * 11.9))
    assert (m["min_links"], m["max_links"]) == (4, 6)


def test_convergence_is_judged_on_the_ticks_that_have_an_error():
    """A tick with no live UAV (NaN) neither breaks nor makes convergence: it comes at
    the first defined tick after the last one above the threshold, and never on NaN alone."""
    from mjtrack.analysis.metrics import convergence_time

    t, nan = np.arange(6.0), np.nan
    assert convergence_time(t, [5, 0.5, 0.2, 0.1, 0.1, 0.1], 1.0) == 1.0
    assert convergence_time(t, [0.5] * 6, 1.0) == 0.0
    assert convergence_time(t, [5, nan, nan, 0.5, 0.4, 0.3], 1.0) == 3.0  # (not the NaN tick 1)
    assert convergence_time(t, [nan, 0.5, 0.5, 0.5, 0.5, 0.5], 1.0) == 1.0
    assert np.isnan(convergence_time(t, [nan] * 6, 1.0))  # (it was "converged at 0")
    assert np.isnan(convergence_time(t, [5, 5, nan, nan, nan, nan], 1.0))  # (it was 2.0: every UAV dead)
    assert np.isnan(convergence_time(t, [0.5, 0.5, 0.5, 0.5, 0.5, 5], 1.0))


def test_constant_error(tmp_path):
    synthetic_log(tmp_path / "x.mcap", lambda t: square(200.0), error_m=2.5)
    m = run_metrics(load_run(tmp_path / "x.mcap"))
    assert m["mean_error_after_10s_m"] == pytest.approx(2.5)
    assert m["rms_mean_error_after_convergence_m"] == pytest.approx(2.5)
    assert m["convergence_time_s"] == 0.0
    # e = (2.5, 0, 0, 0), M = 4 I: NEES = 2.5^2 / 4.
    assert m["nees_mean"] == pytest.approx(2.5**2 / 4)
    assert m["claim_bounded_error"] is True and m["initial_links_kept"] is True


def test_a_run_that_ends_by_10_s_does_not_judge_the_claims_after_10_s(tmp_path, capsys):
    """Not FAIL: n/a (None), in the metrics, the CLI's verdict, the report and a sweep's fractions."""
    from mjtrack.core.metrics import claims
    from mjtrack.experiments.sweep import aggregate

    synthetic_log(tmp_path / "x.mcap", lambda t: square(200.0), n_ticks=50)  # 0 ... 4.9 s
    m = run_metrics(load_run(tmp_path / "x.mcap"))
    assert m["claims"]["bounded_error"]["holds"] is None and m["claims"]["group_follows_target"]["holds"] is None
    assert m["claims"]["links_kept"]["holds"] is True  # (judged over every tick)
    assert main(["analyze", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "bounded_error: n/a" in out and "group_follows_target: n/a" in out and "FAIL" not in out
    assert (tmp_path / "a" / "report.html").read_text().count("<td class=na>N/A</td>") == 2
    long_ok = {"initial_links_kept": True, "safety_distance_kept": True,
               "max_mean_error_after_10s_m": 1.0, "mean_centre_target_distance_after_10s_m": 100.0}  # fmt: skip
    short = {**long_ok, "max_mean_error_after_10s_m": float("nan"), "mean_centre_target_distance_after_10s_m": None}
    assert claims(short, 5.0, 350.0)["bounded_error"] is None and claims(long_ok, 5.0, 350.0)["bounded_error"]
    rows = pd.DataFrame(
        [
            {"point": 0, "plant": "kinematic", "variant": "", "status": "ok",
             **{f"claim.{k}": v for k, v in claims(x, 0.2, 350.0).items()}}
            for x in (long_ok, short, short)
        ]
    )  # fmt: skip
    agg = aggregate(rows, None)
    # the error bound fails in the one run that judges it (1 m > 3 x 0.2 m): 0 of 1, not 0 of 3; the centre holds
    assert agg["claim.bounded_error.fraction"].iloc[0] == 0.0
    assert agg["claim.group_follows_target.fraction"].iloc[0] == 1.0 and agg["claim.links_kept.fraction"].iloc[0] == 1.0


def test_two_runs_of_one_name_are_told_apart_by_their_folders(tmp_path, capsys):
    """Two variants of one scenario, plant and seed (say, with and without a --set):
    the report and the comparison figure name each with its log's folder."""
    from mjtrack.analysis.figures import label

    for d in ("A", "B"):
        (tmp_path / d).mkdir()
        synthetic_log(tmp_path / d / "run.mcap", lambda t: square(200.0), n_ticks=50)
    runs = [load_run(tmp_path / d / "run.mcap") for d in ("A", "B")]
    assert [label(r, runs) for r in runs] == [f"synthetic / kinematic / seed 7 [{d}]" for d in ("A", "B")]
    assert label(runs[0]) == label(runs[0], runs[:1]) == "synthetic / kinematic / seed 7"  # alone: no folder
    assert main(["analyze", *(str(tmp_path / d / "run.mcap") for d in ("A", "B")), "--out", str(tmp_path / "c")]) == 0
    page = (tmp_path / "c" / "report.html").read_text()
    assert "seed 7 [A]" in page and "seed 7 [B]" in page


def test_two_runs_of_one_name_are_told_apart_by_their_methods_first(tmp_path):
    """The same scenario, plant and seed flown with and without a safety layer: named by
    the method that differs, not by the folder; where the methods do not tell every run
    apart (two of three alike), by the folders."""
    from mjtrack.analysis.figures import label

    for d, safety in (("A", "none"), ("B", "cbf"), ("C", "cbf")):
        (tmp_path / d).mkdir()
        synthetic_log(tmp_path / d / "run.mcap", lambda t: square(200.0), n_ticks=20, safety=safety)
    runs = [load_run(tmp_path / d / "run.mcap") for d in ("A", "B", "C")]
    assert [label(r, runs[:2]) for r in runs[:2]] == [
        "synthetic / kinematic / seed 7 [safety none]",
        "synthetic / kinematic / seed 7 [safety cbf]",
    ]
    assert [label(r, runs) for r in runs] == [f"synthetic / kinematic / seed 7 [{d}]" for d in ("A", "B", "C")]


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    out = tmp_path_factory.mktemp("real")
    s = mjtrack.load_scenario(EXAMPLES[1])
    runs = {}
    for plant in ("mujoco", "kinematic"):
        d = out / plant
        d.mkdir()
        summary = Simulation(s, plant, duration_s=20.0).run([Recorders(d, ("mcap",))])
        (d / "summary.json").write_text(json.dumps(summary))
        runs[plant] = d
    return runs


def test_metrics_from_log_equal_summary(real):
    d = real["mujoco"]
    summary = json.loads((d / "summary.json").read_text())
    m = run_metrics(load_run(d / "run.mcap"))
    assert {k: m[k] for k in summary} == summary


def test_load_run_arrays_and_topic_subset(real):
    run = load_run(real["mujoco"] / "run.mcap")
    K = 200
    assert run.t.shape == (K,) and run.q.shape == (K, 4, 2) and run.M.shape == (K, 4, 4, 4)
    assert run.frame("uavs").shape[0] == K * 4
    team = load_run(real["mujoco"] / "run.mcap", topics=["/team/metrics"])
    np.testing.assert_array_equal(team.mean_error, run.mean_error)
    with pytest.raises(AttributeError, match="comes from topic /uavs/state"):
        team.q
    with pytest.raises(LogError, match="unknown topic"):
        load_run(real["mujoco"] / "run.mcap", topics=["/nope"])


def test_metrics_of_the_team_topic_alone_say_what_they_leave_out(real):
    """run_metrics of /team/metrics alone gives the summary but the target-speed
    conditions of the guarantee, and says so (it left them out silently)."""
    summary = json.loads((real["mujoco"] / "summary.json").read_text())
    full = run_metrics(load_run(real["mujoco"] / "run.mcap"))
    assert full["guarantee_target_speed_max_mps"] == pytest.approx(summary["guarantee_target_speed_max_mps"])
    assert full["guarantee_verdict"] == summary["guarantee_verdict"]
    assert full["guarantee_speed_limited_fraction"] == summary["guarantee_speed_limited_fraction"]
    with (
        pytest.warns(UserWarning, match="target-speed conditions need topic /target/state"),
        pytest.warns(UserWarning, match="speed-limit condition needs topic /uavs/state"),
    ):
        team = run_metrics(load_run(real["mujoco"] / "run.mcap", topics=["/team/metrics"]))
    assert "guarantee_target_speed_max_mps" not in team and "guarantee_speed_limited_fraction" not in team
    assert team["mean_error_after_10s_m"] == full["mean_error_after_10s_m"]


def test_analyze_cli_figures_and_report(real, tmp_path, capsys):
    out = tmp_path / "an"
    assert main(["analyze", str(real["mujoco"] / "run.mcap"), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["plant"] == "mujoco" and m["claims"]["links_kept"]["holds"]
    from PIL import Image

    for f in ("trajectories", "distances", "estimates", "error", "connectivity"):
        px = np.asarray(Image.open(out / f"{f}.png").convert("L"), float)
        assert px.std() > 10, f
        svg = (out / f"{f}.svg").read_text()
        assert "time (s)" in svg or "x (m)" in svg, f
    page = (out / "report.html").read_text()
    assert "paper_example2" in page and "PASS" in page and "trajectories.png" in page and "numpy" in page
    # every figure says what produced it in its own metadata, and the same log gives the same bytes
    header = load_run(real["mujoco"] / "run.mcap").header
    assert header.scenario().sha256() in header.about() and "seed 1, mujoco plant" in header.about()
    assert Image.open(out / "error.png").text["Description"] == header.about()
    svg = (out / "error.svg").read_text()
    assert f"<dc:description>{header.about()}</dc:description>" in svg and "<dc:date>" not in svg
    again = tmp_path / "again"
    assert main(["analyze", str(real["mujoco"] / "run.mcap"), "--out", str(again)]) == 0
    for f in ("error.png", "error.svg", "trajectories.svg"):
        assert (out / f).read_bytes() == (again / f).read_bytes(), f
    assert m["analysis_versions"]["mjtrack"] == mjtrack.__version__  # (version_* are the log's)


@pytest.mark.slow
def test_analyze_two_plants_side_by_side(real, tmp_path):
    out = tmp_path / "cmp"
    assert (
        main(["analyze", str(real["mujoco"] / "run.mcap"), str(real["kinematic"] / "run.mcap"), "--out", str(out)]) == 0
    )
    doc = json.loads((out / "metrics.json").read_text())
    assert [r["plant"] for r in doc["runs"]] == ["mujoco", "kinematic"]
    for f in ("comparison_error.png", "fidelity.png", "run0/error.png", "run1/error.png"):
        assert (out / f).stat().st_size > 1000, f
    # claims (claim, a column per run), metrics (metric, a column per run, how to read it) and
    # Proposition 3's conditions (condition, a column per run)
    assert (out / "report.html").read_text().count("<th>") == (1 + 2) + (1 + 2 + 1) + (1 + 2)


def test_analyze_into_an_earlier_analysis_leaves_no_mixed_set(real, tmp_path, capsys, monkeypatch):
    """An analysis clears an earlier one's outputs first: two logs after one
    leave no single run's figures at the top, one after two no run0/ or
    comparison, and one stopped halfway no earlier metrics.json or report
    beside its new figures (it left another run's report looking whole)."""
    from mjtrack.analysis import figures

    out = tmp_path / "an"
    mj, kin = str(real["mujoco"] / "run.mcap"), str(real["kinematic"] / "run.mcap")
    assert main(["analyze", mj, "--out", str(out)]) == 0
    (out / "notes.txt").write_text("mine")  # (not an analysis's: it stays)
    assert main(["analyze", mj, kin, "--out", str(out)]) == 0
    assert "removed an earlier analysis's" in capsys.readouterr().err
    assert not (out / "trajectories.png").exists() and (out / "run1" / "trajectories.png").is_file()
    assert main(["analyze", kin, "--out", str(out)]) == 0
    assert not (out / "run0").exists() and not (out / "comparison_error.png").exists()
    assert json.loads((out / "metrics.json").read_text())["plant"] == "kinematic"

    def stopped(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(figures, "run_figures", stopped)
    assert main(["analyze", mj, "--out", str(out)]) != 0
    assert not (out / "metrics.json").exists() and not (out / "report.html").exists()
    assert (out / "notes.txt").read_text() == "mine"
    monkeypatch.undo()
    # a run into a directory its predecessor's analysis was written into: that analysis goes too
    run_dir = tmp_path / "r"
    args = ["run", str(EXAMPLES[0]), "--plant", "kinematic", "--duration", "2", "--no-rerun", "--out", str(run_dir)]
    assert main(args) == 0
    assert main(["analyze", str(run_dir / "run.mcap"), "--out", str(run_dir)]) == 0
    assert (run_dir / "report.html").exists()
    assert main(args) == 0
    assert not (run_dir / "report.html").exists() and not (run_dir / "error.png").exists()
    assert (run_dir / "summary.json").exists() and (run_dir / "run.mcap").exists()


def test_export_tables(real, tmp_path):
    for fmt, read in (("csv", pd.read_csv), ("parquet", pd.read_parquet)):
        out = tmp_path / fmt
        assert main(["export", str(real["kinematic"] / "run.mcap"), "--format", fmt, "--out", str(out)]) == 0
        uavs = read(out / f"uavs.{fmt}")
        assert len(uavs) == 200 * 4 and {"t", "uav", "x", "est_x", "error"} <= set(uavs.columns)
        assert len(read(out / f"team.{fmt}")) == 200
    # what made them (read back with pyarrow's own reader, and as plain JSON)
    import pyarrow.parquet as pq

    made = json.loads(pq.read_schema(tmp_path / "parquet" / "links.parquet").metadata[b"mjtrack"])
    assert (made["seed"], made["plant"], made["scenario"]) == (1, "kinematic", "paper_example2")
    # (numbers as numbers: the log's metadata is strings, and "seed": "1" failed a check of seed == 1)
    assert (made["n_uav"], made["sensor_period_s"], made["comm_range_m"]) == (4, 0.1, 350.0)
    assert isinstance(made["lambda2_every_ticks"], int) and isinstance(made["shadows"], list)
    assert made["versions"]["mjtrack"] == mjtrack.__version__ and "[run]" in made["scenario_toml"]
    assert json.loads((tmp_path / "csv" / "provenance.json").read_text()) == made
    assert not (tmp_path / "parquet" / "provenance.json").exists()
    assert (made["completed"], made["ticks"], made["end_reason"]) == (True, 200, None)
    assert made["planned_ticks"] == 200 and "n_ticks" not in made  # (one name for each count)
    # a log cut short says so in its tables' provenance (they stop where it does)
    data = (real["kinematic"] / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["export", str(cut), "--out", str(tmp_path / "cut")]) == 0
    made = json.loads((tmp_path / "cut" / "provenance.json").read_text())
    assert made["completed"] is False and "cut short" in made["end_reason"]
    assert made["ticks"] == len(pd.read_csv(tmp_path / "cut" / "team.csv")) < made["planned_ticks"] == 200
    partial = tmp_path / "p" / "run.mcap.partial"  # a run cut short: its tables by default in run_tables/
    partial.parent.mkdir()
    partial.write_bytes(cut.read_bytes())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["export", str(partial)]) == 0
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == ["run.mcap.partial", "run_tables"]


def test_a_failed_uavs_nees_and_the_shadow_estimators_table(tmp_path):
    """A UAV that fails at 4 s: analyze's per-UAV NEES after 10 s is null for it
    (its stale estimate is no filter's NEES; the team's mean_nees already
    leaves it out), the others' equal the log's NEES averaged over their
    ticks (read with the mcap library's own reader); export writes the shadow
    estimators' table beside the four others."""
    from mcap.reader import make_reader

    out = tmp_path / "f"
    args = ["run", str(EXAMPLES[0]), "--plant", "kinematic", "--duration", "12", "--no-rerun", "--out", str(out)]
    args += ["--set", "faults.uav_failures=[{uav=2,t_s=4.0}]", "--set", 'estimation.shadow=["local"]']
    assert main(args) == 0
    assert main(["analyze", str(out / "run.mcap"), "--out", str(tmp_path / "an")]) == 0
    per_uav = json.loads((tmp_path / "an" / "metrics.json").read_text())["nees_mean_per_uav"]
    assert per_uav[2] is None and all(isinstance(v, float) for k, v in enumerate(per_uav) if k != 2)
    run = mjtrack.load_run(out / "run.mcap")
    late = run.t >= 10.0
    assert per_uav[0] == pytest.approx(float(np.mean(run.nees[late, 0])), rel=1e-12)
    with (out / "run.mcap").open("rb") as f:  # (the log does hold the failed UAV's stale estimate's NEES)
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "/estimators/local" in topics
    assert main(["export", str(out / "run.mcap"), "--out", str(tmp_path / "x")]) == 0
    est = pd.read_csv(tmp_path / "x" / "estimators.csv")
    assert len(est) > 0 and set(est["method"]) == {"local"}


def test_an_export_stopped_halfway_leaves_the_earlier_set_whole(real, tmp_path, monkeypatch):
    """Every table goes to its .partial and all are renamed together at the
    end: a Ctrl-C while the third table is made leaves the earlier export's
    tables and provenance byte for byte, and no .partial (it left the new
    uavs and target tables beside the old team, links and provenance)."""
    from mjtrack.analysis import export
    from mjtrack.sim.results import RunData

    out = tmp_path / "e"
    assert main(["export", str(real["kinematic"] / "run.mcap"), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(before) == {"uavs.csv", "target.csv", "team.csv", "links.csv", "provenance.json"}
    run = mjtrack.load_run(real["mujoco"] / "run.mcap")  # another log
    frame = RunData.frame

    def stopped_at_team(self, table):
        if table == "team":
            raise KeyboardInterrupt
        return frame(self, table)

    monkeypatch.setattr(RunData, "frame", stopped_at_team)
    with pytest.raises(KeyboardInterrupt):
        export.export_tables(run, out, "csv")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    monkeypatch.setattr(RunData, "frame", frame)
    assert export.export_tables(run, out, "csv") == [out / f"{t}.csv" for t in export.TABLES] + [
        out / "provenance.json"
    ]
    assert json.loads((out / "provenance.json").read_text())["plant"] == "mujoco"


def test_truncated_and_corrupt_logs(real, tmp_path, capsys):
    data = (real["mujoco"] / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        run = load_run(cut)
    assert any("cut short" in str(x.message) for x in w)
    assert 0 < run.t.size < 200 and not run.end.completed
    tail = tmp_path / "tail.mcap"  # only the last bytes lost: the run's own end record is still there
    tail.write_bytes(data[:-1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        whole = load_run(tail)
    assert whole.end.completed and whole.end == load_run(real["mujoco"] / "run.mcap").end and whole.t.size == 200
    assert main(["analyze", str(cut), "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "Traceback" not in err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00garbage" * 100)
    assert main(["analyze", str(junk), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(junk) in err and err.count("\n") == 1
    other = tmp_path / "not.mcap"
    other.write_text("hello")
    assert main(["analyze", str(other), "--out", str(tmp_path / "c")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert main(["analyze", str(empty), "--out", str(tmp_path / "d")]) == 2
    assert "empty.mcap: an empty file (0 bytes)" in capsys.readouterr().err
    for n in (5, 300, 1000):  # cut in its first bytes: said so (it said "not an mjtrack run log")
        head = tmp_path / f"head{n}.mcap"
        head.write_bytes(data[:n])
        assert main(["analyze", str(head), "--out", str(tmp_path / f"e{n}")]) == 2
        err = capsys.readouterr().err
        assert f"head{n}.mcap: cut short or damaged at its start ({n} bytes), before the run's header" in err, err
    from mcap.reader import make_reader

    with open(real["mujoco"] / "run.mcap", "rb") as f:  # cut inside its first chunk: the header, but no tick
        first = min(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    early = tmp_path / "early.mcap"
    early.write_bytes(data[: first + 100])
    assert main(["render", str(early), "--out", str(tmp_path / "early.mp4"), "--no-progress"]) == 2
    err = capsys.readouterr().err  # (one line, the reason in it: it was two warnings and the error)
    assert err.startswith(f"error: {early}: no complete tick in the log: nothing to render (") and err.count("\n") == 1


@pytest.mark.parametrize(
    "sets",
    [
        ["comms.packet_loss=1.0"],  # every message lost: mean message age has nothing to average (NaN)
        ["uavs.positions_m=[[200.0, 200.0]]"],  # one UAV: no pairs, no links
    ],
)
def test_analyze_reads_logs_whose_metrics_are_nan(tmp_path, sets, capsys, monkeypatch):
    """A metric with nothing to average is NaN in the summary and None once read
    back: analyze prints n/a for it, draws every figure and exits 0 (one UAV's
    distances panel says why it is empty, over the run's time)."""
    from matplotlib.axes import Axes

    texts, limits = [], []
    real_text, real_xlim = Axes.text, Axes.set_xlim
    monkeypatch.setattr(
        Axes, "text", lambda self, x, y, s, *a, **k: texts.append(s) or real_text(self, x, y, s, *a, **k)
    )
    monkeypatch.setattr(Axes, "set_xlim", lambda self, *a, **k: limits.append(a) or real_xlim(self, *a, **k))
    out = tmp_path / "run"
    args = ["run", str(EXAMPLES[0]), "--plant", "kinematic", "--duration", "12", "--no-rerun", "--no-progress"]
    assert main([*args, *(x for s in sets for x in ("--set", s)), "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["analyze", str(out / "run.mcap"), "--out", str(tmp_path / "a"), "--no-progress"]) == 0
    said = capsys.readouterr().out
    if "packet_loss" in sets[0]:
        assert "network: 0% of messages delivered, mean age n/a ticks" in said
    else:
        assert "one UAV: no pair distances" in texts and (0.0, pytest.approx(11.9)) in limits
    assert (tmp_path / "a" / "distances.png").stat().st_size > 1000 and (tmp_path / "a" / "report.html").is_file()


def test_the_nees_figure_draws_the_band_of_the_team_alive(tmp_path, monkeypatch):
    """Two of four UAVs fail at 1 s: the figure's band steps from chi^2(16)/4 to
    chi^2(8)/2 there (the team mean averages the live UAVs), as the summary judges."""
    from matplotlib.axes import Axes

    from mjtrack.analysis.figures import run_figures
    from mjtrack.core.metrics import nees_band

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"run.duration_s": 4.0, "faults.uav_failures": [{"uav": 1, "t_s": 1.0}, {"uav": 2, "t_s": 1.0}]}
    )
    run = mjtrack.run(s, plant="kinematic", covariances=True)
    bands = []
    real = Axes.fill_between

    def spy(self, x, y1, y2=0, **kw):
        bands.append((np.asarray(x), np.asarray(y1), np.asarray(y2)))
        return real(self, x, y1, y2, **kw)

    monkeypatch.setattr(Axes, "fill_between", spy)
    made = run_figures(run, tmp_path)
    assert "nees" in made and made["nees"].exists()
    t, lo, hi = next(b for b in bands if b[0].size == run.t.size)
    np.testing.assert_allclose([lo[0], hi[0]], nees_band(4))
    np.testing.assert_allclose([lo[-1], hi[-1]], nees_band(2))
    assert t[np.argmax(lo != lo[0])] == pytest.approx(1.0)


def test_analysis_metrics_count_a_failed_uav_only_while_it_is_alive(tmp_path):
    """Two of four UAVs fail at 3 s (12 s run): their stale estimates after that are
    not the filter's error (per-UAV RMS and the largest error after 10 s were
    theirs, growing), and ticks with no value are skipped, not propagated."""
    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"run.duration_s": 12.0, "faults.uav_failures": [{"uav": 1, "t_s": 3.0}, {"uav": 2, "t_s": 3.0}]}
    )
    Simulation(s, "kinematic").run([Recorders(tmp_path, ("mcap",))])
    run = load_run(tmp_path / "run.mcap")
    m = run_metrics(run)
    err = np.where(run.alive, run.error, np.nan)
    after = run.t >= m["convergence_time_s"]
    for i in range(4):  # an independent computation per UAV over its live ticks
        e = err[after, i]
        e = e[np.isfinite(e)]
        got = m["rms_error_after_convergence_per_uav_m"][i]
        assert got is None if not e.size else got == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-12)
    late = err[run.t >= 10.0]
    assert m["max_uav_error_after_10s_m"] == pytest.approx(late[np.isfinite(late)].max(), rel=1e-12)
    assert m["max_uav_error_after_10s_m"] < run.error[run.t >= 10.0][:, 1].max()  # (below the stale one's)
    # a log cut short says how it ended
    data = (tmp_path / "run.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cut = load_run(tmp_path / "cut.mcap")
    assert not cut.end.completed and "cut short" in cut.end.reason


def test_the_fidelity_figure_finds_its_pair_among_other_runs(real, tmp_path):
    """Same scenario and seed on two plants, after a run of something else: the
    fidelity figure is still made (only the first run's partners were looked for)."""
    from mjtrack.analysis.figures import comparison_figures

    other = tmp_path / "other"
    other.mkdir()
    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides({"run.duration_s": 3.0})
    Simulation(s, "kinematic").run([Recorders(other, ("mcap",))])
    runs = [load_run(p / "run.mcap") for p in (other, real["mujoco"], real["kinematic"])]
    for d in ("cmp", "cmp2"):
        (tmp_path / d).mkdir()
    made = comparison_figures(runs, tmp_path / "cmp")
    assert "fidelity" in made and made["fidelity"].stat().st_size > 1000
    assert "fidelity" not in comparison_figures(runs[:2], tmp_path / "cmp2")  # (no pair: none)


def test_a_report_of_different_scenarios_speaks_of_each(tmp_path, capsys):
    """Example 1 (G_0: 6 links) beside grid16 with r = 40 m: the notes give each
    run's G_0 size and r with its label (they gave the first run's for all), the
    NEES note says which verdict is whose, and both scenarios' texts are shown."""
    import html as html_mod
    import re

    logs = []
    grid16 = ROOT / "scenarios" / "grid16.toml"
    for name, path, sets in (("ex1", EXAMPLES[0], {}), ("g16", grid16, {"network.safety_distance_m": 40.0})):
        d = tmp_path / name
        d.mkdir()
        s = mjtrack.load_scenario(path).with_overrides({"run.duration_s": 3.0, **sets})
        Simulation(s, "kinematic").run([Recorders(d, ("mcap",))])
        logs.append(str(d / "run.mcap"))
    assert main(["analyze", *logs, "--out", str(tmp_path / "an"), "--no-progress"]) == 0
    page = html_mod.unescape((tmp_path / "an" / "report.html").read_text())
    g0 = mjtrack.load_scenario(grid16)
    n16 = len(mjtrack.Simulation(g0, "kinematic").build().header.initial_i)
    assert re.search(rf"G_0 has 6 \(paper_example1 [^)]*\), {n16} \(grid16 [^)]*\)", page), page
    assert re.search(r"r = 50 m \(paper_example1 [^)]*\), 40 m \(grid16", page)
    assert page.count("<h2>Scenario (") == 2 and "safety_distance_m = 40.0" in page
    assert re.search(r"Here paper_example1 [^:]*: n/a; grid16 [^:]*: n/a", page)  # (3 s: no NEES after 10 s)
