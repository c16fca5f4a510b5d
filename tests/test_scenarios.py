"""Scenario loading, validation errors, overrides, and every shipped scenario."""

import subprocess
import sys

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT, SCENARIOS

import mjtrack
from mjtrack.cli import main
from mjtrack.sim.scenario import ScenarioError, load_scenario

GOOD = EXAMPLES[0].read_text()
_POSITIONS = GOOD[GOOD.index("positions_m") : GOOD.index("\n", GOOD.index("positions_m"))]
RANDOM = GOOD.replace(
    _POSITIONS, "random = { count = 8, side_m = 600.0, min_spacing_m = 150.0, origin_m = [0.0, 0.0], seed = 3 }"
)

# (name, text of the scenario, key that the error must name, words of the reason)
BAD = [
    ("unknown_key", GOOD.replace("[timing]", "[timing]\nfoo = 1"), "timing.foo", "unknown key"),
    ("unknown_section", GOOD + "\n[radar]\nx = 1\n", "radar", "unknown key"),
    ("wrong_type", GOOD.replace("comm_range_m = 350.0", 'comm_range_m = "far"'), "network.comm_range_m", "number"),
    ("R_not_above_r", GOOD.replace("comm_range_m = 350.0", "comm_range_m = 40.0"), "network.", "R"),
    (
        "ra_not_below_rc",
        GOOD.replace("repulsion_distance_m = 120.0", "repulsion_distance_m = 260.0"),
        "network.repulsion_distance_m",
        "r_c",
    ),
    (
        "r_not_below_ra",
        GOOD.replace("safety_distance_m = 50.0", "safety_distance_m = 130.0"),
        "network.repulsion_distance_m",
        "r_a",
    ),
    ("negative_noise", GOOD.replace("sigma0_m = 10.0", "sigma0_m = -1.0"), "sensing.sigma0_m", "greater than or equal"),
    (
        "negative_q",
        GOOD.replace("process_noise_q = 100.0", "process_noise_q = -5.0"),
        "estimation.process_noise_q",
        "greater",
    ),
    (
        "rate_not_multiple",
        GOOD.replace("physics_timestep_s = 0.005", "physics_timestep_s = 0.003"),
        "timing.sensor_period_s",
        "integer multiple",
    ),
    ("uavs_too_close", GOOD.replace("[400.0, 200.0]", "[220.0, 200.0]"), "uavs.positions_m", "apart"),
    ("unknown_estimator", GOOD.replace("[estimation]", '[estimation]\nmethod = "ekf"'), "estimation.method", "kcf"),
    (
        "shadow_twice",
        GOOD.replace("[estimation]", '[estimation]\nshadow = ["local", "local"]'),
        "estimation.shadow",
        "twice",
    ),
    (
        "shadow_is_method",
        GOOD.replace("[estimation]", '[estimation]\nshadow = ["kcf"]'),
        "estimation.shadow",
        "already runs",
    ),
    (
        "zero_iterations",
        GOOD.replace("[estimation]", "[estimation]\nconsensus_iterations = 0"),
        "estimation.consensus_iterations",
        "greater",
    ),
    (
        "speed_outside_limits",
        GOOD.replace("initial_speed_mps = 21.0", "initial_speed_mps = 35.0"),
        "uavs.initial_speed_mps",
        "speed_limits",
    ),
    (
        "limits_reversed",
        GOOD.replace("accel_limits_mps2 = [-5.0, 5.0]", "accel_limits_mps2 = [5.0, -5.0]"),
        "control.accel_limits_mps2",
        "low < high",
    ),
    ("bad_enum", GOOD.replace('accel_noise = "gaussian"', 'accel_noise = "pink"'), "target.accel_noise", "gaussian"),
    (
        "bad_vector",
        GOOD.replace("initial_position_m = [600.0, 600.0]", "initial_position_m = [600.0]"),
        "target.initial_position_m",
        "",
    ),
    ("duration_not_multiple", GOOD.replace("duration_s = 60.0", "duration_s = 60.05"), "run.duration_s", "multiple"),
    ("not_toml", GOOD.replace("[run]", "[run"), "", "not valid TOML"),
    ("negative_seed", GOOD.replace("seed = 1", "seed = -3"), "run.seed", "greater"),
    (
        "two_layouts",
        GOOD.replace("[uavs]", "[uavs]\nrandom = { count = 4, side_m = 1000.0 }"),
        "uavs",
        "exactly one of",
    ),
    (
        "random_does_not_fit",
        RANDOM.replace("side_m = 600.0", "side_m = 100.0"),
        "uavs.random",
        "cannot place 8 UAVs",
    ),
    (
        "random_spacing_below_r",
        RANDOM.replace("min_spacing_m = 150.0", "min_spacing_m = 40.0"),
        "uavs.random.min_spacing_m",
        "safety_distance_m",
    ),
    (  # (a float-or-list key: its own name, not pydantic's "initial_heading_rad.constrained-float")
        "union_branch_not_in_key",
        GOOD.replace("initial_heading_rad = 0.79", "initial_heading_rad = nan"),
        "uavs.initial_heading_rad: ",
        "finite",
    ),
    (  # (a key of sweep.grid is dotted: kept whole in the location)
        "grid_key_in_location",
        GOOD + '\n[sweep]\ngrid = { "control.b" = [] }\n',
        "sweep.grid.control.b: ",
        "at least 1 item",
    ),
    (  # (MuJoCo refuses a moving body below its mjMINVAL: it was an internal error, exit 1)
        "featherweight_uav",
        GOOD + "\n[mujoco]\nuav_mass_kg = 1e-300\n",
        "mujoco.uav_mass_kg",
        "greater than or equal to 0.000001",
    ),
    (  # (1e-300: a division by zero; below 1e-16, silently imprecise numbers)
        "sigma_eps_round_off",
        GOOD.replace("sigma_eps = 0.1", "sigma_eps = 1e-18", 1),
        "control.sigma_eps",
        "greater than or equal to 0.000000001",
    ),
    (  # (a fixed-length list too short: the list's key, not ".3", and what was given)
        "short_list",
        GOOD.replace(
            "initial_covariance_diag = [500.0, 500.0, 50.0, 50.0]", "initial_covariance_diag = [500.0, 500.0, 50.0]"
        ),
        "estimation.initial_covariance_diag: too few values",
        "got 3: [500.0, 500.0, 50.0]",
    ),
    (  # (a TOML date as written: it was "got datetime.date(1979, 5, 27)")
        "a_date",
        GOOD.replace("sigma0_m = 10.0", "sigma0_m = 1979-05-27"),
        "sensing.sigma0_m",
        "Input should be a valid number, got 1979-05-27 (a TOML date)",
    ),
]


