"""Sweeps: engines agree, failures are contained, resume, repeatability."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest
from conftest import EXAMPLES

import mjtrack
from mjtrack.cli import main
from mjtrack.experiments.sweep import Sweep, parse_grid, run_seed, run_sweep
from mjtrack.sim import Simulation
from mjtrack.sim.scenario import ScenarioError

VOLATILE = ["run_wall_s", "worker_pid", "wall_time_s", "real_time_factor", "kernel_compile_s"]


def small_sweep(seeds=3):
    s = mjtrack.load_scenario(EXAMPLES[0])
    return Sweep(s, seeds, parse_grid(["estimation.consensus_gain=0,0.5"]), ["kinematic"], duration_s=12.0)


def rows_of(res):
    return res["rows"].drop(columns=VOLATILE).sort_values("run_id").reset_index(drop=True)


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return out, run_sweep(small_sweep(), out, engine="serial", progress=False)


@pytest.mark.slow
@pytest.mark.ray
def test_serial_local_and_ray_rows_identical(serial, tmp_path):
    _, ser = serial
    loc = run_sweep(small_sweep(), tmp_path / "local", engine="local", workers=2, progress=False)
    assert loc["failed"] == 0 and len(loc["rows"]) == 6
    pd.testing.assert_frame_equal(rows_of(ser), rows_of(loc))
    # really ran in worker processes (which of the two pool workers takes which run is up to
    # the scheduler: short runs can all go to the first one started)
    assert not (loc["rows"]["worker_pid"] == os.getpid()).any() and 1 <= loc["rows"]["worker_pid"].nunique() <= 2
    import ray

    try:
        ray_res = run_sweep(small_sweep(), tmp_path / "ray", engine="ray", workers=2, progress=False)
    finally:
        ray.shutdown()
    pd.testing.assert_frame_equal(rows_of(ser), rows_of(ray_res))


def test_tables_and_figures(serial):
    out, res = serial
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 6 and set(df["status"]) == {"ok"}
    assert {
        "param.estimation.consensus_gain",
        "seed",
        "mean_error_after_10s_m",
        "claim.links_kept",
        "run_wall_s",
        "repeat",
    } <= set(df.columns)
    agg = pd.read_csv(out / "aggregate.csv")
    assert list(agg["param.estimation.consensus_gain"]) == [0.0, 0.5]
    assert (agg["runs"] == 3).all() and (agg["claim.links_kept.fraction"] == 1.0).all()
    g = df.groupby("param.estimation.consensus_gain")["mean_error_after_10s_m"]
    np.testing.assert_allclose(agg["mean_error_after_10s_m.mean"], g.mean().to_numpy())
    # Consensus helps: the filter with eps = 0.5 beats isolated filters on the same seeds.
    assert agg["mean_error_after_10s_m.mean"][1] < agg["mean_error_after_10s_m.mean"][0]
    from PIL import Image

    sha = mjtrack.load_scenario(EXAMPLES[0]).sha256()
    for f in ("error_bands.png", "boxplots.png"):
        px = np.asarray(Image.open(out / f).convert("L"), float)
        assert px.std() > 10, f
        about = Image.open(out / f).text["Description"]  # (what produced it, in the file itself)
        assert about.startswith(f"paper_example1 (scenario sha256 {sha}), a sweep: estimation.consensus_gain = 0, 0.5")
        assert "3 seeds from 1" in about and "mjtrack " in about
    assert df["scenario_sha256"].nunique() == len(df)  # (each row says what its run ran: grid point and seed)


def test_a_run_repeats_alone(serial):
    _, res = serial
    row = res["rows"].iloc[4]
    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"estimation.consensus_gain": row["param.estimation.consensus_gain"]}
    )
    alone = Simulation(s, "kinematic", seed=int(row["seed"]), duration_s=12.0).run()
    assert alone["mean_error_after_10s_m"] == row["mean_error_after_10s_m"]
    assert alone["min_pair_distance_m"] == row["min_pair_distance_m"]
    assert f"--seed {row['seed']}" in row["repeat"] and "--set estimation.consensus_gain=" in row["repeat"]
    assert row["seed"] == run_seed(s.run.seed, int(row["seed_index"]))


def test_a_repeat_asks_for_allow_large_only_where_the_run_alone_needs_it(monkeypatch):
    """A sweep of many small runs needs --allow-large, each run alone does not: the
    row's repeat command has the flag only where that run alone would be refused."""
    from mjtrack.experiments import sweep as S

    monkeypatch.setattr(S, "_run_metrics", lambda s, spec: {})  # (not the runs themselves)
    rows = {}
    for duration in (12.0, 3e6):  # 3e6 s: weeks of simulated time, refused alone without the flag
        sw = Sweep(mjtrack.load_scenario(EXAMPLES[0]), seeds=1, plants=("kinematic",), duration_s=duration)
        rows[duration] = S.run_one(sw.specs()[0])
    assert rows[12.0]["status"] == "ok" and "--allow-large" not in rows[12.0]["repeat"]
    assert rows[3e6]["repeat"].endswith(" --duration 3000000 --allow-large"), rows[3e6]["repeat"]


