"""``mjtrack view``: MuJoCo's passive viewer under a virtual X display (Xvfb), driven
with real key presses (xdotool) and checked on screenshots of its window."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT
from system import VirtualDisplay, need, wait_for_line

import mjtrack
from mjtrack.record.frames import View
from mjtrack.style import uav_colours
from mjtrack.viewer import _Player

EX1 = str(EXAMPLES[0])


@pytest.fixture(scope="module")
def display():
    d = VirtualDisplay(1280, 800)
    yield d
    d.close()


def _no_display_env():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    return env


def test_without_a_display_it_says_so_in_one_line():
    p = subprocess.run(
        [sys.executable, "-m", "mjtrack", "view", EX1], env=_no_display_env(), capture_output=True, text=True
    )
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("error: view: no display: DISPLAY is not set")
    assert "xvfb-run" in p.stderr


def test_a_display_that_cannot_be_opened_is_one_line():
    env = dict(_no_display_env(), DISPLAY=":987")
    p = subprocess.run([sys.executable, "-m", "mjtrack", "view", EX1], env=env, capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.count("\n") == 1
    assert p.stderr.startswith("error: view: cannot open the display ':987'")


def test_bad_options_are_one_line(capsys):
    from mjtrack.cli import main

    assert main(["view", EX1, "--camera", "nope"]) == 2
    assert main(["view", EX1, "--speed", "1000"]) == 2
    assert main(["view", "/tmp/x/run.mcap", "--seed", "3"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert [e.split(":")[1].strip() for e in err] == ["--camera", "--speed", "--set, --duration, --seed and --plant"]


class _T:
    def __init__(self, k):
        self.k, self.t = k, k * 0.1
        self.q, self.heading, self.target = np.full((1, 2), float(k)), np.zeros(1), np.zeros(4)
        self.lambda2 = 0.5 if k == 0 else float("nan")  # (sampled at tick 0 only)


def test_the_player_steps_tick_by_tick_and_stops_at_the_last():
    p = _Player(iter([_T(k) for k in range(4)]))
    assert (p.t, p.prev.k, p.cur.k) == (0.0, 0, 1)
    p.advance_to(0.15)  # between ticks 1 and 2: interpolated
    assert p.prev.k == 1 and p.state().q[0, 0] == pytest.approx(1.5)
    p.advance_to(p.next_tick_time())
    assert (p.prev.k, p.t) == (2, pytest.approx(0.2)) and p.state().q[0, 0] == pytest.approx(2.0)
    assert p.state().lambda2 == (0.5, 0.0)  # the latest sample, held
    p.advance_to(5.0)
    assert p.ended and p.prev.k == 3 and p.t == pytest.approx(0.3) and p.next_tick_time() == pytest.approx(0.3)


def _start(args, tmp_path, display, **env):
    log = tmp_path / "view.jsonl"
    err = open(tmp_path / "stderr.txt", "w")
    e = dict(display.env(), MJTRACK_VIEW_LOG=str(log), MJTRACK_PROGRESS="lines", **env)
    p = subprocess.Popen(
        [sys.executable, "-m", "mjtrack", "view", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=err,
        env=e,
        cwd=ROOT,
        text=True,
    )
    return p, log, tmp_path / "stderr.txt"


def _events(log):
    return [json.loads(x) for x in log.read_text().splitlines()] if log.exists() else []


def _key(display, key):
    subprocess.run([need("xdotool")["xdotool"], "key", key], env=display.env(), check=True)


def _window(shot, ev):
    """The viewer's window in a screenshot: at the screen's top left (no window manager),
    viewport-sized; the rest of the screen is Xvfb's black."""
    w, h = ev["width"], ev["height"]
    assert shot[:h, :w].std() > 10 and shot[h + 2 :, :].max() == 0 and shot[:, w + 2 :].max() == 0
    return shot[:h, :w]


def _uavs_where_the_state_says(img, ev, q, altitude):
    view = View(np.array(ev["lookat"]), ev["distance"], ev["elevation"], ev["azimuth"], ev["fovy"], ev["width"],
                ev["height"])  # fmt: skip
    uv = view.project(np.column_stack([q, np.full(len(q), altitude)]))
    colours = uav_colours(len(q))[:, :3] * 255
    ground = np.median(img.reshape(-1, 3).astype(float), axis=0)
    for (u, v), c in zip(uv, colours):
        assert 0 <= u < ev["width"] and 0 <= v < ev["height"]
        patch = img[int(v) - 3 : int(v) + 4, int(u) - 3 : int(u) + 4].reshape(-1, 3).astype(float)
        cos = patch @ c / (np.linalg.norm(patch, axis=1) * np.linalg.norm(c) + 1e-9)
        assert cos.max() > 0.99, (u, v, c)
        assert ground @ c / (np.linalg.norm(ground) * np.linalg.norm(c)) < 0.97  # the ground alone would fail
    return uv


