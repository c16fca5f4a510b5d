"""Bad input, full disks, signals: one line, the right exit status, no half-written output."""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from conftest import EXAMPLES, ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mjtrack
from mjtrack.cli import main

EX1 = EXAMPLES[0]


def run_cli(args, capsys):
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def assert_one_line_error(rc, err, code=2):
    assert rc == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "internal" not in err and "Traceback" not in err


# -- usage errors -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "args",
    [
        [],
        ["run"],
        ["nope"],
        ["run", EX1, "--nope"],
        ["run", EX1, "--duration", "abc"],
        ["run", EX1, "--seed", "1.5"],
        ["run", EX1, "--plant", "nope"],
        ["run", EX1, "--video"],
        ["sweep", EX1],
        ["analyze"],
        ["render", EX1, "--out", "x.avi"],
        ["view", EX1, "--pause-at", "-1"],
        ["scenario", EX1, "--set", "=1"],
    ],
    ids=lambda a: " ".join(map(str, a)) or "bare",
)
def test_usage_errors_are_one_line_and_exit_2(args, capsys):
    rc, _, err = run_cli(args, capsys)
    assert_one_line_error(rc, err)


# -- bad scenarios ------------------------------------------------------------------------------------
GOOD = EX1.read_text()
BAD = {
    "empty": ("", "uavs: missing"),
    "comments only": ("# nothing here\n", "uavs: missing"),
    "truncated before [uavs]": (GOOD[: GOOD.index("[uavs]")], "uavs: missing"),
    "bool for a float": (
        GOOD.replace("safety_distance_m = 50.0", "safety_distance_m = true"),
        "network.safety_distance_m",
    ),
    "quoted number": (GOOD.replace("comm_range_m = 350.0", 'comm_range_m = "350"'), "network.comm_range_m"),
    "zero noise": (
        GOOD.replace("sigma0_m = 10.0", "sigma0_m = 0.0")
        .replace("alpha = 0.003", "alpha = 0.0")
        .replace("process_noise_q = 100.0", "process_noise_q = 0.0"),
        "sensing.sigma0_m",
    ),
    "astronomical position": (
        GOOD.replace("initial_position_m = [600.0, 600.0]", "initial_position_m = [1e300, 0.0]"),
        "target.initial_position_m",
    ),
    "tiny physics step": (GOOD + "\n[timing]\nphysics_timestep_s = 1e-300\n", "timing"),
    "safety margin that crosses the barriers": (
        GOOD.replace("[control]\n", '[control]\nsafety = "lookahead"\nsafety_margin_m = 150.0\n'),
        "control.safety_margin_m: must be below (R - r) / 2 = 150 m",
    ),
    "barrier safety margin that crosses the barriers": (
        GOOD.replace("[control]\n", '[control]\nsafety = "cbf"\nsafety_margin_m = 150.0\n'),
        "control.safety_margin_m: must be below (R - r) / 2 = 150 m",
    ),
    "barrier rate of zero": (
        GOOD.replace("[control]\n", '[control]\nsafety = "cbf"\nsafety_gamma_per_s = 0.0\n'),
        "control.safety_gamma_per_s",
    ),
    "safety horizon between samples": (
        GOOD.replace("[control]\n", '[control]\nsafety = "lookahead"\nsafety_horizon_s = 0.74\n'),
        "control.safety_horizon_s: must be a multiple of the filter's 0.5 s sample step",
    ),
    "long duration off the tick grid": (
        GOOD.replace("duration_s = 60.0", "duration_s = 100000.05"),
        "run.duration_s: must be a positive integer multiple",
    ),
    "truncation far inside the noise": (
        GOOD.replace("[sensing]\n", '[sensing]\nnoise = "truncated_gaussian"\nnoise_bound_sigma = 1e-7\n'),
        "sensing.noise_bound_sigma: must be at least 0.5",
    ),
    "target truncation far inside its spread": (
        GOOD.replace('accel_noise = "gaussian"', 'accel_noise = "truncated_gaussian"\naccel_bound_mps2 = 0.01'),
        "target.accel_bound_mps2: must be at least 0.5 x target.accel_std_mps2",
    ),
    "measurement noise that underflows": (
        GOOD.replace("sigma0_m = 10.0", "sigma0_m = 1e-200").replace("alpha = 0.003", "alpha = 0.0"),
        "sensing.sigma0_m: must be at least 0.001 m",
    ),
    "turbulence scale below a metre": (
        GOOD + '\n[wind]\nturbulence = "dryden"\nscale_length_m = 1e-300\n',
        "wind.scale_length_m: Input should be greater than or equal to 1",
    ),
    "huge grid": (
        GOOD[: GOOD.index("[uavs]")] + "[uavs]\ngrid = { count = 1000000000, spacing_m = 150.0 }\n",
        "uavs.grid.count",
    ),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_scenarios_are_refused_in_one_line(name, tmp_path, capsys):
    text, key = BAD[name]
    p = tmp_path / "bad.toml"
    p.write_text(text)
    rc, _, err = run_cli(["run", p, "--plant", "kinematic", "--out", tmp_path / "o"], capsys)
    assert_one_line_error(rc, err)
    assert str(p) in err and key in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "data",
    [b"\x00\xff\xfe binary", "name = 'caf\xe9'".encode("latin-1"), GOOD.encode("utf-16")],
    ids=["binary", "latin-1", "utf-16"],
)
def test_files_that_are_not_utf8(data, tmp_path, capsys):
    p = tmp_path / "enc.toml"
    p.write_bytes(data)
    rc, _, err = run_cli(["run", p], capsys)
    assert_one_line_error(rc, err)
    assert "not UTF-8" in err


def test_a_directory_or_a_missing_file_as_input(tmp_path, capsys):
    for args, what in (
        (["run", tmp_path], "is a directory"),
        (["run", tmp_path / "no.toml"], "no such file"),
        (["analyze", tmp_path, "--out", tmp_path / "a"], "no such file"),
        (["render", tmp_path / "x.mcap"], "no such file"),
    ):
        rc, _, err = run_cli(args, capsys)
        assert_one_line_error(rc, err)
        assert what in err or "directory" in err, err


