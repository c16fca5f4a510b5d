"""A user's first hour: progress while it works, honest times, plain help, readable
TOML, colours that cannot be confused, and set-up that says what it installs."""

from __future__ import annotations

import io
import json
import math
import os
import re
import shutil
import subprocess
import sys
import threading
import time
import tomllib

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT, SCENARIOS

import mjtrack
from mjtrack.cli import main
from mjtrack.progress import Progress, duration, print_line, progress_mode, sig
from mjtrack.record import Recorders
from mjtrack.style import INITIAL_LINK_RGBA, OTHER_LINK_RGBA, TARGET_RGBA, uav_colours

EX1 = str(EXAMPLES[0])


# -- the progress display ------------------------------------------------------------
def test_sig_gives_two_significant_digits_without_exponents():
    assert [sig(x) for x in (1.434, 1.45, 584.0, 0.0456, 1e5, 9.96, 0.0, 14.0, 0.999)] == [
        "1.4", "1.4", "580", "0.046", "100000", "10", "0", "14", "1.0",
    ]  # fmt: skip
    assert sig(1.434, 3) == "1.43" and sig(float("nan")) == "nan"
    assert [duration(x) for x in (7, 724, 3723, -1)] == ["0:07", "12:04", "1:02:03", "?"]


def test_progress_mode_follows_the_terminal_and_the_environment(monkeypatch):
    monkeypatch.delenv("MJTRACK_PROGRESS", raising=False)

    class Tty(io.StringIO):
        def isatty(self):
            return True

    assert progress_mode(True, Tty()) == "bar" and progress_mode(True, io.StringIO()) == "lines"
    assert progress_mode(False, Tty()) == "off"
    monkeypatch.setenv("MJTRACK_PROGRESS", "off")
    assert progress_mode(True, Tty()) == "off"
    monkeypatch.setenv("MJTRACK_PROGRESS", "bar")
    assert progress_mode(True, io.StringIO()) == "bar" and progress_mode(False, io.StringIO()) == "off"


@pytest.mark.parametrize("every", ["0", "-1", "abc", "nan", "inf"])
def test_a_progress_setting_not_understood_is_said_once_and_not_used(monkeypatch, every):
    """MJTRACK_PROGRESS_EVERY=0 printed a line on every update (176095 lines for a
    30 s run), a word was an internal error: now a warning, once, and the default."""
    import mjtrack.progress as P

    monkeypatch.setattr(P, "_warned", set())
    monkeypatch.setenv("MJTRACK_PROGRESS_EVERY", every)
    monkeypatch.setenv("MJTRACK_PROGRESS", "loud")
    with pytest.warns(P.ProgressSettingWarning) as got:
        for _ in range(3):
            p = P.Progress("x", 1.0, stream=io.StringIO())
            assert p.every == P.LINE_EVERY_S and p.mode == "lines"
            p.close()
    assert sorted(str(w.message).split("=")[0] for w in got) == ["MJTRACK_PROGRESS", "MJTRACK_PROGRESS_EVERY"]
    monkeypatch.setenv("MJTRACK_PROGRESS_EVERY", "2.5")
    assert P.line_interval() == 2.5


def test_bar_draws_at_once_moves_on_its_own_and_stays_on_screen():
    out = io.StringIO()
    t0 = time.perf_counter()
    bar = Progress("job", 60.0, counts=lambda d, t: f"{d:.0f}/{t:.0f} s", mode="bar", stream=out)
    assert out.getvalue().startswith("\rjob    0%") and time.perf_counter() - t0 < 0.1  # drawn when made
    bar.update(15.0, note="working")
    time.sleep(0.45)  # redrawn by its own thread (the elapsed time moves even when the work does not)
    frames = out.getvalue().split("\r")
    assert len(frames) >= 3 and "25%" in frames[-1] and "15/60 s, working" in frames[-1]
    bar.write("warning: something")  # a whole line above the bar, then the bar again
    assert "\r\x1b[Kwarning: something\n\rjob" in out.getvalue()
    bar.update(60.0)
    bar.close("done")
    last = out.getvalue().split("\r")[-1]
    assert last.startswith("job  100%") and "60/60 s, done" in last and last.endswith("\n")
    n = len(out.getvalue())
    time.sleep(0.3)
    assert len(out.getvalue()) == n  # nothing after close