@pytest.mark.slow
def test_live_view_shows_the_uavs_where_the_state_says_and_answers_its_keys(display, tmp_path):
    s = mjtrack.load_scenario(EXAMPLES[0])
    truth = mjtrack.run(s, duration_s=4.0)  # the same scenario, plant and seed: the same ticks
    p, log, err = _start([EX1, "--duration", "4", "--pause-at", "2", "--camera", "topdown"], tmp_path, display)
    try:
        wait_for_line(err, "paused at t = 2.0 s (tick 20)", 90, p)
        time.sleep(0.5)  # a few frames, so the window shows the paused state
        ev = _events(log)[-1]
        assert ev["event"] == "pause" and ev["k"] == 20 and ev["t"] == pytest.approx(2.0)
        shot = _window(display.grab(), ev)
        uv20 = _uavs_where_the_state_says(shot, ev, truth.q[20], truth.header.altitude_m)
        # The status text top left, the legend bottom left: light text on dark boxes.
        assert (shot[:80, :150].min(axis=2) > 200).sum() > 30
        assert (shot[-90:, :190].min(axis=2) > 200).sum() > 30

        _key(display, "Right")  # one tick
        wait_for_line(err, "step to t = 2.1 s (tick 21)", 20, p)
        time.sleep(0.5)
        ev = _events(log)[-1]
        assert ev["event"] == "step" and ev["k"] == 21
        shot2 = _window(display.grab(), ev)
        _uavs_where_the_state_says(shot2, ev, truth.q[21], truth.header.altitude_m)
        assert np.abs(shot2.astype(int) - shot.astype(int)).mean() > 0.05  # it moved on
        assert np.abs(uv20).max() > 0

        time.sleep(1.0)  # paused: nothing moves
        assert _events(log)[-1]["k"] == 21
        # The mouse wheel zooms the viewer's camera: it stops following until F.
        xdo = need("xdotool")["xdotool"]
        subprocess.run([xdo, "mousemove", "400", "300"], env=display.env(), check=True)
        time.sleep(0.2)
        subprocess.run([xdo, "click", "4"], env=display.env(), check=True)
        wait_for_line(err, "camera: moved by hand; F follows the team again", 20, p)
        _key(display, "f")
        wait_for_line(err, "camera: following the team", 20, p)
        _key(display, "equal")
        wait_for_line(err, "speed 2x real time", 20, p)
        _key(display, "space")
        wait_for_line(err, "resumed at t = 2.1 s", 20, p)
        t_resumed = time.perf_counter()
        wait_for_line(err, "the run ended at t = 3.9 s", 30, p)
        paced = time.perf_counter() - t_resumed
        assert 0.75 < paced < 1.6, paced  # 1.8 s simulated at 2x real time: 0.9 s
        assert _events(log)[-1]["event"] == "end" and _events(log)[-1]["k"] == 39
        assert p.poll() is None  # the window stays until closed
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    lines = [x for x in err.read_text().splitlines() if not x.startswith("progress: ")]
    assert p.returncode == 143, err.read_text()
    assert lines[-1] == "error: SIGTERM: view stopped" and not any("Traceback" in x for x in lines)


@pytest.mark.slow
def test_a_log_replays_in_the_viewer(display, tmp_path):
    from mjtrack.record import Recorders

    s = mjtrack.load_scenario(EXAMPLES[0])
    mjtrack.Simulation(s, "kinematic", duration_s=3.0).run([Recorders(tmp_path, ("mcap",))])
    p, log, err = _start([tmp_path / "run.mcap", "--speed", "4", "--close-at-end"], tmp_path, display)
    out, _ = p.communicate(timeout=90)
    assert p.returncode == 0, err.read_text()
    assert "paper_example1 [kinematic, seed 1, run.mcap]: shown up to t = 2.9 s of 2.9 s" in out
    ev = _events(log)
    assert [e["event"] for e in ev] == ["end"] and ev[0]["k"] == 29