def test_a_video_that_cannot_be_written_fails_at_once(tmp_path, capsys):
    """render into a place where its file cannot be made: one line naming the
    file and the reason before any worker renders (it took 95 s, the workers
    blocked on an encoder that had stopped, and blamed "a render worker")."""
    import time

    import mjtrack
    from mjtrack.record import Recorders

    mjtrack.run(EX1, plant="kinematic", duration_s=2.0, consumers=[Recorders(tmp_path, ("mcap",))])
    (tmp_path / "v.mp4.partial").mkdir()  # a directory where the video's file goes
    t0 = time.perf_counter()
    rc, _, err = run_cli(["render", tmp_path / "run.mcap", "--out", tmp_path / "v.mp4", "--no-progress"], capsys)
    assert_one_line_error(rc, err)
    assert "v.mp4.partial" in err and "directory" in err.lower() and "render worker" not in err, err
    assert time.perf_counter() - t0 < 10
    for name in ("d.mp4", "e.png"):  # the video, or its still, where a directory is: said before rendering
        (tmp_path / name).mkdir()
    for out in ("d.mp4", "e.mp4"):
        rc, _, err = run_cli(["render", tmp_path / "run.mcap", "--out", tmp_path / out, "--no-progress"], capsys)
        assert_one_line_error(rc, err)
        assert "is a directory" in err and not (tmp_path / f"{out}.partial").exists(), err
    rc, _, err = run_cli(["render", tmp_path / "run.mcap", "--out", ""], capsys)
    assert_one_line_error(rc, err)
    assert "give a video file" in err
    # the still's .partial: named as it is (the error named f.png, which does not exist), before a frame
    # is rendered (a complete f.mp4 was left beside an exit 2)
    (tmp_path / "f.png.partial").mkdir()
    rc, _, err = run_cli(["render", tmp_path / "run.mcap", "--out", tmp_path / "f.mp4", "--no-progress"], capsys)
    assert_one_line_error(rc, err)
    assert f"{tmp_path / 'f.png.partial'} is a directory in the way of f.png" in err, err
    assert not (tmp_path / "f.mp4").exists() and not (tmp_path / "f.mp4.partial").exists()
    from mjtrack.files import atomic_write

    with pytest.raises(IsADirectoryError) as e:  # and where it is met while writing, that file is named
        atomic_write(tmp_path / "f.png", b"x")
    assert e.value.filename == str(tmp_path / "f.png.partial")


def test_long_runs_need_an_explicit_flag(tmp_path, capsys):
    rc, _, err = run_cli(["run", EX1, "--duration", "1e8", "--plant", "kinematic"], capsys)
    assert_one_line_error(rc, err)
    assert "--allow-large" in err and "h on this machine" in err
    # a video's rendering counts: 3000 s of Example 1 is seconds of loop, but 90 000 frames
    args = ["run", EX1, "--duration", "3000", "--plant", "kinematic", "--no-mcap", "--no-rerun"]
    rc, _, err = run_cli([*args, "--out", tmp_path / "v", "--video"], capsys)
    assert_one_line_error(rc, err)
    assert "--allow-large" in err and "min on this machine" in err and not (tmp_path / "v").exists()


def test_the_memory_estimate_of_a_large_team_is_near_what_it_uses():
    """Measured 2026-12-21 (proportional set sizes of the process tree, 5 s MuJoCo runs of swarm1024 resized):
    258 / 337 MB at 1024 / 4096 UAVs, 591 / 1232 MB with the recorders. The estimate was 1.2 / 4.3 GB with or
    without them (1 MB a UAV, from a scene composer long replaced): a 4096-UAV run that needed 0.34 GB was
    refused on a machine with 4 GB free. Within 2x above, never below."""
    from mjtrack.sim import budget

    measured = {(1024, False): 258e6, (4096, False): 337e6, (1024, True): 591e6, (4096, True): 1232e6}
    base = mjtrack.load_scenario(ROOT / "scenarios" / "swarm1024.toml")
    for (n, rec), used in measured.items():
        s = base.with_overrides({"uavs.random.count": n, "run.duration_s": 5.0})
        assert used <= budget.estimate(s, "mujoco", rec).memory_bytes <= 2 * used, (n, rec)


def test_the_time_estimate_counts_the_physics_steps(tmp_path, capsys):
    """A 1 us physics step is 100 000 mj_steps a tick (4 UAVs took 0.68 s a
    tick): 3000 s of it asks for --allow-large on the MuJoCo plant, and the
    kinematic plant, which takes no physics steps, is not charged for them."""
    from mjtrack.sim import budget

    s = mjtrack.load_scenario(EX1).with_overrides({"timing.physics_timestep_s": 1e-6})
    assert s.substeps == 100_000
    per_tick = budget.estimate(s, "mujoco", False).wall_s / s.n_ticks
    assert 0.5 < per_tick < 2.0
    assert (
        budget.estimate(s, "kinematic", False).wall_s
        == budget.estimate(mjtrack.load_scenario(EX1), "kinematic", False).wall_s
    )
    args = ["run", EX1, "--duration", "3000", "--set", "timing.physics_timestep_s=1e-6", "--no-mcap", "--no-rerun"]
    rc, _, err = run_cli([*args, "--out", tmp_path / "r"], capsys)
    assert_one_line_error(rc, err)
    assert "--allow-large" in err and not (tmp_path / "r").exists()


def test_the_time_estimate_counts_links_and_a_large_teams_frames(tmp_path, capsys):
    """The loop's estimate grows with the links (a dense 1024-UAV grid at R =
    700 m was estimated at 3.2 ms a tick and ran at 15-36), counted on the
    initial layout independently here; and a 1024-UAV video costs about a
    second a frame (it was estimated at 0.11 s), so swarm1024's default-length
    video asks for --allow-large."""
    from scipy.spatial.distance import pdist

    from mjtrack.experiments.bench import team_scenario
    from mjtrack.sim import budget

    sparse = team_scenario(1024, 10.0)
    wide = sparse.with_overrides({"uavs.grid.spacing_m": 60.0, "network.comm_range_m": 700.0})
    for s in (sparse, wide):
        q, R = s.uav_positions(), s.network.comm_range_m
        degree = 2 * (pdist(q) <= R).sum() / s.n_uav
        assert budget.expected_links(s) == pytest.approx(s.n_uav * min(1023, max(1.5 * degree, 32)) / 2)
    extra = budget.estimate(wide, "kinematic", False).wall_s - budget.estimate(sparse, "kinematic", False).wall_s
    links = budget.expected_links(wide) - budget.expected_links(sparse)
    assert links > 2e5 and extra == pytest.approx(links * budget._PER_LINK_S * sparse.n_ticks)
    video = budget.estimate(sparse, "kinematic", False, video=(30, 640, 480)).wall_s
    assert video - budget.estimate(sparse, "kinematic", False).wall_s >= 300 * 1.0  # 300 frames, a second each
    # a sweep is judged by its costliest grid point, its links counted: the wide range, not the first point
    from mjtrack.cli.common import costliest

    assert costliest([sparse, wide, sparse], ["kinematic"]) == (wide, "kinematic")
    # and by its costliest plant, whichever comes first in --plant
    assert costliest([sparse], ["kinematic", "mujoco"]) == costliest([sparse], ["mujoco", "kinematic"])
    assert costliest([sparse], ["kinematic", "mujoco"])[1] == "mujoco"
    rc, _, err = run_cli(["run", ROOT / "scenarios" / "swarm1024.toml", "--video", "--out", tmp_path / "v"], capsys)
    assert_one_line_error(rc, err)
    assert "--allow-large" in err and not (tmp_path / "v").exists(), err


def test_options_that_do_nothing_say_so(capsys):
    rc, out, err = run_cli(["run", EX1, "--plant", "kinematic", "--duration", "1", "--fps", "10"], capsys)
    assert rc == 0 and err.startswith("warning: --fps")


