"""Fidelity studies: ``mjtrack fidelity --grid/--seeds`` on the sweep engine.

The single comparison (fidelity.json, fidelity.png) is tested in test_mujoco.py.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import sys
import tomllib

import numpy as np
import pytest
from conftest import EXAMPLES

from mjtrack.cli import main
from mjtrack.experiments.fidelity import STUDY_METRICS
from mjtrack.experiments.sweep import run_seed
from mjtrack.sim.scenario import parse_scenario

EX1 = str(EXAMPLES[0])
TAU = "mujoco.speed_servo_tau_s"
GRID = [EX1, "--grid", f"{TAU}=0.02,0.5", "--seeds", "2", "--duration", "12", "--no-progress"]  # 0.02 s: the default


def read_csv(path):
    """study.csv's rows with the stdlib reader: numbers as floats, True/False as bools."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))

    def value(k, v):
        if k in ("status", "error", "repeat"):
            return v
        return {"True": True, "False": False}.get(v, None) if v in ("True", "False") else float(v)

    return [{k: value(k, v) for k, v in r.items()} for r in rows]


def same(a, b) -> bool:
    """Equal, NaN (or JSON's null for it) equal to itself."""
    if a is None or b is None or (isinstance(a, float) and math.isnan(a)):
        return (a is None or math.isnan(a)) and (b is None or math.isnan(b))
    return a == b


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    assert main(["fidelity", *GRID, "--out", str(out)]) == 0
    return out


def test_study_writes_one_row_per_point_and_seed(study):
    rows = read_csv(study / "study.csv")
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    assert list(rows[0])[:4] == ["point", TAU, "seed_index", "seed"] and set(STUDY_METRICS) <= set(rows[0])
    assert [r[TAU] for r in rows] == [0.02, 0.02, 0.5, 0.5]
    assert [int(r["seed"]) for r in rows] == [run_seed(1, i) for i in (0, 1)] * 2  # paired seeds, as in sweep
    for r in rows:
        assert math.isnan(r["position_divergence_60s_m"])  # 12 s runs: no value at 60 s
        assert r["closed_loop_mujoco_initial_links_kept"] is True
        assert r["repeat"].startswith(f"mjtrack fidelity {EX1} --set {TAU}=")
    # A slow speed servo: the MuJoCo plant departs further from Eq. (10) on every seed.
    stiff, soft = rows[:2], rows[2:]
    for a, b in zip(stiff, soft):
        assert b["speed_rms_error_mps"] > 5 * a["speed_rms_error_mps"]
        assert b["position_divergence_10s_m"] > 5 * a["position_divergence_10s_m"]
        assert b["closed_loop_kinematic_mean_error_after_10s_m"] == a["closed_loop_kinematic_mean_error_after_10s_m"]


def test_study_json_aggregates_the_rows_and_says_what_made_them(study):
    rows = read_csv(study / "study.csv")
    meta = json.loads((study / "study.json").read_text())
    assert meta["scenario"] == "paper_example1" and meta["scenario_file"] == EX1
    assert meta["seeds"] == 2 and meta["duration_s"] == 12.0 and meta["grid"] == [[TAU, [0.02, 0.5]]]
    assert meta["seed_of_index"] == [run_seed(1, 0), run_seed(1, 1)] and meta["version_mujoco"]
    assert meta["runs"] == 4 and meta["failed"] == 0 and len(meta["points"]) == 2
    for j, p in enumerate(meta["points"]):
        assert p["params"] == {TAU: [0.02, 0.5][j]} and p["runs"] == 2 and p["duration_s"] == 12.0
        for m in ("speed_rms_error_mps", "heading_rms_error_rad", "closed_loop_mujoco_min_pair_distance_m"):
            v = [r[m] for r in rows if r["point"] == j]
            q = p["metrics"][m]
            assert q["median"] == pytest.approx(np.median(v)) and q["q10"] <= q["median"] <= q["q90"]
        assert p["metrics"]["position_divergence_60s_m"]["median"] is None  # NaN in JSON
        assert p["metrics"]["closed_loop_mujoco_initial_links_kept"]["mean"] == 1.0
    from PIL import Image

    img = Image.open(study / "study.png")
    assert img.size[0] > 1000 and np.asarray(img.convert("L"), float).std() > 10
    assert not list(study.glob("*.partial"))


def test_the_base_row_equals_a_plain_fidelity_run(study, tmp_path):
    """The grid point that is the base scenario is the single comparison with that seed."""
    seed = run_seed(1, 0)
    assert (
        main(["fidelity", EX1, "--seed", str(seed), "--duration", "12", "--no-progress", "--out", str(tmp_path)]) == 0
    )
    plain = json.loads((tmp_path / "fidelity.json").read_text())
    row = next(r for r in read_csv(study / "study.csv") if r[TAU] == 0.02 and r["seed_index"] == 0)
    assert plain["seed"] == seed
    # what ran, in the file itself: its scenario text loads as the scenario that ran
    ran = parse_scenario(tomllib.loads(plain["scenario_toml"]))
    assert plain["sets"] == [] and ran.run.seed == seed and ran.run.duration_s == 12.0
    for m in STUDY_METRICS:
        assert same(row[m], plain[m]), m