def test_pauses_at_the_start_between_ticks_and_on_the_last_tick(display, tmp_path):
    """--pause-at 0 pauses (it played straight through: a "passed it" test never
    met t = 0); a pause between ticks says its own time (0.45 read "0.5 s
    (tick 4)"); a pause on the last tick with --close-at-end waits for Space
    (it said "paused", then closed)."""
    from mjtrack.record import Recorders

    s = mjtrack.load_scenario(EXAMPLES[0])
    mjtrack.Simulation(s, "kinematic", duration_s=3.0).run([Recorders(tmp_path, ("mcap",))])
    for at, line, k in (("0", "paused at t = 0.0 s (tick 0)", 0), ("0.45", "paused at t = 0.45 s (tick 4)", 4),
                        ("2.9", "paused at t = 2.9 s (tick 29)", 29)):  # fmt: skip
        run = tmp_path / f"at{at}"
        run.mkdir()
        p, log, err = _start([tmp_path / "run.mcap", "--speed", "8", "--pause-at", at, "--close-at-end"], run, display)
        try:
            wait_for_line(err, line, 60, p)
            time.sleep(1.0)
            assert p.poll() is None and _events(log)[-1]["event"] == "pause" and _events(log)[-1]["k"] == k
            _key(display, "space")
            out, _ = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
        assert p.returncode == 0 and "shown up to t = 2.9 s of 2.9 s" in out, (out, err.read_text())
        assert _events(log)[-1]["event"] == "end"


def test_stepping_past_the_pause_time_by_hand_leaves_nothing_to_pause_at(display, tmp_path):
    """Right steps across --pause-at, then Space: it plays on (it paused again at
    once, at the time stepped to)."""
    from mjtrack.record import Recorders

    s = mjtrack.load_scenario(EXAMPLES[0])
    mjtrack.Simulation(s, "kinematic", duration_s=3.0).run([Recorders(tmp_path, ("mcap",))])
    p, log, err = _start([tmp_path / "run.mcap", "--speed", "0.015625", "--pause-at", "0.3"], tmp_path, display)
    try:
        wait_for_line(err, "progress: view", 60, p)  # (the window is up: its loop reports; t < 0.2 s at 1/64x)
        for _ in range(4):
            _key(display, "Right")
            time.sleep(0.4)
        wait_for_line(err, "(tick 5)", 20, p)  # (from tick 1 to 5, across 0.3 s)
        _key(display, "space")
        wait_for_line(err, "resumed at t = ", 20, p)
        time.sleep(1.5)
        assert "paused at" not in err.read_text() and _events(log)[-1]["event"] == "step", err.read_text()
    finally:
        p.kill()
        p.communicate(timeout=30)


def test_a_stopped_or_cut_log_replays_as_far_as_it_goes_and_says_so(display, tmp_path):
    """A log stopped at 1.4 s of a planned 6 s is measured against its own end
    (as render does); one cut short warns, as analyze and render do."""
    import signal as sig

    from mjtrack.record import Recorders
    from mjtrack.sim.loop import RunInterrupted

    class Stop:
        def start(self, header):
            pass

        def __call__(self, rec):
            if rec.k == 14:
                raise RunInterrupted(sig.SIGTERM)

        def finish(self, end):
            pass

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides({"run.duration_s": 6.0})
    (tmp_path / "st").mkdir()
    with pytest.raises(RunInterrupted):
        mjtrack.Simulation(s, "kinematic").run([Recorders(tmp_path / "st", ("mcap",)), Stop()])
    p, _, err = _start([tmp_path / "st" / "run.mcap", "--speed", "8", "--close-at-end"], tmp_path, display)
    out, _ = p.communicate(timeout=90)
    assert p.returncode == 0, err.read_text()
    assert "shown up to t = 1.4 s of 1.4 s" in out, out
    mjtrack.Simulation(s, "kinematic").run([Recorders(tmp_path, ("mcap",))])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((tmp_path / "run.mcap").read_bytes()[:40_000])
    p, _, err = _start([cut, "--speed", "8", "--close-at-end"], tmp_path, display)
    out, _ = p.communicate(timeout=90)
    assert p.returncode == 0, err.read_text()
    text = err.read_text()
    assert "no index (the run was cut short?)" in text and "stopped after t =" in text, text
    # the end of what the log holds, not of the run as planned (it read "shown up to t = 1.9 s of 5.9 s",
    # as if the window had been closed early)
    assert "where the log ends (cut short; 5.9 s were planned)" in out, out
    assert "the file ends inside a record (cut short)" in text, text


@pytest.mark.slow
def test_ctrl_c_closes_the_view_in_one_line(display, tmp_path):
    p, _, err = _start([EX1, "--speed", "2"], tmp_path, display)
    time.sleep(4.0)  # the window is up and the run going
    assert p.poll() is None
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=30)
    lines = [x for x in err.read_text().splitlines() if not x.startswith("progress: ")]
    assert p.returncode == 130 and lines == ["error: interrupted: view stopped"] and out == ""