# -- outputs -----------------------------------------------------------------------------------------------
def test_bad_output_directories(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    cases = [("", "empty path"), (f, "not a directory"), (f / "below", "cannot create")]
    if Path("/proc/self").is_dir():  # a directory that exists but takes no new entries: the reason, not its free space
        cases.append((Path("/proc/nope"), "/proc/nope: --out: cannot create the directory"))
    for out, why in cases:
        rc, _, err = run_cli(["run", EX1, "--plant", "kinematic", "--duration", "1", "--out", out], capsys)
        assert_one_line_error(rc, err)
        assert why in err and "--allow-large" not in err, err


@pytest.mark.parametrize(
    "command", ["run", "scenario", "sweep", "fidelity", "analyze", "render", "export", "recover", "view"]
)
def test_an_empty_file_argument_is_said_so(tmp_path, capsys, command):
    """An empty path named as the scenario or the log: "an empty path" (a Path makes it '.', and the
    scenario's loader said ".: is a directory, not a scenario file")."""
    rc, _, err = run_cli([command, "", *(["--out", tmp_path / "o"] if command in ("sweep", "analyze") else [])], capsys)
    assert_one_line_error(rc, err)
    assert "an empty path; name a file" in err, err
    with pytest.raises(mjtrack.ScenarioError, match="an empty path: give a scenario file"):
        mjtrack.load_scenario("")


def test_a_check_across_keys_says_which_set_it_met(capsys):
    """A --set that breaks a check named for another key says so (it named only timing.sensor_period_s,
    which the file may not even set); an error in the key set itself is as it was."""
    rc, _, err = run_cli(["run", EX1, "--set", "timing.physics_timestep_s=0.03", "--duration", "1"], capsys)
    assert_one_line_error(rc, err)
    assert "timing.sensor_period_s: must be an integer multiple" in err, err
    assert err.rstrip().endswith("(with --set timing.physics_timestep_s=0.03)"), err
    rc, _, err = run_cli(["run", EX1, "--set", "control.b=x"], capsys)
    assert_one_line_error(rc, err)
    assert err.rstrip().endswith("control.b: Input should be a valid number, got 'x'"), err


def test_a_run_whose_video_cannot_be_made_says_so_before_it_starts(tmp_path, capsys):
    """run --video with a directory where run.mp4, run.png or run.mp4.partial go:
    one line naming it before the first tick (the whole run rendered into
    run.mp4.partial, then the error named the .partial and the video was left
    there); a frame size the text boxes cannot fit is refused."""
    for name in ("run.mp4", "run.png", "run.mp4.partial"):
        out = tmp_path / name.replace(".", "_")
        (out / name).mkdir(parents=True)
        args = ["run", EX1, "--plant", "kinematic", "--duration", "2", "--video", "--no-rerun", "--out", out]
        rc, _, err = run_cli(args, capsys)
        assert_one_line_error(rc, err)
        assert f"{out / name}: a directory is in the way" in err, err
        assert not (out / "run.mcap").exists() and not (out / "run.mcap.partial").exists()
    for res in ("400x16", "16x1080", "158x120"):
        args = ["run", EX1, "--plant", "kinematic", "--video", "--resolution", res, "--out", tmp_path / "r"]
        rc, _, err = run_cli(args, capsys)
        assert_one_line_error(rc, err)
        assert "at least 160x120" in err, err


@pytest.mark.video
def test_a_video_that_fails_at_its_first_frame_stops_the_run(tmp_path):
    """A render backend that cannot start (MUJOCO_GL=bogus): the run stops as
    soon as the video's error is known, not after simulating all of it, with
    one line that gives the reason (it was three worker tracebacks and "a
    render worker stopped (EOFError)"); the log says how it ended."""
    out = tmp_path / "v"
    args = [sys.executable, "-m", "mjtrack", "run", str(EX1), "--plant", "kinematic", "--duration", "60"]
    args += ["--video", "--no-rerun", "--no-progress", "--out", str(out)]
    p = subprocess.run(args, capture_output=True, text=True, env=dict(os.environ, MUJOCO_GL="bogus"), timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    line = p.stderr.strip()
    assert "\n" not in line and "video failed" in line and "MUJOCO_GL" in line and "render worker" not in line, line
    run = mjtrack.load_run(out / "run.mcap")
    assert not run.end.completed and "video failed" in run.end.reason and len(run.t) < 600


def test_a_run_into_an_earlier_runs_directory_leaves_nothing_of_it(tmp_path, capsys):
    """A MuJoCo run with its logs, then a kinematic run without them into the
    same DIR: the earlier log, Rerun file and model.xml are gone (they would
    sit beside the new summary looking like its own), and the warning says so."""
    import json

    out = tmp_path / "o"
    rc, _, err = run_cli(["run", EX1, "--duration", "1", "--seed", "7", "--out", out], capsys)
    assert rc == 0, err
    assert {"run.mcap", "run.rrd", "model.xml", "summary.json"} <= {p.name for p in out.iterdir()}
    (out / "run.mp4.partial").write_bytes(b"left by a video cut short")
    (out / "notes.txt").write_text("the user's own")
    args = ["run", EX1, "--plant", "kinematic", "--duration", "1", "--seed", "8", "--no-mcap", "--no-rerun"]
    rc, _, err = run_cli([*args, "--out", out], capsys)
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "scenario.toml", "summary.json"]
    assert err.startswith(f"warning: {out}: removed an earlier run's ")
    for name in ("summary.json", "model.xml", "run.mcap", "run.rrd", "run.mp4.partial"):
        assert name in err
    assert json.loads((out / "summary.json").read_text())["seed"] == 8
    own = tmp_path / "mine"  # a directory no run wrote: the user's files stay
    own.mkdir()
    (own / "model.xml").write_text("<mujoco/>")
    rc, _, err = run_cli([*args, "--out", own], capsys)
    assert rc == 0 and (own / "model.xml").read_text() == "<mujoco/>" and "removed" not in err
    (out / "run.mcap.partial").write_bytes(b"a killed run's log")  # the only copy of a run: refused, kept
    rc, _, err = run_cli([*args, "--out", out], capsys)
    assert_one_line_error(rc, err)
    assert "an earlier run's log, cut short: recover it first" in err and (out / "run.mcap.partial").exists()
    # recovered (mjtrack recover writes run.mcap beside the killed run's scenario.toml): also the only copy
    from mcap.writer import Writer

    from mjtrack.files import RECOVERED_BY

    (out / "run.mcap.partial").unlink()
    with open(out / "run.mcap", "wb") as f:
        w = Writer(f)
        w.start(profile="", library=RECOVERED_BY)
        w.finish()
    rc, _, err = run_cli([*args, "--out", out], capsys)
    assert_one_line_error(rc, err)
    assert "a log rebuilt by mjtrack recover" in err and (out / "run.mcap").exists()


def test_a_refused_run_leaves_no_directory_of_its_own(tmp_path, capsys):
    out = tmp_path / "a" / "b"
    rc, _, err = run_cli(["run", EX1, "--duration", "1e8", "--plant", "kinematic", "--out", out], capsys)
    assert_one_line_error(rc, err)
    assert "--allow-large" in err and not (tmp_path / "a").exists()


@contextlib.contextmanager
def small_disk(path: Path, size="300k", ro=False):
    """A tiny tmpfs at ``path`` (a real full disk, or a read-only one); skips the
    mount-based variant where mounting is not allowed."""
    path.mkdir()
    opts = f"size={size}" + (",ro" if ro else "")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)], capture_output=True)
    if r.returncode:
        yield None
        return
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _full_dev(out: Path, names) -> None:
    """Injected write error where mounting is not allowed: the files' .partial names lead to /dev/full."""
    out.mkdir(parents=True, exist_ok=True)
    for n in names:
        (out / f"{n}.partial").symlink_to("/dev/full")