def test_failing_run_is_reported_and_others_complete(tmp_path, monkeypatch):
    bad_seed = run_seed(1, 1)
    real = Simulation.run

    def flaky(self, *a, **k):
        if self.seed == bad_seed:
            raise FloatingPointError("diverged (injected)")
        return real(self, *a, **k)

    monkeypatch.setattr(Simulation, "run", flaky)  # forked pool workers inherit it
    res = run_sweep(small_sweep(), tmp_path, engine="local", workers=2, progress=False)
    rows = res["rows"]
    bad = rows[rows["status"] == "failed"]
    assert res["failed"] == 2 and set(bad["seed"]) == {bad_seed}
    assert bad["error"].str.contains("FloatingPointError: diverged").all()
    assert (rows[rows["status"] == "ok"]["seed"] != bad_seed).all() and (rows["status"] == "ok").sum() == 4


def test_resume_skips_finished_runs(tmp_path):
    first = run_sweep(small_sweep(2), tmp_path, engine="serial", progress=False)
    assert (first["done"], first["skipped"]) == (4, 0)
    again = run_sweep(small_sweep(2), tmp_path, engine="serial", progress=False)
    assert (again["done"], again["skipped"]) == (0, 4)
    victim = sorted((tmp_path / "runs").glob("*.json"))[1]
    victim.unlink()
    (tmp_path / "runs" / "g000-kinematic-s0000.json").write_text("{truncated")  # a corrupt leftover reruns
    third = run_sweep(small_sweep(2), tmp_path, engine="serial", progress=False)
    assert (third["done"], third["skipped"]) == (2, 2)
    pd.testing.assert_frame_equal(rows_of(first), rows_of(third))
    assert not list(tmp_path.rglob("*.partial"))
    with pytest.raises(ScenarioError, match="different sweep"):
        run_sweep(small_sweep(3), tmp_path, engine="serial", progress=False)
    # --duration equal to the scenario's own is the same sweep as none: it resumes (it was refused)
    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides({"run.duration_s": 12.0})
    grid = parse_grid(["estimation.consensus_gain=0,0.5"])
    out = tmp_path / "own"
    run_sweep(Sweep(s, 1, grid, ["kinematic"]), out, engine="serial", progress=False)
    same = run_sweep(Sweep(s, 1, grid, ["kinematic"], duration_s=12.0), out, engine="serial", progress=False)
    assert (same["done"], same["skipped"]) == (0, 2)


def test_grid_values_may_be_lists():
    """--grid splits at the commas outside brackets and quotes: list values sweep too."""
    grid = parse_grid(["control.accel_limits_mps2=[-5,5],[-3, 3]", 'estimation.shadow=["local","icf"],[]', "a.b=1,2"])
    assert grid == [
        ("control.accel_limits_mps2", [[-5, 5], [-3, 3]]),
        ("estimation.shadow", [["local", "icf"], []]),
        ("a.b", [1, 2]),
    ]
    sw = Sweep(mjtrack.load_scenario(EXAMPLES[0]), 1, grid[:1], ["kinematic"])
    assert [s.control.accel_limits_mps2 for s in sw.point_scenarios] == [(-5.0, 5.0), (-3.0, 3.0)]
    for bad, why in (("a.b=1],2", "a closing bracket without its opening one"), ("a.b=[1,2", "is not closed")):
        with pytest.raises(ScenarioError, match=why):
            parse_grid([bad])


def test_a_variants_unquoted_dotted_keys_set_one_key_each(tmp_path):
    """``set = { control.safety = "lookahead" }`` (TOML: a nested table) sets that
    key alone; it replaced the whole [control] (control.b back to its default),
    and ``{ run.seed = 3 }`` got past the refusal of run.seed."""
    text = EXAMPLES[0].read_text().replace("[control]\n", "[control]\nb = 1.5\n")
    assert "b = 1.5" in text
    text += '\n[sweep]\nseeds = 1\n[[sweep.variants]]\nname = "safe"\nset = { control.safety = "lookahead" }\n'
    f = tmp_path / "recipe.toml"
    f.write_text(text)
    sw = Sweep.from_recipe(mjtrack.load_scenario(f))
    (point,) = sw.point_scenarios
    assert point.control.safety == "lookahead" and point.control.b == 1.5
    f.write_text(text.replace('control.safety = "lookahead"', "run.seed = 3"))
    with pytest.raises(ScenarioError, match="variant safe: run.seed: each run's seed comes from --seeds"):
        Sweep.from_recipe(mjtrack.load_scenario(f))