@pytest.mark.parametrize("name,text,key,reason", BAD, ids=[b[0] for b in BAD])
def test_bad_scenario_gives_one_line_error(tmp_path, capsys, name, text, key, reason):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as e:
        load_scenario(path)
    msg = str(e.value)
    assert msg.startswith(str(path)) and key in msg and reason in msg, msg
    assert "\n" not in msg
    rc = main(["run", str(path), "--plant", "kinematic"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.count("\n") == 0 and err.startswith("error: ") and key in err and "Traceback" not in err


def test_a_grid_with_more_columns_than_uavs_is_as_wide_as_its_uavs():
    """3 UAVs in a grid of 100000 columns are 120 m across: not refused as reaching 6e6 m."""
    s = load_scenario(ROOT / "scenarios" / "grid16.toml").with_overrides(
        {"uavs.grid": {"count": 3, "spacing_m": 60.0, "columns": 100000}}
    )
    q = s.uavs.grid.positions()
    assert np.ptp(q[:, 0]) == 120.0 and np.ptp(q[:, 1]) == 0.0


def test_missing_file_and_bad_override(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["run", str(EXAMPLES[0]), "--set", "control.c9=1"]) == 2
    assert "control.c9: unknown key" in capsys.readouterr().err
    assert main(["run", str(EXAMPLES[0]), "--set", "nokey"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    # a video option out of range is an error with or without --video (it was a warning of no effect)
    assert main(["run", str(EXAMPLES[0]), "--fps", "0"]) == 2
    assert capsys.readouterr().err.strip() == "error: --fps: 0 must be within 1..240"
    (tmp_path / "sw").mkdir()
    (tmp_path / "sw" / "sweep.json").write_text("{}")  # (a sweep's directory)
    assert main(["run", str(EXAMPLES[0]), "--out", str(tmp_path / "sw")]) == 2
    assert "holds a study or sweep (sweep.json)" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "sw").iterdir()) == ["sweep.json"]


def test_console_script_exits_nonzero_without_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD.replace("comm_range_m = 350.0", "comm_range_m = -1.0"))
    p = subprocess.run([sys.executable, "-m", "mjtrack", "run", str(bad)], capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and "network.comm_range_m" in p.stderr
    assert "Traceback" not in p.stderr


def test_overrides_make_new_validated_scenarios(example1):
    s2 = example1.with_overrides(["estimation.consensus_gain=0.1", 'run.name="x"'])
    assert s2.estimation.consensus_gain == 0.1 and s2.run.name == "x"
    assert example1.estimation.consensus_gain == 0.5  # frozen original unchanged
    with pytest.raises(ScenarioError, match="network.attraction_distance_m"):
        example1.with_overrides({"network.attraction_distance_m": 400.0})


def test_an_override_of_one_layout_replaces_the_others(example1):
    """The team's layout (positions, grid or random) and a layout's origin or centre are alternatives: setting
    one drops the others (``--set`` cannot remove a key, so a scenario of positions could not become a grid);
    setting two is refused as in a file."""
    grid = example1.with_overrides({"uavs.grid": {"count": 9, "spacing_m": 150.0}})
    assert grid.uavs.positions_m is None and grid.uav_positions().shape == (9, 2)
    centred = grid.with_overrides(["uavs.grid.centre_m=[1000.0, 0.0]"])
    np.testing.assert_allclose(centred.uav_positions().mean(axis=0), [1000.0, 0.0])
    back = centred.with_overrides({"uavs.positions_m": [[0.0, 0.0], [100.0, 0.0]]})
    assert back.uavs.grid is None and back.uav_positions().shape == (2, 2)
    rand = example1.with_overrides({"uavs.random": {"count": 5, "side_m": 1000.0}})
    dense = rand.with_overrides({"uavs.random.mean_spacing_m": 300.0})
    assert dense.uavs.random is not None and dense.uavs.random.side_m is None
    with pytest.raises(ScenarioError, match="give exactly one of uavs.positions_m, uavs.grid and uavs.random"):
        example1.with_overrides(
            {"uavs.grid": {"count": 9, "spacing_m": 150.0}, "uavs.random": {"count": 5, "side_m": 1000.0}}
        )
    assert example1.uavs.positions_m is not None  # (the original unchanged)


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_defaults_round_trip_through_toml(path, tmp_path):
    s = load_scenario(path)
    p = tmp_path / "full.toml"
    p.write_text(s.to_toml())
    again = load_scenario(p)
    assert again.model_dump() == s.model_dump()
    np.testing.assert_array_equal(again.uav_positions(), s.uav_positions())


def test_paper_example_values():
    s1, s2 = (load_scenario(p) for p in EXAMPLES)
    np.testing.assert_array_equal(s1.uav_positions(), [[200, 200], [400, 200], [400, 400], [200, 400]])
    np.testing.assert_array_equal(s2.uav_positions(), [[50, 500], [220, 300], [400, 100], [590, -100]])
    for s in (s1, s2):
        assert s.network.comm_range_m == 350 and s.network.safety_distance_m == 50
        assert s.control.accel_limits_mps2 == (-5, 5) and s.control.turn_rate_limits_rps == (-0.3, 0.3)
        assert s.control.speed_limits_mps == (20, 30) and s.uavs.initial_speed_mps == 21
        assert s.target.initial_position_m == (600, 600) and s.target.initial_velocity_mps == (15, 10)
        assert s.target.accel_std_mps2 == 5 and s.estimation.process_noise_q == 100
        assert (s.sensing.alpha, s.sensing.standoff_m, s.sensing.sigma0_m) == (0.003, 150, 10)
        assert s.estimation.initial_covariance_diag == (500, 500, 50, 50)


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
@pytest.mark.parametrize("plant", ["kinematic", "mujoco"])
def test_every_shipped_scenario_runs_finite(path, plant):
    import warnings

    from mjtrack.sim.plants.kinematic import IdealPlantWarning

    s = load_scenario(path)
    physical = s.wind.active or s.mujoco.airframe != "servo" or s.mujoco.mass_spread > 0
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        res = mjtrack.run(s, plant=plant, duration_s=3.0)
    said = [w for w in seen if issubclass(w.category, IdealPlantWarning)]
    assert len(said) == (plant == "kinematic" and physical)  # the ideal plant says once what it leaves out
    assert np.isfinite(res.x_hat).all() and np.isfinite(res.q).all()
    assert res.summary.get("mujoco_warnings", 0) == 0


def test_random_layout_is_reproducible_and_spaced(tmp_path):
    path = tmp_path / "random8.toml"
    path.write_text(RANDOM)
    s = load_scenario(path)
    q = s.uav_positions()
    assert q.shape == (8, 2) and s.n_uav == 8
    assert np.all((q >= 0.0) & (q <= 600.0))
    d = np.linalg.norm(q[:, None] - q[None], axis=-1)[np.triu_indices(8, 1)]
    assert d.min() >= 150.0
    np.testing.assert_array_equal(q, load_scenario(path).uav_positions())  # same layout seed, same layout
    assert not np.array_equal(q, s.with_overrides({"uavs.random.seed": 4}).uav_positions())
    np.testing.assert_array_equal(q, s.with_overrides({"run.seed": 9}).uav_positions())  # the run seed leaves it


def test_random_layout_without_a_seed_follows_the_run_seed(tmp_path):
    from mjtrack.sim.loop import Simulation

    path = tmp_path / "random8.toml"
    path.write_text(
        RANDOM.replace("origin_m = [0.0, 0.0], seed = 3", "centre_m = [500.0, 500.0]").replace(
            "side_m = 600.0", "mean_spacing_m = 200.0"
        )
    )
    s = load_scenario(path)
    q1, q2 = s.uav_positions(), s.with_overrides({"run.seed": 2}).uav_positions()
    assert not np.array_equal(q1, q2)
    half = 0.5 * 200.0 * np.sqrt(8)  # the square of side mean_spacing * sqrt(count), centred
    assert np.all(np.abs(q1 - 500.0) <= half)
    # a seed given to the simulation draws the same layout as that seed in the file
    sim = Simulation(s, "kinematic", seed=2)
    np.testing.assert_array_equal(sim.build().truth.q, q2)
    np.testing.assert_array_equal(Simulation(s, "kinematic").build().truth.q, q1)


def test_grid_centre_keeps_the_team_around_one_point(example1):
    raw = example1.model_dump(mode="json", exclude_none=True)
    raw["uavs"].pop("positions_m")
    for count in (2, 4, 5, 8, 16, 64):
        raw["uavs"]["grid"] = {"count": count, "spacing_m": 150.0, "centre_m": [100.0, -50.0]}
        q = mjtrack.parse_scenario(raw).uav_positions()
        assert q.shape == (count, 2)
        np.testing.assert_allclose(0.5 * (q.min(axis=0) + q.max(axis=0)), [100.0, -50.0])
        d = np.linalg.norm(q[:, None] - q[None], axis=-1) + 1e9 * np.eye(count)
        np.testing.assert_allclose(d.min(axis=1), 150.0)
    raw["uavs"]["grid"]["origin_m"] = [0.0, 0.0]
    with pytest.raises(ScenarioError, match="uavs.grid: give origin_m or centre_m, not both"):
        mjtrack.parse_scenario(raw)


def test_scenario_text_round_trips_every_value():
    """The scenario formatter's text reads back (tomllib) as the values it was given:
    every shipped scenario, and strings, floats and nesting a TOML writer gets wrong."""
    import tomllib

    from mjtrack.sim.tomltext import toml_text

    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        s = mjtrack.load_scenario(path)
        assert tomllib.loads(s.to_toml()) == s.model_dump(mode="json", exclude_none=True), path.name
    odd = {
        "a": 'quote " back\\slash \x7f del \t tab é ünï \u2028',
        "f": [1e-300, -0.0, 1.5e300, float("inf"), -float("inf"), 0.1],
        "t": {"key with space": [[1, 2], [3]], "n": {"deep": [{"x": 1.0}]}, "long": list(range(60))},
    }
    back = tomllib.loads(toml_text(odd))
    assert back["a"] == odd["a"] and back["t"] == odd["t"]
    assert back["f"] == odd["f"] and str(back["f"][1]) == "-0.0"


def test_a_servo_faster_than_the_physics_step_is_refused_by_the_mujoco_plant_only(tmp_path, capsys):
    """The servos' time constants matter to the MuJoCo plant alone: the
    scenario loads and runs on the kinematic plant (it was refused there too),
    and run, sweep and fidelity on MuJoCo refuse it in one line before anything
    runs, as the plant itself does for the Python API."""
    import mjtrack
    from mjtrack.sim.scenario import ScenarioError

    path = tmp_path / "fast_servo.toml"
    path.write_text(GOOD + "\n[mujoco]\nyaw_servo_tau_s = 0.001\n")
    s = load_scenario(path)
    with pytest.raises(ScenarioError, match="mujoco.yaw_servo_tau_s: must be at least"):
        mjtrack.Simulation(s, "mujoco")
    base = [str(path), "--duration", "1"]
    assert main(["run", *base, "--plant", "kinematic", "--no-progress"]) == 0
    capsys.readouterr()
    for args in (
        ["run", *base],
        ["sweep", *base, "--seeds", "1", "--plant", "kinematic,mujoco", "--out", str(tmp_path / "sw")],
        ["fidelity", *base, "--out", str(tmp_path / "fi")],
    ):
        assert main(args) == 2, args
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and err.startswith(f"error: {path}: mujoco.yaw_servo_tau_s: must be at least"), err
    assert not (tmp_path / "sw" / "runs").exists() and not (tmp_path / "fi" / "fidelity.json").exists()


def _layout_by_all_pairs(count, side_m, min_spacing_m, origin_m, seed):
    """Dart throwing tested against every placed point (the O(count^2) reference)."""
    rng = np.random.default_rng([seed, 0x6C61796F7574])
    pts, tries = np.empty((count, 2)), 0
    placed = 0
    while placed < count:
        if tries > 200 * count + 1000:
            raise ValueError("cannot place")
        tries += 1
        c = rng.uniform(0.0, side_m, 2)
        if placed and np.min(np.sum((pts[:placed] - c) ** 2, axis=1)) < min_spacing_m**2:
            continue
        pts[placed] = c
        placed += 1
    return pts + np.asarray(origin_m)


@pytest.mark.parametrize(
    "args",
    [(8, 600.0, 150.0, (0.0, 0.0), 3), (300, 3000.0, 100.0, (5.0, -7.0), 1), (500, 3000.0, 100.0, (0.0, 0.0), 9),
     (40, 400.0, 51.0, (-3.0, 2.0), 4), (1, 10.0, 100.0, (0.0, 0.0), 0)],
)  # fmt: skip
def test_a_random_layout_is_the_dart_throwing_of_every_pair(args):
    """The cell-hashed dart throwing (linear in the count: it was 11.7 s for 10 000
    UAVs) keeps and rejects the same candidates as testing every placed point, so a
    scenario's layout is the same to the bit; and one that cannot fit fails as before."""
    from mjtrack.sim.scenario import _random_layout

    _random_layout.cache_clear()
    np.testing.assert_array_equal(_random_layout(*args), _layout_by_all_pairs(*args))
    with pytest.raises(ValueError, match="cannot place 500 UAVs 100 m apart"):
        _random_layout(500, 1000.0, 100.0, (0.0, 0.0), 1)