@pytest.mark.parametrize("recorders", [False, True, "rerun"], ids=["summary only", "with recorders", "rerun only"])
def test_a_full_disk_is_one_line_naming_the_file(recorders, tmp_path, capsys):
    """(Rerun only: its own file writer used to hang the run on a full disk, in
    flush, disconnect or at exit; the .rrd is now written through a pipe.)"""
    with small_disk(tmp_path / "disk", "64k" if recorders else "1k") as disk:
        out = (disk or tmp_path) / "o"
        if disk is None:
            _full_dev(out, ["run.mcap", "run.rrd"] if recorders else ["summary.json", "scenario.toml"])
        else:
            (disk / "filler").write_bytes(b"\0" * (0 if recorders else 1024)) if not recorders else None
        args = [
            "run",
            EX1,
            "--plant",
            "kinematic",
            "--duration",
            "60" if recorders else "2",
            "--out",
            out,
            "--allow-large",
        ]  # (the up-front estimate would refuse the tiny disk: get past it to the real failure)
        if not recorders:
            args += ["--no-mcap", "--no-rerun"]
        elif recorders == "rerun":
            args += ["--no-mcap"]
        t0 = time.monotonic()
        rc, _, err = run_cli(args, capsys)
        assert time.monotonic() - t0 < 60, "a full disk must stop the run, not stall it"
        assert_one_line_error(rc, err)
        assert "No space left on device" in err, err
        left = [p.name for p in out.glob("*.partial") if not p.is_symlink()]
        assert all(name in err for name in left), (left, err)
        assert not (out / "summary.json").exists()


def test_analyze_and_export_on_a_full_disk(tmp_path, capsys):
    from mjtrack.record import Recorders
    from mjtrack.sim.loop import Simulation
    from mjtrack.sim.scenario import load_scenario

    Simulation(load_scenario(EX1), "kinematic", duration_s=20.0).run([Recorders(tmp_path, ("mcap",))])
    with small_disk(tmp_path / "disk", "8k") as disk:
        if disk is None:
            pytest.skip("needs a tmpfs mount (root)")
        for args in (
            ["analyze", tmp_path / "run.mcap", "--out", disk / "a"],
            ["export", tmp_path / "run.mcap", "--out", disk / "e"],
        ):
            rc, _, err = run_cli(args, capsys)
            assert_one_line_error(rc, err)
            assert "No space left on device" in err and ".partial" not in err, err
            assert not list(disk.rglob("*.partial"))


@pytest.mark.slow
def test_a_video_on_a_full_disk_says_so(tmp_path, capsys):
    """The encoder's write error is the disk's, not "a render worker stopped"."""
    from mjtrack.record import Recorders
    from mjtrack.sim.loop import Simulation
    from mjtrack.sim.scenario import load_scenario

    Simulation(load_scenario(EX1), "kinematic", duration_s=4.0).run([Recorders(tmp_path, ("mcap",))])
    with small_disk(tmp_path / "disk", "40k") as disk:
        if disk is None:
            pytest.skip("needs a tmpfs mount (root)")
        out = disk / "x.mp4"
        rc, _, err = run_cli(["render", tmp_path / "run.mcap", "--out", out, "--fps", "10"], capsys)
        assert_one_line_error(rc, err)
        assert err.startswith(f"error: {out}.partial: No space left on device"), err
        assert "render worker" not in err and not out.exists()


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_long_video_on_a_full_disk_stops_instead_of_hanging(tmp_path, capsys):
    """Once the encoder stops on a full disk nobody takes the workers' frames:
    they blocked handing them over and the feeder behind them, for ever (a
    300-frame render on a tmpfs with 190 kB free hung for over 10 minutes).
    Now the workers are stopped with the encoder and the error is one line."""
    from mjtrack.record import Recorders
    from mjtrack.sim.loop import Simulation
    from mjtrack.sim.scenario import load_scenario

    Simulation(load_scenario(EX1), "kinematic", duration_s=60.0).run([Recorders(tmp_path, ("mcap",))])
    with small_disk(tmp_path / "disk", "100k") as disk:
        if disk is None:
            pytest.skip("needs a tmpfs mount (root)")
        out = disk / "x.mp4"
        t0 = time.monotonic()
        args = ["render", tmp_path / "run.mcap", "--out", out, "--fps", "10", "--resolution", "320x240"]
        rc, _, err = run_cli([*args, "--no-progress"], capsys)
        assert time.monotonic() - t0 < 120, "a full disk must stop the video, not hang it"
        assert_one_line_error(rc, err)
        assert err.startswith(f"error: {out}.partial: No space left on device"), err
        assert not out.exists()


def test_a_read_only_directory(tmp_path, capsys):
    with small_disk(tmp_path / "ro", ro=True) as disk:
        if disk is None:
            pytest.skip("needs a read-only mount (root); the full-disk test covers write errors")
        rc, _, err = run_cli(["run", EX1, "--plant", "kinematic", "--duration", "1", "--out", disk / "o"], capsys)
        assert_one_line_error(rc, err)
        assert "Read-only file system" in err


# -- property-based: mutated scenarios and argument lists -----------------------------------------------------
KEYS = [
    "run.duration_s",
    "run.seed",
    "network.comm_range_m",
    "network.safety_distance_m",
    "sensing.sigma0_m",
    "timing.physics_timestep_s",
    "timing.sensor_period_s",
    "uavs.initial_speed_mps",
    "uavs.positions_m",
    "target.initial_position_m",
    "control.accel_limits_mps2",
    "estimation.consensus_gain",
    "mujoco.altitude_m",
    "nope.key",
    "run.nope",
    "uavs.grid",
]
VALUES = st.one_of(
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=8),
    st.lists(st.floats(-1e3, 1e3), max_size=3),
    st.sampled_from(["[[0, 0], [0, 1e9]]", "{count = 3}", "inf", "nan", "-1", "1e400", "'x'"]),
)