def test_lines_come_every_few_seconds_and_not_at_all_for_a_short_task():
    out = io.StringIO()
    bar = Progress("job", 10, mode="lines", stream=out, every=0.15)
    for k in range(10):
        bar.update(k + 1)
        time.sleep(0.05)
    bar.close("done")
    lines = out.getvalue().splitlines()
    assert len(lines) >= 3 and all(x.startswith("progress: job ") for x in lines)
    assert "\r" not in out.getvalue() and "100%" in lines[-1] and "10/10, done" in lines[-1]
    quiet = io.StringIO()
    Progress("quick", 1, mode="lines", stream=quiet, every=10).close("done")
    off = io.StringIO()
    p = Progress("off", 1, mode="off", stream=off)
    p.update(1)
    p.close()
    assert quiet.getvalue() == "" and off.getvalue() == ""


def test_warnings_go_above_an_open_bar(capsys):
    bar = Progress("job", 1, mode="bar", stream=sys.stderr)
    print_line("warning: careful")
    bar.close()
    err = capsys.readouterr().err
    assert "\r\x1b[Kwarning: careful\n" in err
    print_line("warning: no bar now")
    assert capsys.readouterr().err == "warning: no bar now\n"


# -- commands: progress within a second, honest times -----------------------------------
def _run_cli(args, env_extra=None, cwd=ROOT):
    """Run ``python -m mjtrack ARGS``; returns (rc, stdout, stderr, seconds to the first '%' on stderr, wall s)."""
    env = dict(os.environ, **(env_extra or {}))
    t0 = time.perf_counter()
    p = subprocess.Popen(
        [sys.executable, "-m", "mjtrack", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        cwd=cwd,
    )
    first: list[float] = []
    chunks: list[bytes] = []

    def read_err():
        while True:
            b = p.stderr.read1(65536)
            if not b:
                return
            if not first and b"%" in b:
                first.append(time.perf_counter() - t0)
            chunks.append(b)

    th = threading.Thread(target=read_err)
    th.start()
    out = p.stdout.read().decode()
    p.wait()
    th.join()
    wall = time.perf_counter() - t0
    return p.returncode, out, b"".join(chunks).decode(errors="replace"), (first[0] if first else None), wall


@pytest.mark.slow
def test_a_run_shows_progress_within_a_second_and_reports_honest_times(tmp_path):
    best, floor = None, math.inf
    for k in range(3):  # the best of three (a shared machine: 0.43 s quiet, up to 1.5 s under load)
        rc, out, err, first, wall = _run_cli(
            ["run", EX1, "--out", tmp_path / f"r{k}"], {"MJTRACK_PROGRESS": "bar", "COLUMNS": "120"}
        )
        assert rc == 0, err
        best = first if best is None else min(best, first)
        t0 = time.perf_counter()  # the import floor under the same load, interleaved (0.3 s quiet, 1.0 s at load 4)
        subprocess.run([sys.executable, "-c", "import numpy, scipy.spatial, mujoco"], check=True)
        floor = min(floor, time.perf_counter() - t0)
    # within a second, or, where the machine is so loaded that importing numpy and MuJoCo alone takes
    # most of one, within 0.6 s of that floor
    assert best is not None and best < max(1.0, floor + 0.6), f"first progress after {best} s (floor {floor} s)"
    assert "100%" in err.split("\r")[-1] and "60.0/60.0 s sim, done" in err
    # The summary: the loop's time and the whole command's, each with its real-time factor.
    m = re.search(r"loop ([\d.]+) s \(([\d.]+)x real time\), whole command ([\d.]+) s \(([\d.]+)x real time\)", out)
    assert m, out
    loop_s, loop_x, cmd_s, cmd_x = map(float, m.groups())
    summary = json.loads((tmp_path / "r2" / "summary.json").read_text())
    assert loop_s == pytest.approx(summary["wall_time_s"], rel=0.01)
    assert loop_x == float(sig(60.0 / summary["wall_time_s"])) and cmd_x == float(sig(60.0 / cmd_s))
    for x in (m.group(2), m.group(4)):  # two significant digits
        assert len(x.replace(".", "").lstrip("0").rstrip("0") or "0") <= 2, x
    assert cmd_s > loop_s and 0.7 * wall - 0.1 < cmd_s <= wall + 0.05, (cmd_s, wall)


@pytest.mark.slow
@pytest.mark.video
def test_one_bar_goes_on_through_the_video_drain(tmp_path):
    rc, out, err, first, wall = _run_cli(
        [
            "run", EX1, "--plant", "kinematic", "--duration", "6", "--out", tmp_path, "--video",
            "--resolution", "320x240", "--fps", "10",
        ],
        {"MJTRACK_PROGRESS": "lines", "MJTRACK_PROGRESS_EVERY": "0.2"},
    )  # fmt: skip
    assert rc == 0, err
    lines = [x for x in err.splitlines() if x.startswith("progress: ")]
    got = [re.search(r"(\d+)%.*sim ([\d.]+)/6.0 s, video (\d+)/60 frames", x) for x in lines]
    assert all(got), lines
    pct = [int(g.group(1)) for g in got]
    assert pct == sorted(pct) and pct[-1] == 100 and lines[-1].endswith(("done", "elapsed")), lines
    drain = [g for g in got if float(g.group(2)) == 6.0 and int(g.group(3)) < 60]
    assert drain and any("rendering the last frames" in x for x in lines), lines  # the loop had ended
    # the bar shows early (in the command's first half: a fixed bound in seconds fails on a loaded machine)
    assert int(got[-1].group(3)) == 60 and first is not None and first < 0.5 * wall, (first, wall)
    assert "whole command" in out


@pytest.mark.video
def test_render_counts_frames(tmp_path, monkeypatch, capsys):
    mjtrack.Simulation(mjtrack.load_scenario(EXAMPLES[0]), "kinematic", duration_s=3.0).run(
        [Recorders(tmp_path, ("mcap",))]
    )
    monkeypatch.setenv("MJTRACK_PROGRESS", "bar")
    args = ["render", str(tmp_path / "run.mcap"), "--resolution", "160x120", "--fps", "10", "--camera", "topdown"]
    rc = main(args)
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    last = cap.err.split("\r")[-1]
    assert "100%" in last and "30/30 frames, done" in last, cap.err
    assert "30 frames at 10 fps" in cap.out and "frames/s over the whole command" in cap.out
    # by default beside the log, not over the run's own run.mp4 and run.png; a .partial log's too
    assert (tmp_path / "run_render.mp4").stat().st_size > 0 and (tmp_path / "run_render.png").exists()
    (tmp_path / "k").mkdir()
    shutil.copy(tmp_path / "run.mcap", tmp_path / "k" / "run.mcap.partial")
    assert main(["render", str(tmp_path / "k" / "run.mcap.partial"), *args[2:], "--no-progress"]) == 0
    names = sorted(p.name for p in (tmp_path / "k").iterdir())
    assert names == ["run.mcap.partial", "run_render.mp4", "run_render.png"]
    # a log cut short: the bar ends at 100 % where the log does (its total was the run as planned)
    (tmp_path / "long").mkdir()
    mjtrack.Simulation(mjtrack.load_scenario(EXAMPLES[0]), "kinematic", duration_s=20.0).run(
        [Recorders(tmp_path / "long", ("mcap",))]
    )
    data = (tmp_path / "long" / "run.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    capsys.readouterr()
    assert main(["render", str(tmp_path / "cut.mcap"), *args[2:]]) == 0
    last = capsys.readouterr().err.split("\r")[-1]
    assert "100%" in last and "done" in last, last


@pytest.mark.video
def test_render_a_window_of_the_run(tmp_path, capsys):
    """--from / --to render a part of the log: the frames at t = f / fps within it,
    counted by an MP4 reader; its last frame is the full video's frame at that time to
    the bit (the trails and the camera ran through the frames before it); a window
    that is not one, or starts after the run, is one line and exit 2, writing nothing."""
    import av
    from PIL import Image

    mjtrack.Simulation(mjtrack.load_scenario(EXAMPLES[0]), "kinematic", duration_s=3.0).run(
        [Recorders(tmp_path, ("mcap",))]
    )
    log, opts = str(tmp_path / "run.mcap"), ["--resolution", "160x120", "--fps", "10", "--no-progress"]
    assert main(["render", log, *opts, "--from", "1.25", "--to", "2", "--out", str(tmp_path / "w.mp4")]) == 0
    assert "8 frames from t = 1.25 s to 2 s at 10 fps" in capsys.readouterr().out  # t = 1.3 ... 2.0
    with av.open(str(tmp_path / "w.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == 8
    assert main(["render", log, *opts, "--to", "2", "--out", str(tmp_path / "f.mp4")]) == 0
    assert "21 frames from t = 0 s to 2 s" in capsys.readouterr().out
    window, full = (np.asarray(Image.open(tmp_path / f"{n}.png")) for n in ("w", "f"))
    np.testing.assert_array_equal(window, full)
    for bad, why in (
        (["--from", "2", "--to", "1"], "--to: 1 s is before the video's start (2 s)"),
        (["--from", "-1"], "--from: -1 s is not a time of the run (t >= 0 s)"),
        (["--from", "inf"], "--from: inf s is not a time of the run (t >= 0 s)"),
        (["--from", "3"], "--from 3: the run ends at t = 2.9 s"),
        (
            ["--from", "2.01", "--to", "2.05"],
            "--from 2.01: no frame at 10 fps from t = 2.01 s to 2.05 s: nothing to render",
        ),
    ):
        assert main(["render", log, *opts, *bad, "--out", str(tmp_path / "bad.mp4")]) == 2
        assert capsys.readouterr().err.strip() == f"error: {why}"
        assert not list(tmp_path.glob("bad*"))
    # a log cut short before the window: found out only as it is read; the video already there stays
    (tmp_path / "long").mkdir()
    mjtrack.Simulation(mjtrack.load_scenario(EXAMPLES[0]), "kinematic", duration_s=20.0).run(
        [Recorders(tmp_path / "long", ("mcap",))]
    )
    data = (tmp_path / "long" / "run.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    assert main(["render", str(tmp_path / "cut.mcap"), *opts, "--from", "15", "--out", str(tmp_path / "w.mp4")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"error: {tmp_path / 'w.mp4'}: no frame to write: the ticks end at t = ")
    assert err.endswith(" s, before t = 15 s, where the video starts")
    with av.open(str(tmp_path / "w.mp4")) as c:  # (the earlier window's, untouched)
        assert sum(1 for _ in c.decode(video=0)) == 8
    assert not list(tmp_path.glob("*.partial"))


def test_sweep_counts_runs_finished_and_failed(tmp_path, monkeypatch, capsys):
    from mjtrack.experiments.sweep import Sweep, parse_grid, run_seed, run_sweep
    from mjtrack.sim.loop import Simulation

    bad_seed, real = run_seed(1, 1), Simulation.run

    def flaky(self, *a, **k):
        if self.seed == bad_seed:
            raise FloatingPointError("diverged (injected)")
        return real(self, *a, **k)

    monkeypatch.setattr(Simulation, "run", flaky)
    sw = Sweep(mjtrack.load_scenario(EXAMPLES[0]), 3, parse_grid(["control.b=0,1"]), ["kinematic"], duration_s=5.0)
    res = run_sweep(sw, tmp_path, engine="serial", progress="bar")
    frames = capsys.readouterr().err.split("\r")
    assert res["failed"] == 2
    counts = [re.search(r"(\d)/6 runs \((\d) ok, (\d) failed\)", f) for f in frames]
    seen = {(int(c.group(1)), int(c.group(3))) for c in counts if c}
    assert (6, 2) in seen and max(d for d, _ in seen) == 6, frames
    assert "100%" in frames[-1] and "done" in frames[-1]


def test_fidelity_counts_its_five_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MJTRACK_PROGRESS", "bar")
    rc = main(["fidelity", EX1, "--out", str(tmp_path), "--set", "run.duration_s=5"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    frames = cap.err.split("\r")
    assert "5/5 runs" in frames[-1] and "100%" in frames[-1]
    assert any("now open loop, mujoco" in f for f in frames) and "5 runs of 5 s in" in cap.out


def test_analyze_shows_its_steps(tmp_path, monkeypatch, capsys):
    mjtrack.Simulation(mjtrack.load_scenario(EXAMPLES[0]), "kinematic", duration_s=3.0).run(
        [Recorders(tmp_path, ("mcap",))]
    )
    monkeypatch.setenv("MJTRACK_PROGRESS", "bar")
    assert main(["analyze", str(tmp_path / "run.mcap"), "--out", str(tmp_path / "a")]) == 0
    frames = capsys.readouterr().err.split("\r")
    assert any("figures of run.mcap" in f for f in frames) and "step 3/3, done" in frames[-1]


def test_no_progress_means_none(tmp_path, capsys):
    assert main(["run", EX1, "--plant", "kinematic", "--duration", "2", "--no-progress"]) == 0
    assert capsys.readouterr().err == ""


# -- help and TOML ---------------------------------------------------------------------
COMMANDS = ["run", "scenario", "view", "render", "analyze", "export", "recover", "fidelity", "sweep"]


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_is_plain(command, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    assert main(([command] if command else []) + ["--help"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("Usage: mjtrack")
    for junk in ("<bool>", "<path>", "<Path>", "<str>", "<int>", "<float>", "{", "\u2026", "\x1b["):
        assert junk not in text, (junk, text)
    assert max(len(line) for line in text.splitlines()) <= 80
    if command is None:  # every command listed, none cut short
        listed = re.findall(r"^  (\w+)\s+(.+)$", text.split("Commands:")[1], re.M)
        assert [c for c, _ in listed] == COMMANDS and not any(h.endswith("...") for _, h in listed)
    if command == "sweep":
        assert "estimation.consensus_gain=0,0.5" in text and "--grid KEY=V1,V2" in text
    if command == "run":
        assert "SCENARIO" in text.splitlines()[0] and "--out DIR" in text and "--duration SECONDS" in text


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_scenario_prints_toml_with_inline_arrays(path, capsys):
    assert main(["scenario", str(path)]) == 0
    text = capsys.readouterr().out
    assert tomllib.loads(text) == tomllib.loads(mjtrack.load_scenario(path).to_toml())
    for line in text.splitlines():
        assert not re.fullmatch(r"\s*-?[\d.e+-]+,?\s*", line), line  # no array element alone on its line
        assert len(line) <= 100
    assert "initial_covariance_diag = [500.0, 500.0, 50.0, 50.0]" in text


# -- colours ---------------------------------------------------------------------------------
def _hue(rgb):
    import colorsys

    return colorsys.rgb_to_hsv(*rgb[:3])


@pytest.mark.parametrize("n", [1, 2, 3, 4, 8, 16, 64, 256])
def test_link_and_target_colours_differ_from_every_uav_colour(n):
    cols = uav_colours(n)
    assert cols.shape == (n, 4)
    for link in (INITIAL_LINK_RGBA, OTHER_LINK_RGBA):
        assert _hue(link)[1] < 0.05  # achromatic
        assert all(_hue(c)[1] >= 0.7 for c in cols)  # saturated
        assert np.min(np.linalg.norm(cols[:, :3] - np.array(link[:3]), axis=1)) > 0.3
    th = _hue(TARGET_RGBA)[0]
    dist = [min(abs(_hue(c)[0] - th), 1 - abs(_hue(c)[0] - th)) for c in cols]
    assert min(dist) >= 0.09  # no UAV is the target's red
    if n > 1:  # and the UAVs differ from one another
        d = np.linalg.norm(cols[:, None, :3] - cols[None, :, :3], axis=2) + np.eye(n)
        assert d.min() > (0.1 if n <= 16 else 0.005)  # (many UAVs: neighbouring hues come close)


def test_the_legend_swatches_are_the_colours_drawn():
    from PIL import ImageFont

    from mjtrack.record.frames import legend_entries, panel_image

    n = 4
    entries = legend_entries(n)
    assert [k for _, k, _ in entries] == ["line3", "line1", "ring", "dots", "ellipses"]
    assert entries[0][2] == [INITIAL_LINK_RGBA] and entries[1][2] == [OTHER_LINK_RGBA]
    assert entries[2][2] == [TARGET_RGBA]
    np.testing.assert_array_equal(np.array(entries[3][2]), uav_colours(n))
    font = ImageFont.load_default(size=15)
    img = panel_image(entries, font)
    row = img.shape[0] // len(entries)
    swatch = img[:, :30, :3].astype(int)

    def has(colour, k, tol=40):
        band = swatch[k * row : (k + 1) * row].reshape(-1, 3)
        return np.min(np.abs(band - (np.array(colour[:3]) * 255)).max(axis=1)) < tol

    assert has(INITIAL_LINK_RGBA, 0) and has(TARGET_RGBA, 2)
    assert all(has(c, 3) for c in uav_colours(n))  # one dot per UAV colour
    assert not has(TARGET_RGBA, 3) and not has(INITIAL_LINK_RGBA, 3)


def test_rerun_blueprint_shows_every_plot():
    from mjtrack.record.rerun_writer import ENTITIES, blueprint

    def origins(c):
        for x in getattr(c, "contents", None) or []:
            yield from origins(x)
        if hasattr(c, "origin"):
            yield str(c.origin)

    shown = set(origins(blueprint().root_container))
    for e in ENTITIES:
        assert any(e == o or e.startswith(o + "/") for o in shown), e
    assert {"plots/n_links", "plots/centre_target_distance"} <= shown


def test_a_recorder_into_a_missing_directory_says_so(tmp_path):
    from mjtrack.record import Recorders, VideoRecorder

    with pytest.raises(FileNotFoundError, match="the output directory does not exist") as e:
        Recorders(tmp_path / "out" / "r")
    assert e.value.filename == str(tmp_path / "out" / "r")
    with pytest.raises(FileNotFoundError, match="the video's directory does not exist"):
        VideoRecorder(tmp_path / "nope" / "run.mp4")
    (tmp_path / "s1.py").write_text("")
    with pytest.raises(NotADirectoryError, match="the output directory is a file"):
        Recorders(tmp_path / "s1.py")


def test_small_api_mistakes_get_a_message_that_points_the_right_way():
    """A single override string is one override (it was split into its
    characters); a covariance a run in memory did not keep says how to keep it."""
    import mjtrack

    s = mjtrack.load_scenario(EXAMPLES[0])
    assert s.with_overrides("estimation.consensus_gain=0").estimation.consensus_gain == 0
    run = mjtrack.run(s, plant="kinematic", duration_s=0.5)
    with pytest.raises(AttributeError, match="covariances=True"):
        run.M


# -- set-up says what it installs --------------------------------------------------------------
FAKE_PYTHON = """#!/usr/bin/env bash
# Stands in for python3 (venv) and pip: prints what pip prints, or fails.
if [ "$1" = "-m" ] && [ "$2" = "venv" ]; then
  mkdir -p "$3/bin" && cp "$0" "$3/bin/python" && exit 0
fi
if [ "$1" = "-m" ] && [ "$2" = "pip" ]; then
  case " $* " in *" --upgrade pip "*) exit 0 ;; esac
  [ -n "$FAKE_PIP_FAIL" ] && { echo "ERROR: Could not find a version that satisfies the requirement nope"; exit 1; }
  echo "Obtaining file:///src"
  echo "Collecting numpy>=2.0 (from mjtrack==0.2.0)"
  echo "  Downloading numpy-2.4.6-cp311-cp311-manylinux.whl (16.6 MB)"
  echo "Collecting tqdm>=4.66 (from mjtrack==0.2.0)"
  echo "  Using cached tqdm-4.70.1-py3-none-any.whl (78 kB)"
  echo "Processing /opt/pypi/files/scipy-1.17.1-cp311-cp311-manylinux.whl (from mjtrack==0.2.0)"
  echo "Installing collected packages: tqdm, scipy, numpy, mjtrack"
  echo "Successfully installed mjtrack-0.2.0 numpy-2.4.6 scipy-1.17.1 tqdm-4.70.1"
  exit 0
fi
echo "Python 3.11.7"
"""


def test_setup_says_what_it_installs_and_then_nothing(tmp_path):
    repo = tmp_path / "repo"
    (repo / "scripts").mkdir(parents=True)
    shutil.copy(ROOT / "scripts" / "setup.sh", repo / "scripts" / "setup.sh")
    (repo / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    fake = tmp_path / "python3"
    fake.write_text(FAKE_PYTHON)
    fake.chmod(0o755)
    env = dict(os.environ, PYTHON=str(fake))
    first = subprocess.run(["bash", "scripts/setup.sh"], cwd=repo, env=env, capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    lines = first.stderr.splitlines()
    assert lines[0].startswith("setup: creating .venv with Python 3.11.7")
    assert "setup:   [  1] numpy>=2.0" in lines and "setup:         downloading 16.6 MB" in lines
    assert "setup:   [  2] tqdm>=4.66" in lines and "setup:   [  3] scipy (local wheel)" in lines
    assert "setup: unpacking 3 packages ..." in lines and "setup: installed 4 packages" in lines
    assert lines[-1].startswith("setup: done in ") and (repo / ".venv" / "pip-install.log").exists()
    again = subprocess.run(["bash", "scripts/setup.sh"], cwd=repo, env=env, capture_output=True, text=True)
    assert again.returncode == 0 and again.stderr == "" and again.stdout == ""
    # A failing install says so, shows the end of pip's log and leaves no stamp.
    (repo / "pyproject.toml").write_text("[project]\nname = 'y'\n")
    os.utime(repo / "pyproject.toml", (time.time() + 5, time.time() + 5))
    bad = subprocess.run(
        ["bash", "scripts/setup.sh"], cwd=repo, env=dict(env, FAKE_PIP_FAIL="1"), capture_output=True, text=True
    )
    assert bad.returncode == 1 and "ERROR: Could not find a version" in bad.stderr
    assert "setup: pip failed; the last lines of .venv/pip-install.log:" in bad.stderr


def test_command_seconds_counts_from_the_process_start():
    from mjtrack.cli.progress import command_seconds

    code = "import time; t = time.perf_counter(); from mjtrack.cli.progress import command_seconds as c; " \
           "print(c(), time.perf_counter() - t)"  # fmt: skip
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    outer = time.perf_counter() - t0
    inside, since_import = map(float, out)
    assert since_import < inside <= outer + 0.02  # interpreter start-up included
    assert math.isfinite(command_seconds())


def test_a_fork_while_a_bar_draws_leaves_the_child_quiet_and_free():
    out = io.StringIO()
    bar = Progress("job", 1, mode="bar", stream=out)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: no drawing, and its own (free) lock
        ok = bar.mode == "off" and bar._lock.acquire(timeout=1)
        bar.update(1, note="child")
        os.write(w, b"1" if ok and out.getvalue().count("child") == 0 else b"0")
        os._exit(0)
    os.close(w)
    got = os.read(r, 1)
    os.waitpid(pid, 0)
    bar.update(1, note="parent")
    bar.close()
    assert got == b"1" and "parent" in out.getvalue() and bar.mode == "bar"


def test_a_diverged_filters_numbers_stay_readable(tmp_path, capsys):
    """Un-normalised consensus at eps = 20 diverges (errors near 1e260 m): the
    run's and analyze's printouts give them in exponent form (analyze's line
    held a 265-digit number), and neither prints numpy's overflow warnings."""
    out = tmp_path / "run"
    sets = ["--set", 'estimation.consensus_normalization="none"', "--set", "estimation.consensus_gain=20"]
    args = ["run", EX1, *sets, "--plant", "kinematic", "--duration", "12", "--no-progress", "--out", str(out)]
    assert main(args) == 0
    assert main(["analyze", str(out / "run.mcap"), "--out", str(tmp_path / "an"), "--no-progress"]) == 0
    cap = capsys.readouterr()
    text = cap.out + cap.err
    assert re.search(r"mean error after 10 s \d\.\d\de\+2\d\d m", text), text  # analyze's line
    assert re.search(r"mean estimation error after 10 s +\d\.\d\de\+2\d\d m", text), text  # the run's
    assert not re.search(r"\d{20}", text), text
    assert "overflow" not in text and "invalid value" not in text, text
    # run on until the estimate is no longer finite: that one line, without numpy's overflow warnings before it
    args = ["run", EX1, *sets, "--plant", "kinematic", "--duration", "30", "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "the run diverged" in err and err.count("\n") == 1, err


def test_the_printouts_per_cents_are_never_100_for_less(tmp_path, capsys):
    """The Proposition 3 line, the safety filter's and the network's shares:
    99.5 % is not "100%" (a verdict must not read all of the run for part of it)."""
    from mjtrack.cli.run import print_summary

    out = tmp_path / "run"
    assert main(["run", EX1, "--plant", "kinematic", "--duration", "2", "--no-progress", "--out", str(out)]) == 0
    m = json.loads((out / "summary.json").read_text())
    m |= {"guarantee_unsaturated": False, "saturated_fraction": 0.995, "safety": "lookahead",
          "safety_active_fraction": 0.9996, "message_delivery_ratio": 0.9995, "detection_ratio": 0.0004}  # fmt: skip
    capsys.readouterr()
    print_summary(m, 350.0, 50.0, None)
    text = capsys.readouterr().out
    assert "inputs saturated 99.5%" in text and "100%" not in text, text
    assert re.search(r"safety filter active +> 99\.9% of UAV-ticks", text), text
    assert "> 99.9% of messages delivered" in text and "< 0.1% detections" in text, text


def test_a_dollar_in_a_users_name_is_drawn_as_written(tmp_path):
    """matplotlib reads $...$ as TeX: a scenario named 'cost $\\foo$' stopped every
    figure with an internal error. Texts that are not valid mathtext are drawn as
    written; the figures' own mathtext labels stay math."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjtrack.style import literal_text

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1], label="variant $\\bar$ x")
    ax.set_title("cost $\\foo$ x")
    ax.set_ylabel(r"$\lambda_2$")
    ax.legend()
    literal_text(fig)
    fig.savefig(tmp_path / "f.png")  # (raised ValueError: Unknown symbol: \foo)
    assert not ax.title.get_parse_math() and ax.yaxis.label.get_parse_math()
    assert not ax.get_legend().get_texts()[0].get_parse_math()
    plt.close(fig)


def test_the_run_prints_all_four_claims_and_when_a_safety_claim_first_failed(capsys):
    """grid16 (16 UAVs, the paper's controller) comes closer than r: the summary and
    the printout say so with the first time and the count of ticks, both against a
    brute-force pair distance of every tick; the two claims judged after 10 s are
    printed with their verdicts and the values they are judged on (the run printed
    the whole run's centre-target mean without a verdict, and summary.json had no
    claims: analyze alone said group_follows_target FAIL)."""
    from mjtrack.core.metrics import claims
    from mjtrack.sim import Simulation

    s = mjtrack.load_scenario(ROOT / "scenarios" / "grid16.toml")
    steps = list(Simulation(s, "kinematic", duration_s=20.0).steps())
    t = np.array([r.t for r in steps])
    d = np.array([np.min(np.hypot(*(r.truth.q[:, None] - r.truth.q[None]).transpose(2, 0, 1))
                         + np.diag(np.full(s.n_uav, np.inf))) for r in steps])  # fmt: skip
    close = d <= s.network.safety_distance_m
    assert close.any()
    m = Simulation(s, "kinematic", duration_s=20.0).run()
    assert m["first_closer_than_r_time_s"] == pytest.approx(t[close][0]) and m["ticks_closer_than_r"] == close.sum()
    assert m["claim_no_pair_closer_than_r"] is False and m["first_initial_link_beyond_R_time_s"] is None
    assert {k: m[f"claim_{k}"] for k in ("links_kept", "bounded_error", "group_follows_target")} == {
        k: v for k, v in claims(m, s.sensing.sigma0_m, s.network.comm_range_m).items() if k != "no_pair_closer_than_r"
    }
    assert main(["run", str(ROOT / "scenarios" / "grid16.toml"), "--plant", "kinematic", "--duration", "20"]) == 0
    out = capsys.readouterr().out
    assert f"(> r = 50 m: NO, first at {t[close][0]:.1f} s, {close.sum()} ticks)" in out, out
    assert "max mean error after 10 s" in out and "(<= 3 sigma_0 = 30 m: " in out
    late = f"{m['mean_centre_target_distance_after_10s_m']:8.1f} m   (<= R = 350 m: "
    assert "centre-target after 10 s (mean)" in out and late in out, out