def test_the_open_loop_takes_the_seed_s_wind_spread_and_layout():
    """A study's seed reaches the open loop's plants as it reaches the closed
    loop: the turbulence, the mass spread and a random layout of seed s, so a
    row (the scenario with ``seed=s``) equals its repeat command (the scenario
    with ``run.seed = s``). They used the scenario file's seed, so every seed
    of a study shared one wind field and one airframe draw."""
    from mjtrack.experiments.fidelity import open_loop
    from mjtrack.sim.scenario import load_scenario

    windy = load_scenario(EXAMPLES[0].parent / "windy_example1.toml").with_overrides(
        {"run.duration_s": 3.0, "mujoco.mass_spread": 0.2}
    )
    row, other = open_loop(windy, seed=22), open_loop(windy, seed=23)
    repeat = open_loop(windy.with_overrides({"run.seed": 22}))
    for m, v in row["metrics"].items():
        assert same(v, repeat["metrics"][m]), m
    assert row["metrics"]["speed_rms_error_mps"] != other["metrics"]["speed_rms_error_mps"]
    spread = load_scenario(EXAMPLES[0].parent / "team_size_random.toml").without_sweep()
    spread = spread.with_overrides({"run.duration_s": 1.0, "uavs.random.count": 4})
    a, b = open_loop(spread, seed=7), open_loop(spread.with_overrides({"run.seed": 7}))
    np.testing.assert_array_equal(a["runs"]["mujoco"]["q"][0], b["runs"]["mujoco"]["q"][0])
    np.testing.assert_array_equal(a["runs"]["mujoco"]["q"][0], a["runs"]["kinematic"]["q"][0])


def test_the_open_loop_replays_the_commands_as_applied_late():
    """With control.command_delay_ticks the closed loop applies each command d
    ticks late (a = w = 0 before the first): the open loop replays them so, and
    its kinematic run is the closed-loop kinematic run to the bit. (It replayed
    them on time: the delay was invisible to the open-loop metrics.)"""
    import mjtrack
    from mjtrack.experiments.fidelity import open_loop

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides({"control.command_delay_ticks": 5, "run.duration_s": 6.0})
    ol = open_loop(s)
    closed = mjtrack.run(s, plant="kinematic")
    np.testing.assert_array_equal(ol["runs"]["kinematic"]["q"][:-1], np.array([tk.q for tk in closed.ticks]))
    assert not ol["commands"]["a"][:5].any() and not ol["commands"]["w"][:5].any()


def test_turbulence_is_not_judged_as_the_airframe_breaking_its_acceleration_limit():
    """A gust changes the airspeed with no thrust: in turbulence the realised rate
    of airspeed exceeds a_max for the servo airframe, which obeys its limit, so the
    acceleration limit is left out of meets_goal there (and said), not failed."""
    import mjtrack
    from mjtrack.experiments.fidelity import fidelity_report

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides({"run.duration_s": 6.0, "wind.turbulence": "dryden"})
    out, _ = fidelity_report(s)
    assert out["accel_limit_judged"] is False and out["accel_limit_ratio"] > 1.02  # (the gusts)
    assert out["meets_goal"] is True and out["turn_rate_limit_ratio"] <= 1.02
    still, _ = fidelity_report(s.with_overrides({"wind.turbulence": "none"}))
    assert still["accel_limit_judged"] is True and still["meets_goal"] is True