def _toml_value(v):
    if isinstance(v, str):
        return v if v[:1] in "[{'" or v in ("inf", "nan", "-1", "1e400") else repr(v).replace("'", '"')
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == float("inf") else "-inf" if v == float("-inf") else repr(v))
    return repr(v)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    key=st.sampled_from(KEYS),
    value=VALUES,
    drop=st.sampled_from(["", "[uavs]", "[network]", "[run]"]),
    encoding=st.sampled_from(["utf-8", "utf-8", "utf-16", "utf-8-sig", "cp1252"]),
    cut=st.sampled_from([None, None, 0.3, 0.7]),
)
def test_mutated_scenarios_run_or_fail_in_one_line(key, value, drop, encoding, cut, tmp_path_factory, capsys):
    text = GOOD
    if drop and drop in text:
        start = text.index(drop)
        end = text.find("\n[", start + 1)
        text = text[:start] + (text[end:] if end > 0 else "")
    if cut is not None:  # a file cut short
        text = text[: int(len(text) * cut)]
    d = tmp_path_factory.mktemp("m")
    p = d / "s.toml"
    p.write_bytes((text + "# café\n").encode(encoding))
    rc, out, err = run_cli(
        [
            "run",
            p,
            "--plant",
            "kinematic",
            "--duration",
            "0.5",
            "--no-progress",
            "--set",
            f"{key}={_toml_value(value)}",
            "--out",
            d / "o",
        ],
        capsys,
    )
    assert rc in (0, 2), err
    assert "internal" not in err and "Traceback" not in err
    if rc:
        assert_one_line_error(rc, err)
        assert not (d / "o" / "summary.json").exists()
    left = list((d / "o").glob("*.partial")) if (d / "o").exists() else []
    assert all(x.name in err for x in left), (left, err)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    args=st.lists(
        st.sampled_from(
            [
                "run",
                "render",
                "analyze",
                "export",
                "sweep",
                "fidelity",
                "scenario",
                "recover",
                str(EX1),
                "--out",
                "--duration",
                "--seed",
                "--set",
                "x=1",
                "-1",
                "abc",
                "1.5",
                "--plant",
                "kinematic",
                "--video",
                "--fps",
                "--format",
                "--help",
                "--no-mcap",
                "--grid",
                "a=1,2",
                "--seeds",
                "0",
                "--engine",
                "--nope",
                "",
            ]
        ),
        max_size=6,
    )
)
def test_argument_lists_never_fail_internally(args, tmp_path_factory, capsys):
    os.chdir(tmp_path_factory.mktemp("cwd"))  # whatever they write, they write here
    if "run" in args or "sweep" in args or "fidelity" in args:
        args = [*args, "--duration", "0.2"] if "--duration" not in args else args
    rc, out, err = run_cli(args, capsys)
    assert rc in (0, 1, 2), err
    assert "internal" not in err and "Traceback" not in err
    if rc == 1:  # only a sweep's failed runs exit 1, and they say so on stdout
        assert "failed" in out
    os.chdir(ROOT)


# -- signals -------------------------------------------------------------------------------------------------
def _start(args, tmp_path, **kw):
    cmd = [
        sys.executable,
        "-m",
        "mjtrack",
        "run",
        str(EX1),
        "--duration",
        "3000",
        "--out",
        str(tmp_path),
        "--plant",
        "kinematic",
        *args,
    ]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _wait_for(path: Path, seconds=60.0):
    deadline = time.time() + seconds
    while not path.exists() and time.time() < deadline:
        time.sleep(0.05)
    assert path.exists(), path


@pytest.mark.slow
@pytest.mark.parametrize("to", ["process", "group"])
def test_sigterm_finalises_and_exits_143(tmp_path, to):
    """SIGTERM to the process (``kill``) or to its whole process group (what
    ``timeout`` and batch schedulers do: the recorder workers get it too)."""
    from mjtrack.analysis.logs import iter_ticks, read_end

    p = _start([], tmp_path, start_new_session=to == "group")
    _wait_for(tmp_path / "run.mcap.partial")
    time.sleep(1.5)
    if to == "group":
        os.killpg(p.pid, signal.SIGTERM)
    else:
        p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    assert err.strip().startswith("error: SIGTERM: stopped at t =") and "Traceback" not in err
    assert "finalised (completed = false)" in err and not list(tmp_path.glob("*.partial"))
    end = read_end(tmp_path / "run.mcap")
    assert not end.completed and end.reason == "stopped by SIGTERM" and end.ticks > 10
    assert sum(1 for _ in iter_ticks(tmp_path / "run.mcap")) == end.ticks


def test_a_ctrl_c_that_a_library_turned_into_its_own_error_is_an_interrupt(monkeypatch, capsys):
    """Ctrl-C during a C extension's import (``import mujoco`` at a command's
    start) surfaces as an ImportError raised from the KeyboardInterrupt: it is
    an interrupt (130), not an internal error."""

    def cut_import(*args, **kwargs):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as e:
            raise ImportError("initialization of _functions raised unreported exception") from e

    monkeypatch.setattr("mjtrack.cli.app", cut_import)
    rc, _, err = run_cli(["scenario", EX1], capsys)
    assert_one_line_error(rc, err, code=130)
    assert err.strip() == "error: interrupted"