def test_bad_grid_is_one_line_before_running(tmp_path, capsys):
    with pytest.raises(ScenarioError, match="estimation.consensus_gain"):
        Sweep(mjtrack.load_scenario(EXAMPLES[0]), 2, parse_grid(["estimation.consensus_gain=0,-1"]))
    rc = main(["sweep", str(EXAMPLES[0]), "--seeds", "2", "--grid", "network.nope=1,2", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "network.nope" in err
    assert not (tmp_path / "runs").exists()


def test_a_grid_point_or_plant_given_twice_is_refused(tmp_path, capsys):
    """Two alike would share run ids: one file, counted twice in the tables. And
    what the sweep sets itself (no plant, each run's seed and, with --duration,
    its duration) is refused: grid values that never ran would sit in the tables."""
    base = ["sweep", str(EXAMPLES[0]), "--seeds", "1", "--duration", "2", "--out", str(tmp_path / "s")]
    for extra, words in (
        (["--plant", "kinematic,kinematic"], "--plant: kinematic is given twice"),
        (["--plant", ","], "--plant: no plant given"),
        (["--grid", "run.seed=1,2"], "grid: run.seed: each run's seed comes from --seeds"),
        (
            ["--grid", "run.duration_s=3,4"],
            "grid: run.duration_s: --duration (sweep.duration_s) sets every run's duration: drop it to sweep the "
            "durations",
        ),
        (["--grid", "comms.packet_loss=0.5,0.5"], "--grid: comms.packet_loss: the value 0.5 is given twice"),
        (["--grid", "comms.packet_loss=0,1.5"], "(at the grid point comms.packet_loss=1.5)"),
        # a value a later layer replaces would be recorded as if it ran
        (["--grid", "sweep.seeds=1,2"], "grid: sweep.seeds: the [sweep] recipe is read once"),
        (["--grid", "control.b=0.5,1", "--set", "control.b=2"], "--set: control.b: the sweep's grid sets control.b"),
        (
            ["--grid", "control={b=0.5},{b=1}", "--set", "control.b=2"],
            "--set: control.b: the sweep's grid sets control ",
        ),
    ):
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, err
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_stopped_sweep_stops_writes_its_tables_and_resumes(tmp_path, sig):
    """The signal to the whole process group, as Ctrl-C and ``timeout`` send it:
    the pool's workers leave stopping to the parent (one killed in the middle of
    the pool's bookkeeping used to leave the sweep hanging), which stops them,
    writes the tables of the runs done, says how many in one line and exits
    128 + the signal; the same command then runs the rest."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "mjtrack", "sweep", str(EXAMPLES[0]), "--seeds", "8", "--duration", "300",
           "--plant", "kinematic", "--out", str(out), "--no-progress"]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and not list((out / "runs").glob("*.json")):
        time.sleep(0.1)
    os.killpg(p.pid, getattr(signal, sig))
    _, err = p.communicate(timeout=60)
    num = getattr(signal, sig)
    assert p.returncode == 128 + num, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {sig}: stopped with ") and "of 8 runs done" in lines[0]
    with pytest.raises(ProcessLookupError):  # no worker left behind
        os.killpg(p.pid, 0)
    done = int(lines[0].split("stopped with ")[1].split()[0])
    assert 1 <= done < 8 and len(pd.read_csv(out / "results.csv")) == done == len(list((out / "runs").glob("*")))
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and f"{8 - done} run now" in again.stdout, again.stderr
    assert len(pd.read_csv(out / "results.csv")) == 8


def _a_worker_dies(spec):
    """run_one's stand-in: the first run kills its worker; the others hold theirs,
    then return more than a pipe holds (64 KiB), which nobody reads once the pool is broken."""
    import time

    if spec.seed_index == 0:
        os._exit(1)
    time.sleep(2.0)
    return {**spec.identity(), "status": "failed", "error": "x" * 200_000}


def test_a_worker_that_dies_does_not_hang_the_sweep(tmp_path, monkeypatch):
    """The pool stops its other workers with SIGTERM, which they ignore (a group's
    signal is the parent's to act on): the sweep kills them itself."""
    import time

    from mjtrack.experiments import sweep as sweep_mod

    monkeypatch.setattr(sweep_mod, "run_one", _a_worker_dies)
    t0 = time.perf_counter()
    res = run_sweep(small_sweep(3), tmp_path, engine="local", workers=2, progress=False)
    assert time.perf_counter() - t0 < 30
    lost = res["rows"][res["rows"]["status"] == "failed"]
    assert len(lost) >= 1 and lost["error"].str.startswith("worker lost").all()


def test_cli_sweep(tmp_path, capsys):
    rc = main(
        [
            "sweep",
            str(EXAMPLES[0]),
            "--seeds",
            "2",
            "--plant",
            "kinematic",
            "--duration",
            "11",
            "--grid",
            "control.b=0,1",
            "--out",
            str(tmp_path),
            "--workers",
            "2",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0 and "4 runs" in out and "0 failed" in out
    key = json.loads((tmp_path / "sweep.json").read_text())
    assert key["grid"] == [["control.b", [0, 1]]] and key["seeds"] == 2
    assert key["versions"]["mjtrack"] == mjtrack.__version__  # what started it; and each run's row:
    rows = pd.read_parquet(tmp_path / "results.parquet")
    assert (rows["version_mjtrack"] == mjtrack.__version__).all() and "version_numpy" in rows


RECIPE = """
[sweep]
seeds = 2
plants = ["kinematic"]
duration_s = 4.0
grid = { "network.safety_distance_m" = [40.0, 50.0] }

[[sweep.variants]]
name = "paper"

[[sweep.variants]]
name = "flocking"
set = { "control.method" = "flocking" }
"""


def test_a_recipe_in_the_scenario_is_the_sweep(tmp_path, capsys):
    import shlex

    path = tmp_path / "recipe.toml"
    path.write_text(EXAMPLES[0].read_text() + RECIPE)
    assert mjtrack.load_scenario(path).sweep is not None  # and `mjtrack run` ignores it:
    assert main(["run", str(path), "--plant", "kinematic", "--duration", "1", "--out", str(tmp_path / "one")]) == 0
    out = tmp_path / "sweep"
    assert main(["sweep", str(path), "--out", str(out), "--no-progress", "--engine", "serial"]) == 0
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 8 and set(df["status"]) == {"ok"} and set(df["plant"]) == {"kinematic"}
    assert sorted(df.groupby(["variant", "param.network.safety_distance_m"]).size()) == [2, 2, 2, 2]
    agg = pd.read_csv(out / "aggregate.csv")
    assert list(agg["variant"]) == ["paper", "paper", "flocking", "flocking"]
    assert "claim.links_kept.fraction" in agg
    from PIL import Image

    px = np.asarray(Image.open(out / "claims.png").convert("L"), float)
    assert px.std() > 10
    # each row repeats alone, the variant's overrides included
    row = df[(df["variant"] == "flocking") & (df["seed_index"] == 1)].iloc[0]
    assert "--set control.method=flocking" in row["repeat"] and "--duration 4" in row["repeat"]
    capsys.readouterr()
    again = tmp_path / "again"
    assert main([*shlex.split(row["repeat"])[1:], "--out", str(again), "--no-mcap", "--no-rerun"]) == 0
    alone = json.loads((again / "summary.json").read_text())
    assert (alone["controller"], alone["safety"], row["controller"]) == ("flocking", "none", "flocking")
    assert alone["min_pair_distance_m"] == row["min_pair_distance_m"]
    assert alone["final_mean_error_m"] == row["final_mean_error_m"]
    # the command line replaces the recipe's parts
    out2 = tmp_path / "sweep2"
    args = ["sweep", str(path), "--out", str(out2), "--no-progress", "--engine", "serial", "--seeds", "1"]
    assert main([*args, "--grid", "network.safety_distance_m=45"]) == 0
    df2 = pd.read_parquet(out2 / "results.parquet")
    assert len(df2) == 2 and set(df2["param.network.safety_distance_m"]) == {45}


def test_a_variants_key_that_the_grid_sets_is_refused(tmp_path, capsys):
    """team_size_grid with --grid control.method=paper: its "flocking" rows were
    paper runs, labelled flocking."""
    from conftest import ROOT

    recipe = ROOT / "scenarios" / "team_size_grid.toml"
    assert main(["sweep", str(recipe), "--grid", "control.method=paper", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "variant flocking: control.method: the grid sets control.method" in err, err
    assert not (tmp_path / "o").exists()
    s = mjtrack.load_scenario(recipe)  # a table above the variant's key replaces it too
    with pytest.raises(ScenarioError, match="variant flocking: control.method: the grid sets control"):
        Sweep.from_recipe(s, grid=[("control", [{}])])
    # a --set that some variants replace applies to the others' runs, each row saying which (it was refused);
    # one that every variant replaces is refused
    sw = Sweep.from_recipe(s, grid=[("uavs.grid.count", [4])], sets=["control.safety=lookahead"])
    over = {name: o for (name, _), o in zip(sw.points, sw.overrides)}
    assert sw.sets == {"control.safety": "lookahead"} and over["paper + lookahead"]["control.safety"] == "lookahead"
    assert {sp.variant: sp.overrides.get("control.safety") for sp in sw.specs()} == {
        "paper": "lookahead", "flocking": "lookahead", "paper + lookahead": "lookahead", "paper + cbf": "cbf"
    }  # fmt: skip
    sw2 = Sweep.from_recipe(s, grid=[("uavs.grid.count", [4])], sets=["control.method=paper"])
    assert {sp.variant: sp.overrides["control.method"] for sp in sw2.specs()} == {
        "paper": "paper", "flocking": "flocking", "paper + lookahead": "paper", "paper + cbf": "paper"
    }  # fmt: skip
    with pytest.raises(ScenarioError, match="control.b: every variant of the sweep sets it"):
        Sweep(s, 1, [], variants=[("a", {"control.b": 1.0}), ("b", {"control.b": 2.0})], sets=["control.b=3"])
    # a key below a variant's table refines it: allowed
    wide = {"count": 2, "spacing_m": 300.0, "centre_m": [0.0, 0.0]}
    sw = Sweep(s, 1, [("uavs.grid.count", [4])], variants=[("v", {"uavs.grid": wide})])
    assert sw.point_scenarios[0].n_uav == 4 and sw.point_scenarios[0].uavs.grid.spacing_m == 300.0
    # an alternative replaces as a table above does (a --set centre_m dropped by a grid of origin_m: the rows
    # would list both, and their repeat command be refused as giving both)
    with pytest.raises(ScenarioError, match="uavs.grid.centre_m: the sweep's grid sets uavs.grid.origin_m"):
        Sweep(s, 1, [("uavs.grid.origin_m", [[0.0, 0.0]])], sets=["uavs.grid.centre_m=[5000.0, 5000.0]"])
    with pytest.raises(ScenarioError, match="variant v: uavs.grid.count: the grid sets uavs.positions_m"):
        Sweep(s, 1, [("uavs.positions_m", [[[0.0, 0.0], [200.0, 0.0]]])], variants=[("v", {"uavs.grid.count": 4})])


def test_a_damaged_sweep_json_and_a_scenario_named_another_way(tmp_path, capsys, monkeypatch):
    """A sweep.json that is not JSON is one line naming it (it was "internal:
    JSONDecodeError"); the same scenario named by an absolute path or from
    another directory resumes (it was "a different sweep")."""
    out = tmp_path / "o"
    out.mkdir()
    (out / "sweep.json").write_text('{"scen')
    args = ["--seeds", "1", "--duration", "2", "--plant", "kinematic", "--out", str(out), "--no-progress"]
    assert main(["sweep", str(EXAMPLES[0]), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{out / 'sweep.json'}: is not a sweep's record" in err, err
    (out / "sweep.json").unlink()
    monkeypatch.chdir(EXAMPLES[0].parent)
    assert main(["sweep", EXAMPLES[0].name, *args]) == 0
    capsys.readouterr()
    monkeypatch.chdir(tmp_path)
    assert main(["sweep", str(EXAMPLES[0].resolve()), *args]) == 0
    assert "0 run now" in capsys.readouterr().out


def test_the_figures_name_each_variant_and_count_the_runs_judged(tmp_path):
    """team-size-like grids: every curve's and box's label names its variant
    (they were only "count=4 [kinematic]", three alike), and claims.png says
    how many runs judged each point, failed ones left out."""
    from mjtrack.experiments.sweep_figures import _label

    assert _label({"variant": "flocking", "param.uavs.grid.count": 16}, ["param.uavs.grid.count"]) == (
        "flocking, count=16"
    )
    assert _label({"variant": "", "param.a.b": 1}, ["param.a.b"]) == "b=1"
    assert _label({"variant": ""}, []) == "base"
    s = mjtrack.load_scenario(EXAMPLES[0])
    sw = Sweep(
        s, 2, parse_grid(["network.safety_distance_m=40,45"]), ["kinematic"], duration_s=11.0,
        variants=[("paper", {}), ("flocking", {"control.method": "flocking"})],
    )  # fmt: skip
    res = run_sweep(sw, tmp_path, engine="serial", progress=False)
    agg = pd.read_csv(tmp_path / "aggregate.csv")
    assert list(agg["claim.links_kept.judged"]) == [2, 2, 2, 2]
    assert res["failed"] == 0 and (tmp_path / "claims.png").exists() and (tmp_path / "error_bands.png").exists()


def test_a_bad_recipe_is_one_line(tmp_path, capsys):
    path = tmp_path / "recipe.toml"
    path.write_text(EXAMPLES[0].read_text() + RECIPE.replace('"control.method" = "flocking"', '"control.nope" = 1'))
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "control.nope" in err and "\n" not in err
    path.write_text(EXAMPLES[0].read_text() + RECIPE.replace('name = "flocking"', 'name = "paper"'))
    assert main(["sweep", str(path), "--out", str(tmp_path / "o2")]) == 2
    assert "sweep.variants" in capsys.readouterr().err


@pytest.mark.parametrize("name,runs", [("grid16", 240), ("team_size_grid", 800), ("team_size_random", 800)])
def test_shipped_recipes_are_valid_sweeps(name, runs):
    from conftest import ROOT

    s = mjtrack.load_scenario(ROOT / "scenarios" / f"{name}.toml")
    sw = Sweep.from_recipe(s)  # validates every grid point
    assert len(sw.specs()) == runs and set(sw.plants) == {"kinematic", "mujoco"}
    assert all(ps.sweep is None for ps in sw.point_scenarios)  # each run gets the scenario, not the recipe


def test_the_sweeps_own_set_is_in_every_repeat_and_in_sweep_json(tmp_path, capsys):
    """--set given to the sweep itself changes every run: each row's repeat
    command carries it (before the grid's), sweep.json records it, and the
    repeat, run alone, gives the row's numbers to the bit."""
    import shlex

    out = tmp_path / "sweep"
    base = ["sweep", str(EXAMPLES[0]), "--seeds", "1", "--plant", "kinematic", "--duration", "11"]
    args = [*base, "--set", "control.b=2.0", "--set", 'estimation.consensus_normalization="none"', "--set",
            "estimation.consensus_gain=0.2", "--grid", "estimation.method=kcf,local", "--engine", "serial",
            "--no-progress", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    assert json.loads((out / "sweep.json").read_text())["sets"] == {
        "control.b": 2.0,
        "estimation.consensus_normalization": "none",
        "estimation.consensus_gain": 0.2,
    }
    df = pd.read_parquet(out / "results.parquet")
    row = df[df["param.estimation.method"] == "local"].iloc[0]
    assert row["repeat"].index("--set control.b=2.0") < row["repeat"].index("--set estimation.method=local")
    capsys.readouterr()
    again = tmp_path / "again"
    assert main([*shlex.split(row["repeat"])[1:], "--out", str(again), "--no-mcap", "--no-rerun"]) == 0
    alone = json.loads((again / "summary.json").read_text())
    assert alone["min_pair_distance_m"] == row["min_pair_distance_m"]
    assert alone["final_mean_error_m"] == row["final_mean_error_m"]
    # a sweep.json written before it recorded the sets resumes (the scenario's sha256 tells --set apart)
    key = json.loads((out / "sweep.json").read_text())
    del key["sets"]
    (out / "sweep.json").write_text(json.dumps(key))
    capsys.readouterr()
    assert main(args) == 0 and "0 run now" in capsys.readouterr().out
    # the same directory with another --set is another sweep
    capsys.readouterr()
    assert main([a if a != "control.b=2.0" else "control.b=1.0" for a in args]) == 2
    assert "different sweep" in capsys.readouterr().err


def test_a_diverged_filter_still_gets_its_tables_and_figures(tmp_path):
    """A grid point whose filter diverges (errors near 1e260 m, un-normalised
    consensus) is a result, not a crash: a finite standard deviation (pandas'
    overflows to inf for two finite values) and error bands drawn up to a
    ceiling (matplotlib's log ticks failed beyond the largest float)."""
    from PIL import Image

    from mjtrack.experiments.sweep_figures import ERROR_CEILING_M

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides({"estimation.consensus_normalization": "none"})
    sw = Sweep(s, 2, parse_grid(["estimation.consensus_gain=0.5,20"]), ["kinematic"], duration_s=15.0)
    res = run_sweep(sw, tmp_path, engine="serial", progress=False)
    assert res["failed"] == 0
    e = res["rows"].sort_values("run_id")["mean_error_after_10s_m"].to_numpy()
    assert e[:2].max() < 100 and e[2:].min() > 1e200  # (the second point diverged)
    agg = pd.read_csv(tmp_path / "aggregate.csv")
    a, b = e[2:]
    std = agg["mean_error_after_10s_m.std"][1]
    assert np.isfinite(std) and std == pytest.approx(abs(a - b) / np.sqrt(2), rel=1e-12)
    assert agg["mean_error_after_10s_m.std"][0] == pytest.approx(np.std(e[:2], ddof=1), rel=1e-12)
    assert ERROR_CEILING_M < 1e300
    for f in ("error_bands.png", "boxplots.png"):
        px = np.asarray(Image.open(tmp_path / f).convert("L"), float)
        assert px.std() > 10, f


@pytest.mark.parametrize("done", [0, 3, 4])
def test_a_stopped_sweeps_message_promises_only_the_tables_it_wrote(tmp_path, monkeypatch, capsys, done):
    """Stopped before any run finished there are no tables (write_tables has no
    rows): the message says so instead of pointing at them. A signal after the
    last run (while the tables were written) is said too, not dropped with exit 0."""
    import signal

    import mjtrack.experiments.sweep as sweep_mod

    def stopped(*a, **k):
        raise sweep_mod.SweepStopped(signal.SIGTERM, done, 4, failed=1 if done == 4 else 0)

    monkeypatch.setattr(sweep_mod, "run_sweep", stopped)
    args = ["sweep", str(EXAMPLES[0]), "--seeds", "2", "--plant", "kinematic", "--out", str(tmp_path), "--no-progress"]
    assert main(args) == 128 + signal.SIGTERM
    err = capsys.readouterr().err.strip()
    if done == 4:
        assert err == (
            f"error: SIGTERM: came after all 4 runs had finished (1 failed: their rows say why); "
            f"the tables in {tmp_path} are complete"
        )
    elif done:
        assert err.startswith("error: SIGTERM: stopped with 3 of 4 runs done; the tables in") and "\n" not in err
    else:
        assert err == "error: SIGTERM: stopped before any of the 4 runs finished; the same command starts them"


def test_a_ray_address_where_nothing_listens_is_one_line_at_once(tmp_path, capsys):
    """Ray retries a dead address for over 90 s; the sweep says so in one line first."""
    import time

    t0 = time.perf_counter()
    args = ["sweep", str(EXAMPLES[0]), "--seeds", "1", "--plant", "kinematic", "--engine", "ray"]
    assert main([*args, "--address", "127.0.0.1:1", "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --address: 127.0.0.1:1: no Ray cluster answers there (") and "\n" not in err
    assert time.perf_counter() - t0 < 30
    assert not list(tmp_path.iterdir())  # (said before anything is written: not even an empty --out was left)


@pytest.mark.parametrize(
    ("address", "why"),
    [("nope", "expected HOST:PORT, ray://HOST:PORT, auto or local"), ("localhost:abc", "expected HOST:PORT"),
     ("::1:6379", "an IPv6 host goes in brackets"), ("host:70000", "expected HOST:PORT")],
)  # fmt: skip
def test_a_malformed_ray_address_is_a_usage_error(tmp_path, capsys, address, why):
    """Ray's own errors for these were "error: internal: ValueError: ...", exit 1, after sweep.json was written."""
    args = ["sweep", str(EXAMPLES[0]), "--seeds", "1", "--plant", "kinematic", "--engine", "ray"]
    assert main([*args, "--address", address, "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: --address: {address}: {why}") and "\n" not in err
    assert not list(tmp_path.iterdir())


def test_an_engine_that_cannot_start_leaves_no_sweep_record(tmp_path, monkeypatch):
    """The engine starts before sweep.json is written: a start that fails leaves nothing to resume."""
    from mjtrack.experiments import sweep as sweep_mod

    def no_engine(*a, **k):
        raise ScenarioError("--engine", "ray", "Ray is not installed (pip install ray), use --engine local")

    monkeypatch.setattr(sweep_mod, "_executor", no_engine)
    sw = Sweep(mjtrack.load_scenario(EXAMPLES[0]), 1, plants=["kinematic"], duration_s=1.0)
    with pytest.raises(ScenarioError, match="Ray is not installed"):
        run_sweep(sw, tmp_path / "o", engine="ray", progress=False)
    assert not (tmp_path / "o" / "sweep.json").exists() and not (tmp_path / "o" / "runs").exists()


def test_claims_against_a_number_with_a_list_valued_key_beside_it(tmp_path):
    """A list-valued grid key beside the numeric one: claims.png groups by its text
    (it failed: "internal: TypeError: unhashable type: 'list'")."""
    s = mjtrack.load_scenario(EXAMPLES[0])
    grid = parse_grid(["control.accel_limits_mps2=[-5,5],[-3,3]", "estimation.consensus_gain=0,0.5"])
    res = run_sweep(Sweep(s, 1, grid, ["kinematic"], duration_s=11.0), tmp_path, engine="serial", progress=False)
    assert res["failed"] == 0 and len(res["rows"]) == 4
    assert (tmp_path / "claims.png").stat().st_size > 10_000


@pytest.mark.parametrize("command", ["sweep", "fidelity"])
def test_seeds_beyond_the_limit_are_refused_at_once(tmp_path, capsys, command):
    """--seeds 99999999999999: every run was listed before any was sized, so memory
    grew for minutes without a word; now refused in one line, as sweep.seeds is."""
    rc = main([command, str(EXAMPLES[0]), "--duration", "1", "--seeds", "99999999999999", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err == "error: --seeds: must be 1 to 100000, got 99999999999999", err


def test_a_grid_key_under_another_grid_keys_table_is_refused():
    """--grid estimation.consensus_gain=0,0.5 --grid estimation={consensus_gain=0.1}: both rows were
    labelled 0 and 0.5 and both ran 0.1. Now refused, naming both keys, in either order."""
    s = mjtrack.load_scenario(EXAMPLES[0])
    for grid in (
        [("estimation.consensus_gain", [0.0, 0.5]), ("estimation", [{"consensus_gain": 0.1}])],
        [("estimation", [{"consensus_gain": 0.1}]), ("estimation.consensus_gain", [0.0, 0.5])],
    ):
        with pytest.raises(ScenarioError, match="grid: estimation.consensus_gain: the grid also sets estimation"):
            Sweep(s, 1, grid, ["kinematic"])
    # (siblings are fine)
    Sweep(s, 1, [("estimation.consensus_gain", [0.0]), ("estimation.process_noise_q", [1.0])], ["kinematic"])


def test_a_table_valued_grid_key_beside_a_number(tmp_path):
    """A table value (uavs.grid = {...}) beside the numeric key: claims.png groups by its
    text and the box plots label it k=v (it failed after every run: "internal: TypeError:
    unhashable type: 'dict'")."""
    from conftest import ROOT

    s = mjtrack.load_scenario(ROOT / "scenarios" / "grid16.toml")
    grid = [("estimation.consensus_gain", [0.0, 0.5]),
            ("uavs.grid", [{"count": 4, "spacing_m": 150.0}, {"count": 6, "spacing_m": 150.0}])]  # fmt: skip
    res = run_sweep(Sweep(s, 1, grid, ["kinematic"], duration_s=3.0), tmp_path, engine="serial", progress=False)
    assert res["failed"] == 0 and len(res["rows"]) == 4
    assert (tmp_path / "claims.png").stat().st_size > 10_000 and (tmp_path / "boxplots.png").stat().st_size > 10_000
    from mjtrack.experiments.sweep_figures import _label

    assert _label({"variant": "", "param.uavs.grid": {"count": 4, "spacing_m": 150.0}}, ["param.uavs.grid"]) == (
        "grid=count=4 spacing_m=150.0"
    )


def test_a_random_layout_that_does_not_fit_one_runs_seed_is_refused_at_once():
    """The layout is drawn from each run's seed: one that cannot be placed at seed
    index 0 (14 UAVs 100 m apart in 400 m: the base seed's fits) failed its runs
    halfway through the sweep; now refused before any runs, naming the seed index."""
    s = mjtrack.load_scenario(EXAMPLES[0])
    tight = {"count": 14, "side_m": 400.0, "min_spacing_m": 100.0, "centre_m": [0.0, 0.0]}
    base = s.with_overrides({"uavs.positions_m": None, "uavs.random": tight})  # (the base seed's layout fits)
    failing = []
    for i in range(3):
        try:
            base.uavs.random.positions(run_seed(base.run.seed, i))
        except ValueError:
            failing.append(i)
    assert failing, "the case needs a seed index whose layout does not fit"
    with pytest.raises(ScenarioError, match=f"uavs.random: cannot place 14 UAVs .*seed index {failing[0]}"):
        Sweep(base, 3, [], ["kinematic"])


def test_the_time_budget_counts_the_cores_not_the_workers():
    """3 workers on 2 cores take the time of 2 (a sweep refused with --workers 2
    passed with --workers 3); each worker still holds its own run's memory."""
    from mjtrack.sim.budget import Budget

    b = Budget(1e8, 10.0, 0.0)
    assert b.of_runs(12, 3, cores=2).wall_s == b.of_runs(12, 2).wall_s == 60.0
    assert b.of_runs(12, 3, cores=2).memory_bytes == 3e8
    assert b.of_runs(12, 3).wall_s == 40.0  # (a cluster's cores: as many as its workers)