def test_rerunning_skips_finished_runs(study, tmp_path, capsys):
    out = tmp_path / "again"
    shutil.copytree(study, out)
    first = (out / "study.csv").read_text()
    (out / "runs" / "g001-fidelity-s0001.json").unlink()
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    capsys.readouterr()
    assert main(["fidelity", *GRID, "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "(1 run now in" in said and "3 already done" in said
    assert {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir() if p.name in stamps} == stamps
    again = (out / "study.csv").read_text()
    assert again == first  # the re-run job is the same job


def test_resume_message_and_a_different_study_is_refused(study, tmp_path, capsys):
    out = tmp_path / "same"
    shutil.copytree(study, out)
    capsys.readouterr()
    assert main(["fidelity", *GRID, "--out", str(out)]) == 0
    assert "(0 run now in 0.0 s with engine local, 4 already done)" in capsys.readouterr().out
    assert main(["fidelity", *GRID[:-1], "--seeds", "3", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds a different sweep" in err[0]


def test_seeds_without_grid_is_a_study_of_the_base_scenario(tmp_path):
    assert main(["fidelity", EX1, "--seeds", "2", "--duration", "3", "--no-progress", "--out", str(tmp_path)]) == 0
    rows = read_csv(tmp_path / "study.csv")
    assert len(rows) == 2 and [r["seed_index"] for r in rows] == [0, 1]
    assert not (tmp_path / "fidelity.json").exists() and (tmp_path / "study.png").exists()


def test_a_failed_job_is_a_row_and_exit_1(tmp_path, monkeypatch, capsys):
    import mjtrack.experiments.fidelity as fid

    real = fid.study_metrics

    def flaky(s, seed):
        if s.mujoco.speed_servo_tau_s == 0.5:
            raise RuntimeError("simulated failure")
        return real(s, seed)

    monkeypatch.setattr(fid, "study_metrics", flaky)
    args = ["fidelity", EX1, "--grid", f"{TAU}=0.02,0.5", "--duration", "2", "--engine", "serial", "--no-progress"]
    assert main([*args, "--out", str(tmp_path)]) == 1
    assert "failed g001-fidelity-s0000" in capsys.readouterr().out
    rows = read_csv(tmp_path / "study.csv")
    assert [r["status"] for r in rows] == ["ok", "failed"] and "simulated failure" in rows[1]["error"]
    assert math.isnan(rows[1]["speed_rms_error_mps"])
    meta = json.loads((tmp_path / "study.json").read_text())
    assert meta["failed"] == 1 and meta["points"][1]["metrics"]["speed_rms_error_mps"]["median"] is None


def test_a_lost_worker_is_a_row_too(tmp_path, monkeypatch):
    """A worker that dies (here: exits) leaves rows that say so, with their grid values."""
    import os

    import mjtrack.experiments.fidelity as fid

    monkeypatch.setattr(fid, "study_metrics", lambda s, seed: os._exit(3))  # in the forked workers
    args = ["fidelity", EX1, "--grid", f"{TAU}=0.02,0.5", "--duration", "2", "--workers", "2", "--no-progress"]
    assert main([*args, "--out", str(tmp_path)]) == 1
    rows = read_csv(tmp_path / "study.csv")
    assert [r[TAU] for r in rows] == [0.02, 0.5] and all("worker lost" in r["error"] for r in rows)
    assert all(r["repeat"] == "" for r in rows)


@pytest.mark.parametrize(
    "args, says",
    [
        (["--grid", "nope.key=1,2"], "nope: unknown key"),
        (["--grid", "wind.speed_mps=-1,4"], "wind.speed_mps"),
        (["--grid", "wind.speed_mps=abc"], "wind.speed_mps"),
        (["--grid", "wind.speed_mps"], "expected KEY=V1,V2"),
        (["--grid", "wind.speed_mps=1", "--grid", "wind.speed_mps=2"], "given twice"),
        (["--seeds", "0"], "--seeds: must be >= 1"),
        (["--seeds", "2", "--engine", "nope"], "--engine: unknown engine"),
        (["--seeds", "2", "--workers", "0"], "--workers: must be >= 1"),
        (["--seeds", "x"], "--seeds"),
    ],
)
def test_bad_inputs_are_one_line(args, says, tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["fidelity", EX1, *args, "--duration", "2", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: ") and says in err[0], err
    assert not out.exists() or not list(out.glob("study.*"))


def test_ray_missing_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray: ImportError
    from mjtrack.progress import active

    rc = main(["fidelity", EX1, "--seeds", "2", "--duration", "2", "--engine", "ray", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "Ray is not installed" in err[0], err
    assert not list(tmp_path.glob("study.*")) and active() is None  # the progress display closed too


def test_progress_counts_comparisons(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MJTRACK_PROGRESS", "bar")
    args = ["fidelity", EX1, "--grid", f"{TAU}=0.02,0.5", "--duration", "2", "--engine", "serial"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    frames = capsys.readouterr().err.split("\r")
    assert "fidelity paper_example1" in frames[-1] and "2/2 comparisons (2 ok, 0 failed)" in frames[-1], frames[-1]
    assert "100%" in frames[-1]


def test_a_missing_scenario_is_one_line(tmp_path, capsys):
    rc = main(["fidelity", str(tmp_path / "nope.toml"), "--grid", "wind.speed_mps=0,4", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == [f"error: {tmp_path / 'nope.toml'}: no such file"]
    assert not (tmp_path / "o").exists()


def test_a_wind_grid_runs(tmp_path):
    """The wind keys are grid keys like any other (what they do is the plant's, tested there)."""
    args = ["fidelity", EX1, "--grid", "wind.speed_mps=0,8", "--seeds", "2", "--duration", "2", "--no-progress"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    rows = read_csv(tmp_path / "study.csv")
    assert [r["wind.speed_mps"] for r in rows] == [0, 0, 8, 8]


def test_two_keys_one_of_words(tmp_path):
    """A key with words for values (x: one position per value) crossed with a numeric one (a line each)."""
    grid = ["--grid", "mujoco.airframe=servo,bank_to_turn", "--grid", "control.command_delay_ticks=0,3"]
    assert main(["fidelity", EX1, *grid, "--duration", "2", "--no-progress", "--out", str(tmp_path)]) == 0
    with open(tmp_path / "study.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    got = [(r["mujoco.airframe"], r["control.command_delay_ticks"]) for r in rows]
    assert got == [("servo", "0"), ("servo", "3"), ("bank_to_turn", "0"), ("bank_to_turn", "3")]
    meta = json.loads((tmp_path / "study.json").read_text())
    assert [p["params"] for p in meta["points"]][1] == {"mujoco.airframe": "servo", "control.command_delay_ticks": 3}
    assert (tmp_path / "study.png").stat().st_size > 20_000


@pytest.mark.slow
def test_the_acceptance_wind_grid_has_16_rows(tmp_path):
    args = ["fidelity", EX1, "--grid", "wind.speed_mps=0,4,8,12", "--seeds", "4", "--duration", "11", "--no-progress"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    rows = read_csv(tmp_path / "study.csv")
    assert len(rows) == 16 and all(r["status"] == "ok" for r in rows)
    assert len(json.loads((tmp_path / "study.json").read_text())["points"]) == 4


@pytest.mark.slow
@pytest.mark.ray
def test_ray_gives_the_same_rows(study, tmp_path):
    import ray

    try:
        assert main(["fidelity", *GRID, "--engine", "ray", "--workers", "2", "--out", str(tmp_path)]) == 0
    finally:
        ray.shutdown()
    for a, b in zip(read_csv(tmp_path / "study.csv"), read_csv(study / "study.csv"), strict=True):
        assert all(same(a[k], b[k]) for k in a), (a, b)


def test_an_empty_panel_says_the_runs_were_too_short(tmp_path, monkeypatch):
    """6 s runs have no error after 10 s and no divergence at 10 or 60 s: those
    panels say so (the closed-loop estimation panel said "no finished run")."""
    from matplotlib.figure import Figure

    texts: list[str] = []
    real = Figure.savefig

    def keep(self, *a, **k):
        texts.extend(t.get_text() for ax in self.axes for t in ax.texts)
        return real(self, *a, **k)

    monkeypatch.setattr(Figure, "savefig", keep)
    assert main(["fidelity", EX1, "--seeds", "2", "--duration", "6", "--no-progress", "--out", str(tmp_path)]) == 0
    empty = sorted(t for t in texts if t.startswith("no values"))
    assert empty == ["no values: runs shorter than 10 s"] * 2 + ["no values: runs shorter than 60 s"], empty


def test_a_study_without_duration_records_what_its_points_ran():
    """study.json's duration_s is the command line's (null without --duration);
    each point says how long its runs were (it was nowhere)."""
    from mjtrack.experiments.fidelity import study_aggregates
    from mjtrack.experiments.sweep import Sweep, parse_grid
    from mjtrack.sim.scenario import load_scenario

    s = load_scenario(EXAMPLES[0])
    sw = Sweep(s, 1, parse_grid(["run.duration_s=5,7"]), kind="fidelity")
    assert sw.key()["duration_s"] is None
    assert [p["duration_s"] for p in study_aggregates([], sw)] == [5.0, 7.0]
    assert study_aggregates([], Sweep(s, 1, kind="fidelity"))[0]["duration_s"] == s.run.duration_s


def test_a_single_comparison_into_a_study_directory_is_refused(tmp_path, capsys):
    """fidelity.json and fidelity.png beside a study's tables read as one of its
    rows; refused in one line before anything runs."""
    (tmp_path / "sweep.json").write_text("{}")
    assert main(["fidelity", str(EXAMPLES[0]), "--duration", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a study or sweep (sweep.json)" in err, err
    assert not (tmp_path / "fidelity.json").exists()


def test_a_warning_is_printed_once_a_command(tmp_path, capsys):
    """fidelity runs the scenario several times; a fault the runs end before is
    one warning line, not one per run."""
    from mjtrack.cli import main

    args = ["fidelity", str(EXAMPLES[0]), "--duration", "2", "--out", str(tmp_path), "--no-progress"]
    assert main([*args, "--set", "faults.uav_failures=[{uav = 1, t_s = 5.0}]"]) == 0
    err = capsys.readouterr().err
    assert err.count("faults.uav_failures.0.t_s: 5 s is at or after the run's end") == 1, err