@pytest.mark.parametrize("how", ["signal", "import error"])
def test_a_ctrl_c_while_the_command_starts_exits_130(tmp_path, how):
    """SIGINT while the console script is still importing the CLI (here: as it
    imports typer), as itself or as the ImportError a C extension's import makes
    of it: one line, status 130, no traceback."""
    script = tmp_path / "start.py"
    script.write_text(
        textwrap.dedent(f"""
            import builtins, signal, sys
            real = builtins.__import__
            def cut():
                if {how == "signal"}:
                    signal.raise_signal(signal.SIGINT)
                try:
                    raise KeyboardInterrupt
                except KeyboardInterrupt as e:
                    raise ImportError("initialization of a module cut short") from e
            def imp(name, *a, **k):
                if name == "typer":
                    cut()
                return real(name, *a, **k)
            builtins.__import__ = imp
            from mjtrack.__main__ import main
            sys.exit(main())
        """)
    )
    p = subprocess.run([sys.executable, str(script), "scenario", str(EX1)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 130, p.stderr
    assert p.stderr.strip() == "error: interrupted", p.stderr


@pytest.mark.slow
def test_sigterm_to_render_and_analyze_exits_143_naming_what_is_left(tmp_path):
    """Typer turns any KeyboardInterrupt (SIGTERM's RunInterrupted is one) into a
    bare 130 "interrupted": the command now says SIGTERM, exits 143, and render
    names the video it leaves incomplete."""
    from mjtrack.record import Recorders

    mjtrack.Simulation(mjtrack.load_scenario(EX1), "kinematic").run([Recorders(tmp_path, ("mcap",))])
    out = tmp_path / "v.mp4"
    p = subprocess.Popen(
        [sys.executable, "-m", "mjtrack", "render", str(tmp_path / "run.mcap"), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    _wait_for(tmp_path / "v.mp4.partial")
    time.sleep(1.0)  # (into the rendering, which takes 10-30 s here for this 60 s log)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    assert err.strip().splitlines()[-1] == f"error: {out}: stopped by SIGTERM; incomplete: {out}.partial", err
    p = subprocess.Popen(
        [sys.executable, "-m", "mjtrack", "analyze", str(tmp_path / "run.mcap"), "--out", str(tmp_path / "an")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    _wait_for(tmp_path / "an")  # (made as the analysis starts: past the imports, the handlers in place)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143 and err.strip().endswith("stopped by SIGTERM"), err


RECORD_SCRIPT = textwrap.dedent("""
    import os, sys, mjtrack
    from mjtrack.record import Recorders
    s = mjtrack.load_scenario(sys.argv[1]).with_overrides({"run.duration_s": 3000.0})
    out = sys.argv[2]
    class Count:  # the ticks every consumer has been handed, written where the test can read them
        def start(self, header): self.fd = os.open(out + "/ticks", os.O_WRONLY | os.O_CREAT)
        def __call__(self, rec): os.pwrite(self.fd, b"%12d" % (rec.k + 1), 0)
        def finish(self, end): pass
    # (Count first: it is handed each tick before the recorders are, so the count
    # is never behind what reached the log)
    mjtrack.Simulation(s, "kinematic").run([Count(), Recorders(out)])
""")


@pytest.mark.slow
def test_a_hard_kill_loses_at_most_two_batches(tmp_path):
    """SIGKILL to the whole process group (no handler runs): the .partial log
    holds every tick but those not yet shipped to the worker (at most the batch
    being filled and one in flight: 2 x 25 ticks); ``mjtrack recover`` turns it
    into a log that a stock MCAP reader opens."""
    from mcap.reader import make_reader

    p = subprocess.Popen([sys.executable, "-c", RECORD_SCRIPT, str(EX1), str(tmp_path)], start_new_session=True)
    _wait_for(tmp_path / "run.mcap.partial")
    time.sleep(3.0)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=30)
    time.sleep(0.5)
    done = int((tmp_path / "ticks").read_bytes())
    rc = main(["recover", str(tmp_path / "run.mcap.partial")])
    assert rc == 0
    with open(tmp_path / "run.mcap", "rb") as f:
        r = make_reader(f)
        counts = r.get_summary().statistics.channel_message_counts
        topics = {c.id: c.topic for c in r.get_summary().channels.values()}
        recovered = {topics[c]: n for c, n in counts.items()}["/uavs/state"]
        md = {m.name: m.metadata for m in r.iter_metadata()}
    assert md["mjtrack.end"]["completed"] == "false"
    lost = done - recovered
    print(f"hard kill: {done} ticks done, {recovered} recovered, {lost} lost")
    assert 0 <= lost <= 2 * 25, (done, recovered)


@pytest.mark.slow
def test_a_hard_kill_of_the_loop_alone_leaves_a_log_that_says_so(tmp_path):
    """SIGKILL to the simulation's process only: its recorder worker notices
    that its parent has gone and finalises run.mcap, which says why it ends."""
    from mjtrack.analysis.logs import read_end

    p = subprocess.Popen([sys.executable, "-c", RECORD_SCRIPT, str(EX1), str(tmp_path)], start_new_session=True)
    _wait_for(tmp_path / "run.mcap.partial")
    time.sleep(1.0)
    p.kill()
    p.wait(timeout=30)
    _wait_for(tmp_path / "run.mcap", 30)
    end = read_end(tmp_path / "run.mcap")
    assert not end.completed and "ended without closing the log" in (end.reason or ""), end


LEFT_OPEN = textwrap.dedent("""
    import pathlib, sys, time, mjtrack
    from mjtrack.record import Recorders
    s = mjtrack.load_scenario(sys.argv[1])
    parts = mjtrack.Simulation(s, "kinematic").build()
    rec = Recorders(sys.argv[2], ("mcap",))
    rec.start(parts.header)  # and never finished
    while not (pathlib.Path(sys.argv[2]) / "run.mcap.partial").exists():  # (its worker has opened the log)
        time.sleep(0.05)
""")


def test_a_script_that_leaves_recorders_open_still_exits(tmp_path):
    """Their workers ignore SIGTERM, which is how multiprocessing stops daemon
    processes at exit: the recorders close them first, and the log is finalised."""
    from mjtrack.analysis.logs import read_end

    p = subprocess.run([sys.executable, "-c", LEFT_OPEN, str(EX1), str(tmp_path)], timeout=60, capture_output=True)
    assert p.returncode == 0, p.stderr
    assert not read_end(tmp_path / "run.mcap").completed and not list(tmp_path.glob("*.partial"))


def test_a_recovery_that_fails_leaves_the_partial_log_as_it_was(tmp_path, capsys, monkeypatch):
    """recover writes beside its input, not over it: on a full disk (simulated)
    run.mcap.partial is still there, byte for byte; after a recovery that
    succeeds it is gone, replaced by run.mcap, and the command says so."""
    import shutil

    from mcap.writer import Writer

    from mjtrack.record import Recorders

    s = mjtrack.load_scenario(EX1).with_overrides({"run.duration_s": 3.0})
    (tmp_path / "run").mkdir()
    mjtrack.Simulation(s, "kinematic").run([Recorders(tmp_path / "run", ("mcap",))])
    part = tmp_path / "run.mcap.partial"
    shutil.copyfile(tmp_path / "run" / "run.mcap", part)
    before = part.read_bytes()

    def full(self):
        raise OSError(errno.ENOSPC, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr(Writer, "finish", full)
        rc, _, err = run_cli(["recover", part], capsys)
    assert_one_line_error(rc, err)
    assert "No space left on device" in err and part.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "run.mcap.partial"]  # nothing half-written
    rc, out, _ = run_cli(["recover", part], capsys)
    assert rc == 0 and "it replaces run.mcap.partial, now removed" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "run.mcap"]
    shutil.copyfile(tmp_path / "run" / "run.mcap", part)  # a partial beside a log of its name: not replaced unasked
    kept = (tmp_path / "run.mcap").read_bytes()
    rc, _, err = run_cli(["recover", part], capsys)
    assert_one_line_error(rc, err)
    assert "run.mcap: exists already" in err and (tmp_path / "run.mcap").read_bytes() == kept
    part.unlink()
    rc, _, err = run_cli(["recover", tmp_path / "run" / "run.mcap"], capsys)  # a complete log: said, nothing written
    assert_one_line_error(rc, err)
    assert "a complete, undamaged log (every chunk's CRC and the index's checked): nothing to recover" in err
    assert not list((tmp_path / "run").glob("*.recovered.mcap"))


def _damaged_copy(log: Path, dst: Path, chunk: int) -> None:
    """``log`` with one bit flipped in the middle of its ``chunk``-th chunk (bit rot)."""
    from mcap.reader import make_reader

    with open(log, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = bytearray(log.read_bytes())
    c = chunks[chunk]
    data[c.chunk_start_offset + c.chunk_length // 2] ^= 0x10
    dst.write_bytes(bytes(data))


def test_recover_trims_to_the_ticks_every_per_tick_topic_holds_shadows_included(tmp_path, capsys):
    """A cut log whose shadow estimator's topic holds one tick fewer than the
    others: the rebuilt log keeps the ticks every per-tick topic has (the shadow
    topics were left out of that count), so it reads back whole, no tick dropped."""
    import warnings

    from mcap.reader import make_reader
    from mcap.writer import Writer

    from mjtrack.record import Recorders

    s = mjtrack.load_scenario(EX1).with_overrides({"run.duration_s": 5.0, "estimation.shadow": ["local"]})
    (tmp_path / "run").mkdir()
    mjtrack.Simulation(s, "kinematic").run([Recorders(tmp_path / "run", ("mcap",))])
    part = tmp_path / "run.mcap.partial"
    with open(tmp_path / "run" / "run.mcap", "rb") as f, open(part, "wb") as out:
        r = make_reader(f)
        last = max(m.log_time for _, c, m in r.iter_messages(topics=["/estimators/local"]))
        w = Writer(out)
        w.start()
        ids: dict = {}
        for schema, channel, m in r.iter_messages(log_time_order=False):
            if channel.topic == "/estimators/local" and m.log_time == last:
                continue  # (cut: the shadow's last tick did not reach the disk)
            if channel.id not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid, channel.metadata)
            w.add_message(ids[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
        for md in r.iter_metadata():
            if md.name != "mjtrack.end":
                w.add_metadata(md.name, md.metadata)
        for a in r.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.finish()
    rc, out, err = run_cli(["recover", part], capsys)
    assert rc == 0 and "recovered 49 ticks" in out, (out, err)
    from mjtrack.analysis.runlog import load_run

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run = load_run(tmp_path / "run.mcap")
    assert len(run.t) == 49 and run.ticks.estimator("local").error.shape[0] == 49
    said = [str(w.message) for w in caught]
    assert not [m for m in said if "ticks" in m and "cut short" not in m and "completed" not in m], said


def test_damage_in_the_middle_of_a_log_is_never_read_as_data(tmp_path, capsys):
    """A bit flipped inside a chunk (where zstd alone often decodes it to other
    numbers): ``recover`` keeps the ticks before the damaged chunk, copies none
    of it, warns and keeps the .partial; ``analyze`` of a complete log with the
    same damage fails in one line. Read back with the ``mcap`` package's reader."""
    from mcap.reader import make_reader

    from mjtrack.record import Recorders

    s = mjtrack.load_scenario(EX1).with_overrides({"run.duration_s": 10.0})
    (tmp_path / "run").mkdir()
    mjtrack.Simulation(s, "kinematic").run([Recorders(tmp_path / "run", ("mcap",))])
    log = tmp_path / "run" / "run.mcap"

    def messages(path):
        with open(path, "rb") as f:
            return {(c.topic, m.log_time, m.sequence): m.data for _, c, m in make_reader(f).iter_messages()}

    whole = messages(log)
    part = tmp_path / "run.mcap.partial"
    _damaged_copy(log, part, chunk=2)
    rc, out, err = run_cli(["recover", part], capsys)
    assert rc == 0 and "recovered 50 ticks" in out, (out, err)
    assert err.startswith(f"warning: {part}: damaged before its end (") and "run.mcap.partial is kept" in err
    assert part.exists()  # (the rest of the file is after the damage)
    got = messages(tmp_path / "run.mcap")
    assert got and all(whole[k] == v for k, v in got.items())  # nothing changed slipped through
    _damaged_copy(log, tmp_path / "bad.mcap", chunk=2)
    rc, _, err = run_cli(["analyze", tmp_path / "bad.mcap", "--out", tmp_path / "an"], capsys)
    assert_one_line_error(rc, err)
    assert "bad.mcap: unreadable after t =" in err and "crc" in err.lower() and "mjtrack recover" in err
    rc, out, err = run_cli(["recover", tmp_path / "bad.mcap"], capsys)  # (complete but damaged: what is readable)
    assert rc == 0 and "recovered 50 ticks" in out and "bad.mcap is kept" in err
    assert messages(tmp_path / "bad.recovered.mcap") == got
    # damage in the first chunk, which holds the first links message the header is read with: one line
    # naming the file too (it was "internal: CRCValidationError", exit 1)
    _damaged_copy(log, tmp_path / "start.mcap", chunk=0)
    for cmd in (["analyze", tmp_path / "start.mcap", "--out", tmp_path / "an0"], ["render", tmp_path / "start.mcap"]):
        rc, _, err = run_cli(cmd, capsys)
        assert_one_line_error(rc, err)
        assert "start.mcap: unreadable at its start: CRCValidationError" in err, err
        assert "(damaged before its first tick)" in err and "mjtrack recover" not in err, err  # (it has nothing)
    with pytest.raises(mjtrack.analysis.LogError, match="unreadable at its start"):
        mjtrack.analysis.load_run(tmp_path / "start.mcap")
    # recover says why it has nothing (it said "no complete tick reached the disk", of a file written whole)
    rc, _, err = run_cli(["recover", tmp_path / "start.mcap"], capsys)
    assert_one_line_error(rc, err)
    assert "start.mcap: damaged before its first complete tick (" in err and "nothing to recover" in err, err
    # a complete MCAP of another tool is not "a complete, undamaged log": not mjtrack's, as analyze says
    from mcap.writer import Writer

    with open(tmp_path / "other.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        w.add_message(w.register_channel("/x", "json", 0), 0, b"{}", 0)
        w.finish()
    rc, _, err = run_cli(["recover", tmp_path / "other.mcap"], capsys)
    assert_one_line_error(rc, err)
    assert "other.mcap: not an mjtrack run log" in err, err


def test_a_log_damaged_in_its_index_alone_reads_and_recovers_whole(tmp_path, capsys):
    """Bytes changed in the summary section (its copy of the schemas, here a field's name), every data chunk
    sound: the index is not trusted (its CRC), the log reads record by record with a warning, every tick as
    the sound log's, and ``recover`` rebuilds it whole (it said "a complete, undamaged log", while reading it
    said "unreadable", each sending the user to the other). Read back with the ``mcap`` package's reader."""
    import warnings

    import numpy as np
    from mcap.reader import make_reader

    from mjtrack.record import Recorders

    s = mjtrack.load_scenario(EX1).with_overrides({"run.duration_s": 6.0})
    (tmp_path / "run").mkdir()
    mjtrack.Simulation(s, "kinematic").run([Recorders(tmp_path / "run", ("mcap",))])
    log = tmp_path / "run" / "run.mcap"
    data = bytearray(log.read_bytes())
    with open(log, "rb") as f:
        footer = make_reader(f).get_summary()
    assert footer is not None
    start = int.from_bytes(data[-8 - 20 : -8 - 12], "little")  # the footer's summary_start
    at = data.index(b"centre_target_distance", start)  # (in the summary's copy of the TeamMetrics schema)
    data[at + 8 : at + 10] = b"\x7f\x7f"
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    sound = mjtrack.load_run(log)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = mjtrack.load_run(bad)
    assert any("its index is damaged (the summary section's CRC does not match)" in str(w.message) for w in caught)
    assert got.end is not None and got.end.completed
    for name in sound.fields:
        np.testing.assert_array_equal(getattr(got, name), getattr(sound, name), err_msg=name)
    rc, out, err = run_cli(["recover", bad], capsys)
    assert rc == 0 and f"recovered {len(sound.t)} ticks" in out, (out, err)
    assert "the summary section (the index) is damaged" in err
    with open(tmp_path / "bad.recovered.mcap", "rb") as f:
        r = make_reader(f, validate_crcs=True)
        n = sum(1 for _ in r.iter_messages())
    with open(log, "rb") as f:
        assert n == sum(1 for _ in make_reader(f).iter_messages())
    back = mjtrack.load_run(tmp_path / "bad.recovered.mcap")
    assert back.end.completed  # (its own end record: the run was not killed)
    np.testing.assert_array_equal(back.mean_error, sound.mean_error)
    # damage that the mcap reader itself trips over (it raised before the CRC was looked at, and the
    # warning said "cut short?"): the first byte of the summary whose change makes it raise
    from mcap.reader import SeekingReader

    for at in range(start, len(data) - 8):
        hit = bytearray(log.read_bytes())
        hit[at] ^= 0xFF
        worse = tmp_path / "worse.mcap"
        worse.write_bytes(bytes(hit))
        try:
            with open(worse, "rb") as f:
                SeekingReader(f).get_summary()
        except Exception:
            break
    else:
        pytest.fail("no summary byte makes the mcap reader raise")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = mjtrack.load_run(worse)
    assert any("its index is damaged" in str(w.message) for w in caught), [str(w.message) for w in caught]
    np.testing.assert_array_equal(got.mean_error, sound.mean_error)


# -- numerical divergence ------------------------------------------------------------------------------------
def _nan_after(monkeypatch, k_bad: int):
    """Make the sensors return NaN from tick k_bad on (a stand-in for a diverging run)."""
    import numpy as np

    from mjtrack.core.sensing import PositionSensor

    real = PositionSensor.measure
    calls = {"k": 0}

    def measure(self, q, x):
        z, rho = real(self, q, x)
        calls["k"] += 1
        if calls["k"] > k_bad:
            z = z.copy()
            z[1] = np.nan
        return z, rho

    monkeypatch.setattr(PositionSensor, "measure", measure)


def test_a_run_that_turns_nan_stops_and_says_where(monkeypatch, example1):
    from mjtrack.sim.loop import NonFiniteState, Simulation

    _nan_after(monkeypatch, 30)
    sim = Simulation(example1, "kinematic")
    with pytest.raises(NonFiniteState, match=r"t = 3.0 s: the estimate x_hat of UAV 1 is not finite"):
        sim.run()
    assert not sim.end.completed and sim.end.ticks == 30 and "NonFiniteState" in sim.end.reason


def test_the_cli_reports_a_nan_run_in_one_line_and_finalises_its_logs(monkeypatch, tmp_path, capsys):
    from mjtrack.analysis.logs import read_end

    _nan_after(monkeypatch, 30)
    rc, _, err = run_cli(["run", EX1, "--plant", "kinematic", "--out", tmp_path], capsys)
    assert_one_line_error(rc, err)
    assert "the run diverged: t = 3.0 s" in err and "finalised (completed = false)" in err
    end = read_end(tmp_path / "run.mcap")
    assert not end.completed and end.ticks == 30 and not (tmp_path / "summary.json").exists()


def test_the_benchmark_refuses_a_section_it_does_not_have(capsys):
    """--only 15 ran nothing and exited 0."""
    from mjtrack.experiments.bench import main as bench

    for only in ("15", "0,3"):
        with pytest.raises(SystemExit) as e:
            bench(["--only", only])
        assert e.value.code == 2
        assert "the sections are 1 to 14" in capsys.readouterr().err


def test_recover_of_a_directory_or_nothing_is_one_line(tmp_path, capsys):
    """An empty path ('.') or a directory: said before an output name is derived from it
    (it ended in "internal: ValueError: PosixPath('.') has an empty name")."""
    for arg, why in (("", "an empty path; name a file"), (tmp_path, "is a directory"), (tmp_path / "x", "no such")):
        rc, _, err = run_cli(["recover", arg], capsys)
        assert_one_line_error(rc, err)
        assert why in err and "internal" not in err, err


@contextlib.contextmanager
def _held_elsewhere(d: Path):
    """Another process holding ``d`` with :func:`mjtrack.cli.common.claimed`, as a running mjtrack would."""
    code = (
        "import sys, time; from pathlib import Path; from mjtrack.cli.common import claimed\n"
        "with claimed(Path(sys.argv[1]), 'busy'): print('held', flush=True); time.sleep(60)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code, str(d)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        yield
    finally:
        holder.kill()
        holder.wait()


def test_a_directory_another_run_writes_into_is_refused(tmp_path, capsys):
    """A second ``run --out D`` while a run writes into D, and ``recover`` of
    that run's live .partial, are one line each, and D is left alone (two runs
    wrote into one run.mcap.partial; recover deleted the live file). The lock
    is taken here by a separate process holding D, as a running mjtrack would;
    two runs one after the other in one process are not refused (the lock
    must not stay with the recorders' forked workers)."""
    out = tmp_path / "d"
    out.mkdir()
    live = out / "run.mcap.partial"
    live.write_bytes(b"\x89MCAP0\r\n")  # (a run's log as it starts)
    with _held_elsewhere(out):
        rc, _, err = run_cli(["run", EX1, "--duration", "1", "--plant", "kinematic", "--out", out], capsys)
        assert_one_line_error(rc, err)
        assert "another mjtrack command is writing into this directory;" in err, err
        rc, _, err = run_cli(["recover", live], capsys)
        assert_one_line_error(rc, err)
        assert "still writing" in err and live.read_bytes() == b"\x89MCAP0\r\n", err
        assert sorted(p.name for p in out.iterdir()) == ["run.mcap.partial"]
    live.unlink()  # (the holder gone, the directory is free again)
    rc, _, err = run_cli(["run", EX1, "--duration", "1", "--plant", "kinematic", "--out", out], capsys)
    assert rc == 0, err
    assert (out / "summary.json").is_file() and not list(out.glob(".*"))
    rc, _, err = run_cli(["run", EX1, "--duration", "1", "--out", out], capsys)  # (recorders on: their workers)
    assert rc == 0, err
    rc, _, err = run_cli(["run", EX1, "--duration", "1", "--out", out], capsys)
    assert rc == 0, err


def test_the_out_lock_is_the_directory_not_its_spelling(tmp_path, capsys, monkeypatch):
    """The lock is the directory's (device, inode): held through a symlink to
    it, the directory is busy under its own name too, and recover of a link to
    the live .partial is refused; a file system without locks (ENOLCK) runs
    unlocked instead of calling every directory busy."""
    import errno
    import fcntl

    from mjtrack.cli.common import claimed

    out = tmp_path / "d"
    out.mkdir()
    (tmp_path / "alias").symlink_to(out)
    live = out / "run.mcap.partial"
    live.write_bytes(b"\x89MCAP0\r\n")
    (tmp_path / "link.partial").symlink_to(live)
    with _held_elsewhere(tmp_path / "alias"):
        rc, _, err = run_cli(["run", EX1, "--duration", "1", "--plant", "kinematic", "--out", out], capsys)
        assert_one_line_error(rc, err)
        rc, _, err = run_cli(["recover", tmp_path / "link.partial"], capsys)
        assert_one_line_error(rc, err)
        assert "still writing" in err and live.exists(), err

    def no_locks(fd, how):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "lockf", no_locks)
    with claimed(out, "busy"):  # (no lock to be had: not "busy")
        pass
