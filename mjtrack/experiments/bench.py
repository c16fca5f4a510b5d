"""Benchmarks: ``python -m mjtrack.bench [--quick] [--only 1,2,...]``.

Prints, measured in one run on this machine:

1. per-tick cost of sensing + network + KCF + controller for N UAVs, and its
   ratio to the plain per-agent reference (``mjtrack.core.reference``) doing
   the same work, after checking that both give the same numbers;
2. bare ``mj_step`` cost of the composed MuJoCo model per sensor tick, the
   full closed loop per tick on the MuJoCo plant, their ratio, and the
   real-time factor;
3. wall time of paper Example 1 (60 s) on the MuJoCo plant;
4. what the MCAP and Rerun recorders add to that run (medians of
   alternating runs with and without them, and their ratio);
5. video of Example 1 at 640x480, 30 fps: the bare ``mujoco.Renderer``
   render-and-read cost per frame of the same scene, the full recorder's
   cost per frame (simulation + overlays + text + H.264, both cores), and a
   serial one-process render + encode for comparison;
6. a sweep of 32 runs of Example 1 (60 s, MuJoCo, no recordings): serial,
   the local process pool and Ray on all cores, the speed-up and each
   engine's overhead per run;
7. reading logs back (``mjtrack.load_run``): Example 1 (60 s, 4 UAVs) and a
   10-minute, 256-UAV run, whole and with only the team topic;
8. cold start: the whole ``mjtrack run scenarios/paper_example1.toml --no-mcap
   --no-rerun`` process against the import floor (``python -c "import numpy,
   scipy.spatial, mujoco"``), alternating, medians;
9. memory of a long recorded run: 1 h simulated, 64 UAVs (kinematic plant),
   MCAP and Rerun on; the RSS of the loop and of every recorder worker,
   sampled each second, and its growth per minute of wall time;
10. estimators: the loop per tick with each ``estimation.method``, and with
   three shadow estimators beside the KCF, at N = 4 and 256 (kinematic);
11. the safety filters (``control.safety = "lookahead"`` and ``"cbf"``)
   against the controller they filter, per tick at N = 1024: on a loose
   250 m grid where no barrier is at risk (the filters only screen), on the
   150 m grid after 6 s, where the look-ahead filters about half the team
   and the barrier more (its half-planes act earlier), and
   averaged over a 30 s run on that grid that each filter flies itself;
12. scale: composing the MuJoCo scene for N = 64 ... 4096 (each in a fresh
   process, with its peak memory); the loop at N = 1024 sparse (150 m grid)
   and dense (60 m grid, R = 350 and 700 m) on both plants and at N = 4096,
   against bare physics; the per-link cost of each stage; G(q) tick to
   tick, searched afresh against the loop's Verlet list; lambda_2 per
   sample, warm-started against a cold solve; MCAP + Rerun at N = 1024 and
   on Example 1; ``scenarios/swarm1024.toml``; and the N = 4 loop against
   bare physics. Every goal of the issue is printed with its number, met or not.
13. imperfect networks and sensors: the full loop per tick (MuJoCo plant,
   with the summary) with every fault on (30 % bursty packet loss, 2 ticks
   of latency, range fading, missed detections, a UAV failure) against the
   same run without faults, at N = 4 and 1024, the two runs interleaved
   batch by batch, best of each; and the loop's numerical work alone on the
   same state, both ways;
14. imperfect physics: the full loop per tick on the MuJoCo plant with an
   8 m/s wind, Dryden turbulence and the bank-to-turn airframe against
   still air and the servo airframe, at N = 4 and 1024 (whole runs,
   alternating, best of each), and the plant's step alone on the same
   state and commands.

Each section runs in a fresh process (sections that fork workers would
otherwise pay for the heap an earlier section left behind); the ratios of a
section are measured within that one process.

Team scenarios for N > 4: a square grid with 150 m spacing (about 17
neighbours each at R = 350 m) with the target at its centre.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ..core import reference
from ..core.network import proximity_graph
from ..resources import scenario_path
from ..sim.loop import Simulation
from ..sim.scenario import load_scenario, parse_scenario

EXAMPLE1 = scenario_path("paper_example1")


def team_scenario(n: int, duration_s: float = 10.0):
    """Example 1's parameters with n UAVs on a 150 m grid around the target."""
    base = load_scenario(EXAMPLE1)
    raw = base.model_dump(mode="json", exclude_none=True)
    cols = math.ceil(math.sqrt(n))
    raw["uavs"].pop("positions_m", None)
    raw["uavs"]["grid"] = {"count": n, "spacing_m": 150.0, "origin_m": [0.0, 0.0]}
    raw["target"]["initial_position_m"] = [75.0 * (cols - 1) + 300.0, 75.0 * (math.ceil(n / cols) - 1) + 300.0]
    raw["run"]["duration_s"] = duration_s
    raw["run"]["name"] = f"grid{n}"
    return parse_scenario(raw, source=f"<bench grid{n}>")


def _best_alternating(fns, reps: int) -> list[float]:
    """Smallest time (s) of each of ``fns`` over ``reps`` rounds, each round
    calling every one once in turn: a ratio of two of them is measured under
    the same load (this machine is shared)."""
    best = [math.inf] * len(fns)
    for _ in range(reps):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t0)
    return best


def _best(fn, reps: int, budget_s: float = 2.0) -> float:
    """Smallest time of ``reps`` calls (fewer if the budget runs out), seconds."""
    best = math.inf
    t_end = time.perf_counter() + budget_s
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
        if time.perf_counter() > t_end:
            break
    return best


def _tick_parts(sim: Simulation):
    """A mid-run state and a closure running one tick of the numerical core."""
    parts = sim.build()
    it = sim.steps(parts)
    for _ in range(20):  # let the team start moving
        rec = next(it)
    sensor, kcf, controller = parts.sensor, parts.estimator, parts.controller
    R = sim.scenario.network.comm_range_m
    st = rec.truth

    def tick():
        g = proximity_graph(st.q, R)
        z, rho = sensor.measure(st.q, st.target)
        x_hat, M = kcf.update(z, rho, g)
        cmd = controller(st.q, st.p, st.speed, st.heading, x_hat, g)
        kcf.predict()
        return z, rho, x_hat, M, cmd

    return st, parts, tick


def _check_against_reference(st, parts, scenario) -> tuple[float, Callable[[], dict]]:
    """Run one vectorised tick and the per-agent reference on the same inputs,
    check they agree, and return (max |difference|, the reference tick)."""
    kcf, ctl = parts.estimator, parts.controller
    net, c = scenario.network, scenario.control
    params = reference.ControlParams(
        r=net.safety_distance_m,
        r_a=net.repulsion_distance_m,
        r_c=net.attraction_distance_m,
        R=net.comm_range_m,
        eps=c.sigma_eps,
        alpha1=c.repulsion_gain_mps2,
        alpha2=c.attraction_gain_mps2,
        c1=c.c1,
        c2=c.c2,
        b=c.b,
        accel_limits=c.accel_limits_mps2,
        turn_rate_limits=c.turn_rate_limits_rps,
    )
    initial = [set(x) for x in reference.neighbours(scenario.uav_positions(), net.comm_range_m)]  # G_0
    z, rho = parts.sensor.measure(st.q, st.target)
    x_bar, P = kcf.x_bar.copy(), kcf.P.copy()
    Q = scenario.estimation.process_noise_q * np.eye(2)

    def ref():
        return reference.reference_tick(
            initial,
            st.q,
            st.p,
            st.speed,
            st.heading,
            x_bar,
            P,
            z,
            rho,
            kcf.eps,
            kcf.A,
            kcf.B,
            Q,
            params,
            kcf.degree_normalised,
        )

    out = ref()
    g = proximity_graph(st.q, net.comm_range_m)
    x_hat, M = kcf.update(z, rho, g)
    cmd = ctl(st.q, st.p, st.speed, st.heading, x_hat, g)
    diff = max(
        float(np.abs(x_hat - out["x_hat"]).max()),
        float(np.abs(M - out["M"]).max()),
        float(np.abs(cmd.a - out["a"]).max()),
        float(np.abs(cmd.w - out["w"]).max()),
    )
    if not diff < 1e-6:
        raise SystemExit(f"benchmark: the vectorised tick differs from the per-agent reference by {diff:.3g}")
    return diff, ref


def bench_core(sizes) -> list[dict]:
    rows = []
    for n in sizes:
        s = team_scenario(n)
        st, parts, tick = _tick_parts(Simulation(s, "kinematic"))
        diff, ref = _check_against_reference(st, parts, s)
        vec = _best(tick, 200)
        naive = _best(ref, 20, budget_s=6.0)
        deg = proximity_graph(st.q, s.network.comm_range_m).degree.mean()
        rows.append(
            {
                "n": n,
                "mean_degree": deg,
                "tick_ms": vec * 1e3,
                "naive_ms": naive * 1e3,
                "speedup": naive / vec,
                "max_diff": diff,
            }
        )
    return rows


def bench_mujoco(sizes, ticks: int = 100) -> list[dict]:
    """Bare ``mj_step`` per tick against the full closed loop, in interleaved
    rounds (this box is shared: each is the best of its rounds)."""
    rows = []
    for n in sizes:
        s = team_scenario(n, duration_s=ticks * 0.1)
        sim = Simulation(s, "mujoco")
        plant: Any = sim.plant  # a MujocoPlant: its model and data
        m, d = plant.model, plant.data
        nsub = s.substeps

        def bare(m=m, d=d, nsub=nsub):
            for _ in range(20):
                mujoco.mj_step(m, d, nstep=nsub)

        sim.plant.reset()
        bares, walls = [], []
        for _ in range(2 if n >= 256 else 5):
            bares.append(_best(bare, 3) / 20)
            walls.append(Simulation(s, "mujoco").run()["wall_time_s"] / ticks)
        bare_tick, full_tick = min(bares), min(walls)
        rows.append(
            {
                "n": n,
                "bare_step_us": bare_tick / nsub * 1e6,
                "bare_tick_ms": bare_tick * 1e3,
                "full_tick_ms": full_tick * 1e3,
                "ratio": full_tick / bare_tick,
                "real_time_factor": 0.1 / full_tick,
            }
        )
    return rows


def bench_recorders(reps: int = 7) -> dict:
    """Example 1 with and without MCAP + Rerun recorders, alternating, in one process."""
    import statistics
    import tempfile

    from ..record.workers import Recorders

    s = load_scenario(EXAMPLE1)
    with tempfile.TemporaryDirectory() as tmp:
        Simulation(s, "mujoco").run([Recorders(tmp)])  # warm imports and caches
        bare, rec = [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            Simulation(s, "mujoco").run()
            bare.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            Simulation(s, "mujoco").run([Recorders(tmp)])
            rec.append(time.perf_counter() - t0)
        sizes = {k: (Path(tmp) / f).stat().st_size for k, f in (("mcap", "run.mcap"), ("rrd", "run.rrd"))}
    b, r = statistics.median(bare), statistics.median(rec)
    return {
        "bare_s": b,
        "recorded_s": r,
        "added_ratio": (r - b) / b,
        "mcap_bytes": sizes["mcap"],
        "rrd_bytes": sizes["rrd"],
    }


def bench_video(duration_s: float = 60.0, width: int = 640, height: int = 480, fps: int = 30) -> dict:
    """Per-frame cost of the video recorder against the bare renderer, one run."""
    import tempfile

    import av

    from ..core.network import LinkSet
    from ..record.frames import FrameRenderer, frame_states
    from ..record.video import VideoOptions, VideoRecorder
    from ..sim.fields import TickBatch

    s = load_scenario(EXAMPLE1)
    opts = VideoOptions(width=width, height=height, fps=fps)
    sim = Simulation(s, "mujoco", duration_s=duration_s)
    parts = sim.build()
    header = parts.header
    ticks = list(
        TickBatch.from_records(
            list(sim.steps(parts)), LinkSet(header.n, header.initial_i, header.initial_j), None, sim.T
        )
    )
    states = list(frame_states(ticks, fps))
    fr = FrameRenderer(header, opts)
    for f in states[:10]:
        fr.bare_frame(f)
    t0 = time.perf_counter()
    for f in states:
        fr.bare_frame(f)
    bare = (time.perf_counter() - t0) / len(states)

    with tempfile.TemporaryDirectory() as tmp:
        # Serial: one process, one renderer, encoding inline.
        fr = FrameRenderer(header, opts)
        t0 = time.perf_counter()
        c = av.open(f"{tmp}/serial.mp4", mode="w", format="mp4")
        st = c.add_stream("libx264", rate=fps, options={"crf": str(opts.crf), "preset": opts.preset})
        st.width, st.height, st.pix_fmt = width, height, "yuv420p"
        for f in states:
            for pkt in st.encode(av.VideoFrame.from_ndarray(fr.frame(f), format="rgb24")):
                c.mux(pkt)
        for pkt in st.encode():
            c.mux(pkt)
        c.close()
        serial = (time.perf_counter() - t0) / len(states)
        # The recorder as a run uses it: simulation + render workers + encoder thread.
        vr = VideoRecorder(f"{tmp}/run.mp4", opts)
        t0 = time.perf_counter()
        Simulation(s, "mujoco", duration_s=duration_s).run([vr])
        full_wall = time.perf_counter() - t0
    return {
        "frames": vr.frames,
        "bare_ms": bare * 1e3,
        "full_ms": full_wall / vr.frames * 1e3,
        "serial_ms": serial * 1e3,
        "full_wall_s": full_wall,
        "serial_wall_s": serial * len(states),
        "ratio": full_wall / vr.frames / bare,
        "serial_ratio": serial / bare,
    }


def bench_sweep(runs: int = 32, engines=("serial", "local", "ray")) -> dict:
    """Wall time of the same sweep on each engine, in one process. The serial
    baseline runs first and again last (the mean of the two is used), so a
    drift in the shared machine's speed biases the ratios less."""
    import tempfile

    from .sweep import Sweep, run_sweep

    s = load_scenario(EXAMPLE1)
    out: dict[str, Any] = {"runs": runs, "cores": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp:
        for k, eng in enumerate([*engines, "serial"]):
            if eng == "ray":
                import ray

                t0 = time.perf_counter()
                ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
                out["ray_start_s"] = time.perf_counter() - t0
            try:
                res = run_sweep(Sweep(s, runs, (), ["mujoco"]), Path(tmp) / f"{eng}{k}", engine=eng, progress=False)
            finally:
                if eng == "ray":
                    ray.shutdown()
            busy = float(res["rows"]["run_wall_s"].sum())
            workers = 1 if eng == "serial" else os.cpu_count() or 1
            r = {
                "wall_s": res["wall_s"],
                "overhead_per_run_s": (res["wall_s"] * workers - busy) / runs,
                "failed": res["failed"],
            }
            if eng == "serial" and eng in out:  # the second serial pass: average the two
                r = {key: (out[eng][key] + r[key]) / 2 for key in r}
            out[eng] = r
    for eng in engines:
        out[eng]["speedup"] = out["serial"]["wall_s"] / out[eng]["wall_s"]
    return out


def bench_logs(big_minutes: float = 10.0, big_n: int = 256) -> dict:
    """Seconds to load a log: Example 1, and a big run (kinematic plant)."""
    import tempfile

    from ..analysis.runlog import load_run
    from ..record.workers import Recorders

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, s, plant in (
            ("example1", load_scenario(EXAMPLE1), "mujoco"),
            (f"grid{big_n}_{big_minutes:g}min", team_scenario(big_n, big_minutes * 60), "kinematic"),
        ):
            d = Path(tmp) / name
            d.mkdir()
            Simulation(s, plant).run([Recorders(d, ("mcap",))])
            f = d / "run.mcap"
            t0 = time.perf_counter()
            run = load_run(f)
            full = time.perf_counter() - t0
            shape = run.q.shape
            del run
            t0 = time.perf_counter()
            load_run(f, topics=["/team/metrics"])
            team = time.perf_counter() - t0
            out[name] = {"mb": f.stat().st_size / 1e6, "shape": shape, "all_s": full, "team_s": team}
    return out


def bench_cold_start(rounds: int = 10) -> dict:
    """Wall time of whole processes: the CLI run of Example 1 without recorders
    and the bare import of numpy, scipy.spatial and mujoco, alternating."""
    import statistics
    import subprocess
    import sys

    cli = [sys.executable, "-m", "mjtrack", "run", str(EXAMPLE1), "--no-mcap", "--no-rerun"]
    floor = [sys.executable, "-c", "import numpy, scipy.spatial, mujoco"]
    times: dict[str, list[float]] = {"floor": [], "cli": []}
    for _ in range(rounds):
        for name, cmd in (("floor", floor), ("cli", cli)):
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            times[name].append(time.perf_counter() - t0)
    f, c = statistics.median(times["floor"]), statistics.median(times["cli"])
    return {"floor_s": f, "cli_s": c, "extra_s": c - f, "rounds": rounds}


def _rss_bytes(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, ValueError, IndexError):
                continue
    return out


def bench_memory(sim_minutes: float = 60.0, n: int = 64) -> dict:
    """RSS of every process of a long recorded run, sampled once a second;
    growth is the slope of a line fitted to each process's samples over the
    second half of the run (the first is warm-up: allocators and caches
    filling), in MB per minute of wall time."""
    import tempfile
    import threading

    from ..record.workers import Recorders

    s = team_scenario(n, sim_minutes * 60)
    samples: dict[str, list[tuple[float, int]]] = {}
    stop = threading.Event()
    me = os.getpid()

    def sample() -> None:
        t0 = time.perf_counter()
        while not stop.wait(1.0):
            t = time.perf_counter() - t0
            for pid in [me, *_children(me)]:
                rss = _rss_bytes(pid)
                if rss is not None:
                    try:
                        with open(f"/proc/{pid}/comm") as f:
                            name = "loop" if pid == me else f.read().strip()
                    except OSError:
                        continue
                    samples.setdefault(name, []).append((t, rss))

    with tempfile.TemporaryDirectory() as tmp:
        th = threading.Thread(target=sample, daemon=True)
        th.start()
        t0 = time.perf_counter()
        Simulation(s, "kinematic").run([Recorders(tmp)])
        wall = time.perf_counter() - t0
        stop.set()
        th.join()
        sizes = {f.name: f.stat().st_size for f in Path(tmp).iterdir()}
    out: dict[str, Any] = {"wall_s": wall, "sim_s": sim_minutes * 60, "n": n, "bytes": sizes, "processes": {}}
    for name, pts in samples.items():
        if len(pts) < 5:
            continue
        t, r = np.array(pts, float).T
        keep = t >= 0.5 * t[-1]
        slope = np.polyfit(t[keep] / 60.0, r[keep] / 1e6, 1)[0] if keep.sum() > 2 else float("nan")
        out["processes"][name] = {
            "start_mb": r[0] / 1e6,
            "max_mb": r.max() / 1e6,
            "end_mb": r[-1] / 1e6,
            "growth_mb_per_min": slope,
        }
    return out


def bench_estimators(sizes=(4, 256), reps: int = 3) -> list[dict]:
    """Loop time per tick (kinematic plant, 20 s) for every estimation.method
    and for the KCF with the three others as shadows; best of ``reps``
    rounds, each round running every variant once (alternating: one variant
    after another, each best of its own, swung 1.1-3.1x between runs under load)."""
    rows = []
    for n in sizes:
        base = team_scenario(n, 20.0) if n > 4 else load_scenario(EXAMPLE1).with_overrides({"run.duration_s": 20.0})
        variants: list[tuple[str, dict[str, Any]]] = [
            ("kcf", {}),
            ("local", {"estimation.method": "local"}),
            ("centralized", {"estimation.method": "centralized"}),
            ("icf", {"estimation.method": "icf"}),
            ("kcf + 3 shadows", {"estimation.shadow": ["centralized", "local", "icf"]}),
        ]
        scenarios = {name: base.with_overrides(over) if over else base for name, over in variants}
        times = dict.fromkeys(scenarios, np.inf)
        for _ in range(reps):
            for name, s in scenarios.items():
                times[name] = min(times[name], Simulation(s, "kinematic").run()["wall_time_s"] / s.n_ticks)
        rows.append({"n": n, **{k: v * 1e3 for k, v in times.items()}})
    return rows


SAFETY_LAYERS = ("lookahead", "cbf")


def _time_safety(parts: Any, layers: dict[str, Any], rec: Any, reps: int) -> dict:
    """The controller and each safety layer of ``layers`` on one tick's state
    (rec, from the run of ``parts``), timed alternately: best of ``reps``
    rounds, ms; and how many UAVs each filters."""
    st, controller = rec.truth, parts.controller
    g = proximity_graph(st.q, controller.R)
    cmd = controller(st.q, st.p, st.speed, st.heading, rec.x_hat, g)
    mask = controller.initial_link_mask(g)
    fns: list[Callable[[], object]] = [lambda: controller(st.q, st.p, st.speed, st.heading, rec.x_hat, g)]
    fns += [functools.partial(f, st.q, st.p, st.speed, st.heading, cmd, g, mask) for f in layers.values()]
    times = _best_alternating(fns, reps)
    out = {"links": g.n_links, "ctl_ms": times[0] * 1e3}
    for (name, f), t in zip(layers.items(), times[1:], strict=True):
        out[f"{name}_ms"] = t * 1e3
        out[f"{name}_ratio"] = t / times[0]
        out[f"{name}_active"] = int(f(st.q, st.p, st.speed, st.heading, cmd, g, mask)[1].sum())
    return out


def _safety_run(n: int, spacing_m: float, layer: str) -> Any:
    """(parts, records) of an n-UAV run on a grid of the given spacing flown
    with ``control.safety = layer`` (kinematic plant)."""
    s = team_scenario(n, 30.0).with_overrides({"control.safety": layer, "uavs.grid.spacing_m": spacing_m})
    sim = Simulation(s, "kinematic")
    parts = sim.build()
    return parts, sim.steps(parts)


def _safety_case(n: int, spacing_m: float, ticks: int, reps: int) -> dict:
    """The controller and both safety layers on one state: n UAVs on a grid of
    the given spacing, after ``ticks`` ticks flown with the look-ahead."""
    layers = {name: _safety_run(n, spacing_m, name)[0].safety for name in SAFETY_LAYERS}
    parts, records = _safety_run(n, spacing_m, "lookahead")
    for _ in range(ticks):
        rec = next(records)
    return {"n": n, **_time_safety(parts, layers, rec, 5 * reps)}


def _safety_over_a_run(n: int, spacing_m: float, layer: str, every: int, reps: int) -> dict:
    """One safety layer against the controller averaged over a 30 s run on a
    grid that the layer flies itself: every ``every``-th tick timed (best of
    ``reps`` alternating rounds each); the mean and worst ratio."""
    parts, records = _safety_run(n, spacing_m, layer)
    rows = [_time_safety(parts, {layer: parts.safety}, rec, reps) for k, rec in enumerate(records) if k % every == 0]
    ctl = float(np.mean([r["ctl_ms"] for r in rows]))
    filt = float(np.mean([r[f"{layer}_ms"] for r in rows]))
    return {
        "n": n,
        "layer": layer,
        "samples": len(rows),
        "ctl_ms": ctl,
        "filter_ms": filt,
        "ratio": filt / ctl,
        "worst": max(r[f"{layer}_ratio"] for r in rows),
        "active": float(np.mean([r[f"{layer}_active"] for r in rows])),
    }


def bench_safety(n: int = 1024, reps: int = 20) -> tuple[list[dict], list[dict]]:
    """The safety layers against the controller at N = n: on two states
    (quiet: 250 m grid at t = 0; busy: 150 m grid after 6 s), and over a 30 s
    run on the 150 m grid that each layer flies."""
    states = [
        {"case": "quiet: 250 m grid, t = 0", **_safety_case(n, 250.0, 1, reps)},
        {"case": "busy: 150 m grid, t = 6 s", **_safety_case(n, 150.0, 60, reps)},
    ]
    runs = [_safety_over_a_run(n, 150.0, layer, 10, 5) for layer in SAFETY_LAYERS]
    return states, runs


def _scene_build_in_child(n: int) -> dict:
    """Compose the scene of an n-UAV grid in a fresh process, as the MuJoCo
    plant does (without the visuals: see ``build_scene``): its build time and
    the process's peak RSS (the import floor included)."""
    import json
    import subprocess
    import sys

    code = (
        "import json, resource, time\n"
        "from mjtrack.experiments.bench import team_scenario\n"
        "from mjtrack.sim.plants.scene import build_scene\n"
        f"s = team_scenario({n})\n"
        "t0 = time.perf_counter(); build_scene(s, visuals=False); t = time.perf_counter() - t0\n"
        "print(json.dumps({'s': t, 'rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return {"n": n, **json.loads(out.strip().splitlines()[-1])}


def _bare_tick(sim: Simulation, rounds: int = 3) -> float:
    """Best time of one sensor tick of bare ``mj_step`` (no controller) on the run's own model, s."""
    plant: Any = sim.plant
    m, d, nsub = plant.model, plant.data, sim.scenario.substeps
    plant.reset()

    def bare():
        for _ in range(10):
            mujoco.mj_step(m, d, nstep=nsub)

    return _best(bare, rounds) / 10


def _loop_case(name: str, s, plant: str, reps: int = 2) -> dict:
    """The closed loop of scenario s (no recorders) per tick, best of ``reps``
    runs, and on the MuJoCo plant the bare physics of the same model,
    alternating; mean degree at the start and the end."""
    walls, bares = [], []
    sim = None
    for _ in range(reps):
        sim = Simulation(s, plant)
        walls.append(sim.run()["wall_time_s"] / sim.n_ticks)
        if plant == "mujoco":
            bares.append(_bare_tick(Simulation(s, plant)))
    assert sim is not None
    series = sim.team_series
    full = min(walls)
    out = {
        "case": name,
        "plant": plant,
        "n": s.n_uav,
        "tick_ms": full * 1e3,
        "x_real_time": s.timing.sensor_period_s / full,
    }
    out["degree"] = (2 * series.n_links[0] / s.n_uav, 2 * series.n_links[-1] / s.n_uav)
    if bares:
        out["bare_ms"] = min(bares) * 1e3
        out["full_over_bare"] = full / min(bares)
    return out


def _stage_costs(s) -> dict:
    """Per-link cost of each per-link stage on a mid-run state of scenario s
    (kinematic plant, 3 s in): neighbour search, filter update, controller,
    energy; ns a link, best of 20."""
    from ..core.guarantees import _potential
    from ..core.network import LinkSet

    sim = Simulation(s, "kinematic", duration_s=3.0)
    parts = sim.build()
    *_, rec = sim.steps(parts)  # the last tick's state
    st, R = rec.truth, s.network.comm_range_m
    g = proximity_graph(st.q, R)
    z, rho = parts.sensor.measure(st.q, st.target)
    kcf, ctl = parts.estimator, parts.controller
    x_hat, _ = kcf.update(z, rho, g)
    init, prm = LinkSet(s.n_uav, parts.initial.a, parts.initial.b), s.potential_params()
    L = g.n_links
    t = {
        "neighbour search": _best(lambda: proximity_graph(st.q, R), 20),
        "filter update (KCF)": _best(lambda: kcf.update(z, rho, g), 20),
        "controller": _best(lambda: ctl(st.q, st.p, st.speed, st.heading, x_hat, g), 20),
        "energy (summary)": _best(lambda: _potential(g, init, prm), 20),
    }
    return {"links": L, "degree": 2 * L / s.n_uav, **{k: v / L * 1e9 for k, v in t.items()}}


def _neighbour_list_cost(s, ticks: int = 200) -> dict:
    """G(q) over the ``ticks`` states of a run of scenario s (kinematic):
    searched afresh every tick (proximity_graph) against the loop's Verlet
    list (NeighbourList), ms a tick, best of 3 passes each, alternating."""
    from ..core.network import NeighbourList

    R = s.network.comm_range_m
    qs = [r.truth.q.copy() for r in Simulation(s, "kinematic", duration_s=ticks * s.timing.sensor_period_s).steps()]
    searches = 0

    def fresh() -> None:
        for q in qs:
            proximity_graph(q, R)

    def listed() -> None:
        nonlocal searches
        nl = NeighbourList(R)
        for q in qs:
            nl(q)
        searches = nl.searches

    t_fresh, t_list = _best_alternating([fresh, listed], 3)
    return {
        "ticks": len(qs),
        "fresh_ms": t_fresh / len(qs) * 1e3,
        "list_ms": t_list / len(qs) * 1e3,
        "searches": searches,
    }


def _lambda2_costs(s, ticks: int = 30) -> dict:
    """lambda_2 of every graph of ``ticks`` ticks of scenario s (kinematic):
    warm-started (Connectivity, with its default preconditioning, and
    without any, alternating pass by pass, best of 3 passes each) against a
    cold shift-invert solve (algebraic_connectivity), their largest relative
    difference. The warm times are of the graphs whose links changed since
    the tick before, the solves: Connectivity returns its last value for the
    others (a grid's first ticks), and timing those gave a median of 0.02 ms."""
    from ..core.network import Connectivity, algebraic_connectivity

    graphs = [r.graph for r in Simulation(s, "kinematic", duration_s=ticks * s.timing.sensor_period_s).steps()]
    changed = [
        k for k, (prev, g) in enumerate(itertools.pairwise(graphs), 1)
        if not (np.array_equal(prev.a, g.a) and np.array_equal(prev.b, g.b))
    ]  # fmt: skip
    runs: dict[str, list[Connectivity]] = {"pre": [], "plain": []}
    times: dict[str, list[np.ndarray]] = {"pre": [], "plain": []}
    for _ in range(3):
        for kind in ("pre", "plain"):
            conn = Connectivity() if kind == "pre" else Connectivity(precondition_max_degree=0.0)
            conn(graphs[0])  # the first sample starts cold
            t = np.zeros(len(graphs))
            for k, g in enumerate(graphs[1:], 1):
                t0 = time.perf_counter()
                conn(g)
                t[k] = time.perf_counter() - t0
            runs[kind].append(conn)
            times[kind].append(t[changed])
    best = {kind: np.min(np.stack(ts), axis=0) for kind, ts in times.items()}  # (each tick's best of its 3 passes)
    cold, diff = [], 0.0
    for g in graphs[1::6]:
        t0 = time.perf_counter()
        algebraic_connectivity(g)
        cold.append(time.perf_counter() - t0)
    conn2 = Connectivity()
    conn2(graphs[0])
    for k, g in enumerate(graphs[1:], 1):
        a = conn2(g)
        if k % 6 == 1:
            b = algebraic_connectivity(g)
            diff = max(diff, abs(a - b) / max(abs(b), 1e-12))
    pre, plain = runs["pre"][0], runs["plain"][0]
    nan = math.nan
    return {
        "solves": len(changed),
        "iterations": pre.iterations / len(changed) if changed else nan,
        "plain_iterations": plain.iterations / len(changed) if changed else nan,
        "factor_builds": pre.factor_builds,
        "warm_ms": float(np.median(best["pre"])) * 1e3 if changed else nan,
        "warm_mean_ms": float(np.mean(best["pre"])) * 1e3 if changed else nan,
        "plain_ms": float(np.median(best["plain"])) * 1e3 if changed else nan,
        "cold_ms": float(np.median(cold)) * 1e3,
        "max_rel_diff": diff,
        "cold_starts": pre.cold_starts - 1,
    }


def _recorder_ratio(s, plant: str, reps: int) -> dict:
    """Whole runs of s with and without MCAP + Rerun, alternating in one
    process, medians: how fast the recorded run is against the bare one."""
    import statistics
    import tempfile

    from ..record import workers
    from ..record.workers import Recorders

    with tempfile.TemporaryDirectory() as tmp:
        Simulation(s, plant, duration_s=min(2.0, s.run.duration_s)).run([Recorders(tmp)])  # warm imports, kernels
        bare, rec, loop_cpu, worker_cpu = [], [], [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            Simulation(s, plant).run()
            bare.append(time.perf_counter() - t0)
            c0, w0, t0 = time.thread_time(), os.times(), time.perf_counter()
            Simulation(s, plant).run([Recorders(tmp)])
            rec.append(time.perf_counter() - t0)
            loop_cpu.append(time.thread_time() - c0)
            workers._reap(5.0)  # (a worker's CPU counts once it has been waited for)
            w1 = os.times()
            worker_cpu.append(w1.children_user + w1.children_system - w0.children_user - w0.children_system)
    b, r = statistics.median(bare), statistics.median(rec)
    return {
        "bare_s": b,
        "recorded_s": r,
        "speed": b / r,
        "added": (r - b) / b,
        "loop_cpu_s": statistics.median(loop_cpu),  # the simulation's own thread, recorders' batches included
        "worker_cpu_s": statistics.median(worker_cpu),  # the recorder workers', start to exit
    }


def _swarm(duration_s: float, plant: str) -> dict:
    """scenarios/swarm1024.toml on one plant: scene build (MuJoCo), loop,
    bare physics (MuJoCo), and how the team closed in."""
    s = load_scenario(scenario_path("swarm1024")).with_overrides({"run.duration_s": duration_s})
    t0 = time.perf_counter()
    sim = Simulation(s, plant)
    build = time.perf_counter() - t0
    res = sim.run()
    ts = sim.team_series
    tick = res["wall_time_s"] / sim.n_ticks
    out = {
        "plant": plant,
        "build_s": build,
        "tick_ms": tick * 1e3,
        "x_real_time": s.timing.sensor_period_s / tick,
        "centre": (float(ts.centre_target_distance[0]), float(ts.centre_target_distance[-1])),
        "degree": (2 * ts.n_links[0] / s.n_uav, 2 * ts.n_links[-1] / s.n_uav),
    }
    if plant == "mujoco":
        bare = _bare_tick(Simulation(s, "mujoco"))
        out |= {"bare_ms": bare * 1e3, "full_over_bare": tick / bare}
    return out


def _mcap_writers(n: int = 1024, duration_s: float = 3.0, reps: int = 3) -> dict:
    """The MCAP writer alone: the messages an n-UAV run logs (captured from the
    recorder, its own encoders) written again by the ``mcap`` Python writer
    (what ``run.mcap`` uses) and, if it is installed, by foxglove-sdk's
    Rust-backed writer (``foxglove.open_mcap``, a channel a topic, the same
    protobuf schemas, zstd, 4 MiB chunks); best of ``reps``, wall and CPU time
    (the Rust writer may compress on other threads) a message."""
    import tempfile

    from mcap.reader import make_reader
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter
    from mcap_protobuf.schema import build_file_descriptor_set, register_schema

    from ..record.mcap_writer import McapSink
    from ..sim.fields import TickBatch

    msgs: list[tuple[str, Any, bytes, int]] = []

    class _Capture(McapSink):
        def _write(self, topic: str, cls: Any, data: bytes, t_ns: int) -> None:
            msgs.append((topic, cls, data, t_ns))

    s = load_scenario(EXAMPLE1) if n == 4 else team_scenario(n)
    sim = Simulation(s, "kinematic", duration_s=duration_s)
    parts = sim.build()
    header = parts.header
    records = list(sim.steps(parts))
    from ..core.network import LinkSet

    with tempfile.TemporaryDirectory() as tmp:
        cap = _Capture(Path(tmp) / "c.mcap", header)
        init = LinkSet(header.n, header.initial_i, header.initial_j)
        for k in range(0, len(records), 25):
            cap.write(TickBatch.from_records(records[k : k + 25], init, None, sim.T))
        topics = {t: c for t, c, _, _ in msgs}

        def py(path: Path) -> None:
            with open(path, "wb") as f:
                w = McapWriter(f, chunk_size=1 << 22, compression=CompressionType.ZSTD)
                w.start(profile="", library="bench")
                ch = {t: w.register_channel(t, "protobuf", register_schema(w, c)) for t, c in topics.items()}
                for t, _, data, t_ns in msgs:
                    w.add_message(ch[t], log_time=t_ns, data=data, publish_time=t_ns)
                w.finish()

        writers: dict[str, Callable[[Path], None]] = {"mcap (Python)": py}
        try:
            import foxglove
            from foxglove.mcap import MCAPCompression, MCAPWriteOptions

            def rust(path: Path) -> None:
                ctx = foxglove.Context()
                opts = MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=1 << 22)
                w = foxglove.open_mcap(path, allow_overwrite=True, context=ctx, writer_options=opts)
                ch = {
                    t: foxglove.Channel(
                        t,
                        message_encoding="protobuf",
                        schema=foxglove.Schema(
                            name=c.DESCRIPTOR.full_name,
                            encoding="protobuf",
                            data=build_file_descriptor_set(c).SerializeToString(),
                        ),
                        context=ctx,
                    )
                    for t, c in topics.items()
                }
                for t, _, data, t_ns in msgs:
                    ch[t].log(data, log_time=t_ns)
                w.close()

            from importlib.metadata import version

            writers[f"foxglove-sdk {version('foxglove-sdk')} (Rust)"] = rust
        except ImportError:
            pass
        out: dict[str, Any] = {"n": n, "messages": len(msgs), "mb": sum(len(m[2]) for m in msgs) / 1e6}
        for name, fn in writers.items():
            path = Path(tmp) / "w.mcap"
            wall = cpu = math.inf
            for _ in range(reps):
                if path.exists():
                    path.unlink()
                t0, c0 = time.perf_counter(), time.process_time()
                fn(path)
                wall = min(wall, time.perf_counter() - t0)
                cpu = min(cpu, time.process_time() - c0)
            with open(path, "rb") as f:
                read = sum(1 for _ in make_reader(f).iter_messages())
            out[name] = {
                "us_wall": wall / len(msgs) * 1e6,
                "us_cpu": cpu / len(msgs) * 1e6,
                "read_back": read,
                "file_mb": path.stat().st_size / 1e6,
            }
    return out


def _goal(ok: bool) -> str:
    return "met" if ok else "NOT met"


def bench_scale(quick: bool = False) -> None:
    """Section 12 (see the module doc); prints as it goes."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"12. Scale: thousands of UAVs (load average {load:.1f} on {os.cpu_count()} cores at the start: "
        "other work on the machine slows every number below)"
    )
    r4 = bench_mujoco([4])[0]  # first, in a fresh process (as section 2 measures it)
    n4 = (
        f"   N = 4 loop: {r4['full_tick_ms']:.3f} ms a tick, bare {r4['bare_tick_ms']:.3f} ms = {r4['ratio']:.2f}x "
        f"bare physics (section 2's measure); goal: not slower than the issue's 2.8-2.9x "
        f"({_goal(r4['ratio'] <= 2.9)})"
    )
    sizes = [64, 256, 1024] if quick else [64, 256, 512, 1024, 4096]
    rows = [_scene_build_in_child(n) for n in sizes]
    print("   MuJoCo scene build (one MJCF document, parsed and compiled once; a fresh process each):")
    for r in rows:
        per_uav = r["s"] / r["n"] * 1e3
        print(f"     N = {r['n']:>5}: {r['s']:7.3f} s, {per_uav:6.3f} ms a UAV, peak RSS {r['rss_mb']:6.0f} MB")
    by = {r["n"]: r for r in rows}
    r1 = by[1024]
    print(
        f"     goal N = 1024 <= 1 s and <= 300 MB: {r1['s']:.2f} s, {r1['rss_mb']:.0f} MB "
        f"({_goal(r1['s'] <= 1.0 and r1['rss_mb'] <= 300)})"
    )
    if 4096 in by:
        r16 = by[4096]
        lin = (r16["s"] / 4096) / (by[1024]["s"] / 1024)
        print(
            f"     goal N = 4096 <= 10 s: {r16['s']:.1f} s ({_goal(r16['s'] <= 10.0)}); linear: the cost a UAV "
            f"grows {lin:.1f}x from 1024 to 4096 ({_goal(lin <= 1.5)}; MuJoCo's compiler, mj_setConst, "
            "costs more per UAV the larger the model: README, Scale)"
        )

    # Warm the compiled kernels (their first call in a process loads them from the cache).
    Simulation(team_scenario(64, 0.5), "kinematic").run()
    dur = 3.0 if quick else 10.0
    sparse = team_scenario(1024, dur)
    dense = sparse.with_overrides({"uavs.grid.spacing_m": 60.0})
    wide = dense.with_overrides({"network.comm_range_m": 700.0})
    cases = [
        ("N = 1024, 150 m grid", sparse, "mujoco", lambda r: r["x_real_time"] >= 10 and r["full_over_bare"] <= 1.25,
         ">= 10x real time, <= 1.25x bare"),
        ("N = 1024, 60 m grid", dense, "kinematic", lambda r: r["x_real_time"] >= 12, ">= 12x real time"),
        ("N = 1024, 60 m grid", dense, "mujoco", lambda r: r["x_real_time"] >= 6, ">= 6x real time"),
        ("N = 1024, 60 m grid, R = 700 m", wide, "kinematic", lambda r: r["x_real_time"] >= 4, ">= 4x real time"),
    ]  # fmt: skip
    if not quick:
        cases.append(
            ("N = 4096, 150 m grid", team_scenario(4096, 5.0), "mujoco", lambda r: r["x_real_time"] >= 2,
             ">= 2x real time")
        )  # fmt: skip
    print(f"   The loop, {dur:g} s runs (no recorders, lambda_2 at its default sampling), best of 2:")
    for name, s, plant, ok, goal in cases:
        r = _loop_case(name, s, plant, reps=1 if s.n_uav > 1024 else 2)
        extra = f", bare physics {r['bare_ms']:.2f} ms = {r['full_over_bare']:.2f}x bare" if "bare_ms" in r else ""
        print(
            f"     {name:<31} {plant:<9} degree {r['degree'][0]:5.1f} -> {r['degree'][1]:5.1f}: "
            f"{r['tick_ms']:6.2f} ms a tick = {r['x_real_time']:5.1f}x real time{extra}; goal {goal} ({_goal(ok(r))})"
        )
    for name, s in (("150 m grid", sparse), ("60 m grid", dense), ("60 m grid, R = 700 m", wide)):
        c = _stage_costs(s)
        stages = ", ".join(f"{k} {v:.1f}" for k, v in c.items() if k not in ("links", "degree"))
        print(f"   per-link cost, N = 1024, {name} ({c['links']} links, degree {c['degree']:.0f}), ns a link: {stages}")
    for name, s in (("150 m grid", sparse), ("60 m grid", dense)):
        nl = _neighbour_list_cost(s, 50 if quick else 200)
        print(
            f"   G(q) tick to tick, N = 1024, {name}: searched every tick {nl['fresh_ms']:.3f} ms, Verlet list "
            f"{nl['list_ms']:.3f} ms ({nl['searches']} searches in {nl['ticks']} ticks) = "
            f"{nl['fresh_ms'] / nl['list_ms']:.2f}x cheaper"
        )
    for name, s in (("150 m grid", sparse), ("60 m grid", dense)):
        lam = _lambda2_costs(s, 30 if quick else 100)
        print(
            f"   lambda_2 at N = 1024, {name}, every tick: warm-started {lam['warm_ms']:.2f} ms (median of the "
            f"{lam['solves']} ticks whose links changed, {lam['iterations']:.1f} LOBPCG iterations on average, "
            f"{lam['factor_builds']} preconditioners built; mean {lam['warm_mean_ms']:.2f}), without the "
            f"preconditioner {lam['plain_ms']:.2f} ms ({lam['plain_iterations']:.1f} iterations), cold "
            f"shift-invert {lam['cold_ms']:.1f} ms, largest relative difference {lam['max_rel_diff']:.1e}, "
            f"{lam['cold_starts']} cold restarts; goal: cheap enough for every tick, taken as a sample <= 1 ms "
            f"(a tenth of a tick at 10x real time) ({_goal(lam['warm_ms'] <= 1.0)})"
        )
    rec = _recorder_ratio(team_scenario(1024, 5.0 if quick else 20.0), "mujoco", 1 if quick else 2)
    print(
        f"   MCAP + Rerun, N = 1024, 150 m grid, MuJoCo: {rec['bare_s']:.2f} s without, {rec['recorded_s']:.2f} s "
        f"with = {rec['speed']:.2f}x as fast; goal >= 0.7x ({_goal(rec['speed'] >= 0.7)})"
    )
    ex1 = _recorder_ratio(load_scenario(EXAMPLE1), "mujoco", 3 if quick else 7)
    print(
        f"   MCAP + Rerun, Example 1 (60 s, MuJoCo): {ex1['bare_s']:.3f} s without, {ex1['recorded_s']:.3f} s with: "
        f"they add {ex1['added']:.2f}x; goal <= 0.4x ({_goal(ex1['added'] <= 0.4)}); CPU: the loop's thread "
        f"{ex1['loop_cpu_s']:.3f} s, the recorder worker {ex1['worker_cpu_s']:.3f} s (the run waits for the slower)"
    )
    for n, d in ((4, 60.0), (1024, 3.0)):
        w = _mcap_writers(n, d, 3)
        names = [k for k in w if isinstance(w[k], dict)]
        line = "; ".join(
            f"{k} {w[k]['us_wall']:.1f} us a message (CPU {w[k]['us_cpu']:.1f}), {w[k]['file_mb']:.1f} MB, "
            f"{w[k]['read_back']} read back"
            for k in names
        )
        if len(names) == 2:
            line += "; foxglove-sdk not installed (pip install foxglove-sdk to compare its Rust writer)"
        label = "Example 1, 60 s" if n == 4 else f"N = {n}, 150 m grid, {d:g} s"
        print(f"   MCAP writer alone, the messages of {label} ({w['messages']} messages, {w['mb']:.1f} MB): {line}")
    dur = 10.0 if quick else 30.0
    for plant in ("kinematic", "mujoco"):
        sw = _swarm(dur, plant)
        phys = f"scene + plant {sw['build_s']:.2f} s, " if plant == "mujoco" else ""
        bare = f", {sw['full_over_bare']:.2f}x bare physics ({sw['bare_ms']:.2f} ms)" if "bare_ms" in sw else ""
        print(
            f"   scenarios/swarm1024.toml, {plant}, {dur:g} s: {phys}{sw['tick_ms']:.2f} ms a tick = "
            f"{sw['x_real_time']:.1f}x real time{bare}; centre-target {sw['centre'][0]:.0f} -> "
            f"{sw['centre'][1]:.0f} m, degree {sw['degree'][0]:.1f} -> {sw['degree'][1]:.1f}"
        )
    print(n4)


#: The faults of bench section 13 (every kind at once).
FAULTS = {
    "comms.packet_loss": 0.3,
    "comms.loss_model": "gilbert_elliott",
    "comms.mean_burst_ticks": 5.0,
    "comms.latency_ticks": 2,
    "comms.fade_start_m": 250.0,
    "sensing.detection_probability": 0.9,
    "faults.uav_failures": [{"uav": 1, "t_s": 2.0}],
}


def _fault_ticks(n: int) -> tuple[Callable[[], Any], Callable[[], Any]]:
    """One tick of the loop's numerical work (graph, sensing, filter update and
    predict, controller; the plant is the same either way), without and with :data:`FAULTS`,
    both from the same mid-run state (so the team's behaviour under faults does
    not enter the comparison)."""
    base = load_scenario(EXAMPLE1) if n == 4 else team_scenario(n, 10.0)
    sim = Simulation(base.with_overrides(FAULTS), "kinematic")
    p = sim.build()
    steps = sim.steps(p)
    for _ in range(30):  # past the UAV failure at 2 s
        rec = next(steps)
    st, R = rec.truth, base.network.comm_range_m
    sensor, kcf, ctl, net, det = p.sensor, p.estimator, p.controller, p.network, p.detector
    assert net is not None and det is not None and p.fail_tick is not None
    alive = p.fail_tick > 30
    k = [100]

    def off() -> Any:
        g = proximity_graph(st.q, R)
        z, rho = sensor.measure(st.q, st.target)
        x_hat, _ = kcf.update(z, rho, g)
        cmd = ctl(st.q, st.p, st.speed, st.heading, x_hat, g)
        kcf.predict()
        return cmd

    def on() -> Any:
        k[0] += 1
        g = proximity_graph(st.q, R, alive)  # (as the loop: without the failed UAV's links)
        z, rho = sensor.measure(st.q, st.target)
        detected = det(st.q, st.target, alive)
        z = np.where(detected[:, None], z, np.nan)
        ex = net.exchange(k[0], g, np.concatenate([st.q, st.p, kcf.x_bar], axis=1), alive)
        x_hat, _ = kcf.update(z, rho, g, ex.inboxes[""], detected)
        cmd = ctl(st.q, st.p, st.speed, st.heading, x_hat, g, ex.inboxes["state"])
        cmd = cmd._replace(a=np.where(alive, cmd.a, 0.0), w=np.where(alive, cmd.w, 0.0))
        kcf.predict()
        return cmd

    return off, on


def _interleaved_loops(
    runs: dict[str, Any], plant: str, warmup: int, reps: int, batch: int
) -> tuple[dict[str, float], dict[str, float]]:
    """The full loop per tick (the plant, the numerical work and the summary
    each run always has) of several runs side by side: each advanced in turn
    by ``batch`` ticks (a whole chunk of the summary, so every batch pays one
    of its flushes) after ``warmup`` ticks, ``reps`` rounds; the runs'
    scenarios must last that long. Returns each run's best batch, s a tick,
    and the median over the rounds of its batch's time over the first run's
    in the same round: interleaving batches, not whole runs, puts both sides
    of a ratio at the same moment of a noisy machine, and the median of those
    paired ratios ignores the rounds that a burst of other work slowed (on
    this shared machine the same batches' times varied by 1.5x within a
    minute, so the ratio of two best times was as noisy)."""
    from ..sim.summary import SummaryMetrics

    loops = {}
    for name, sc in runs.items():
        sim = Simulation(sc, plant)
        parts = sim.build()
        summary = SummaryMetrics()
        summary.start(parts.header)
        steps = sim.steps(parts)
        for _ in range(warmup):
            summary(next(steps))
        loops[name] = (steps, summary)
    times: dict[str, list[float]] = {name: [] for name in runs}
    for rnd in range(reps):
        order = list(loops.items())
        for name, (steps, summary) in order if rnd % 2 == 0 else order[::-1]:  # (no side always first)
            t0 = time.perf_counter()
            for _ in range(batch):
                summary(next(steps))
            times[name].append((time.perf_counter() - t0) / batch)
    first = times[next(iter(runs))]
    best = {name: min(t) for name, t in times.items()}
    ratio = {name: float(np.median(np.divide(t, first))) for name, t in times.items()}
    return best, ratio


def bench_faults(sizes=(4, 1024), reps: int = 5) -> list[dict]:
    """The full loop per tick (MuJoCo plant: the physics, the numerical work
    and the summary, as in sections 2 and 14) with and without :data:`FAULTS`
    (and with every fault but the UAV failure), the runs interleaved batch by
    batch (:func:`_interleaved_loops`): the best batch of each, and the median
    of the paired ratios, the dearer of the two faulted runs (the issue's
    goal); and, as what the faults add to the work they touch, the loop's
    numerical work alone (:func:`_fault_ticks`: no plant, from the same mid-run
    state, so the team's behaviour under faults does not enter it)."""
    rows = []
    for n in sizes:
        off, on = _fault_ticks(n)
        number = max(1, int(2000 / max(n, 4)))
        t = {"off": math.inf, "on": math.inf}
        for _ in range(reps):
            for name, fn in (("off", off), ("on", on)):
                t0 = time.perf_counter()
                for _ in range(number):
                    fn()
                t[name] = min(t[name], (time.perf_counter() - t0) / number)
        base = load_scenario(EXAMPLE1) if n == 4 else team_scenario(n)
        chunk = max(1, min(256, 16384 // n))  # (the summary's: SummaryMetrics.start)
        warmup, batches = 30, 4 * reps if n <= 64 else 3 * reps
        ticks = warmup + chunk * (batches + 1)
        base = base.with_overrides({"run.duration_s": ticks * base.timing.sensor_period_s})
        # (and every fault but the UAV failure: a team one UAV short has fewer links to work on, which at
        # N = 4, half the links gone, would flatter the faults; the goal takes the dearer of the two)
        whole = {k: v for k, v in FAULTS.items() if k != "faults.uav_failures"}
        runs = {"off": base, "on": base.with_overrides(FAULTS), "no failure": base.with_overrides(whole)}
        loop, ratio = _interleaved_loops(runs, "mujoco", warmup, batches, chunk)
        worst = max(("on", "no failure"), key=lambda k: ratio[k])
        rows.append(
            {
                "n": n,
                "loop_off_ms": loop["off"] * 1e3,
                "loop_on_ms": loop[worst] * 1e3,
                "loop_ratio": ratio[worst],
                "loop_ratio_failure": ratio["on"],
                "loop_ratio_no_failure": ratio["no failure"],
                "off_ms": t["off"] * 1e3,
                "on_ms": t["on"] * 1e3,
                "ratio": t["on"] / t["off"],
            }
        )
    return rows


#: The physics of bench section 14 (what scenarios/windy_example1.toml adds to Example 1).
PHYSICS = {
    "wind.speed_mps": 8.0,
    "wind.turbulence": "dryden",
    "mujoco.airframe": "bank_to_turn",
}


def bench_physics(sizes=(4, 1024), reps: int = 5) -> list[dict]:
    """Full loop per tick (MuJoCo plant) with and without :data:`PHYSICS`, whole
    runs alternating, best of ``reps``; and the plant's step alone, from the
    same initial state with the same commands (the teams fly differently in
    the closed loop, so the loop's other work differs a little too)."""
    from ..sim.plants.mujoco_plant import MujocoPlant

    rows = []
    for n in sizes:
        base = load_scenario(EXAMPLE1).with_overrides({"run.duration_s": 20.0}) if n <= 4 else team_scenario(n, 5.0)
        runs = {"today": base, "physics": base.with_overrides(PHYSICS)}
        whole = dict.fromkeys(runs, math.inf)
        for _ in range(3 * reps if n <= 64 else max(2, reps // 2)):  # (short runs: more of them)
            for name, sc in runs.items():
                whole[name] = min(whole[name], Simulation(sc, "mujoco").run()["wall_time_s"] / sc.n_ticks)
        plants = {name: MujocoPlant(sc) for name, sc in runs.items()}
        rng = np.random.default_rng(0)
        a, w = rng.uniform(-2.0, 2.0, n), rng.uniform(-0.2, 0.2, n)
        zero, ticks = np.zeros(2), 20 if n > 64 else 200
        step = dict.fromkeys(runs, math.inf)
        for _ in range(reps):
            for name, plant in plants.items():
                plant.reset()
                t0 = time.perf_counter()
                for _ in range(ticks):
                    plant.step(a, w, zero)
                step[name] = min(step[name], (time.perf_counter() - t0) / ticks)
        rows.append(
            {
                "n": n,
                "today_ms": whole["today"] * 1e3,
                "physics_ms": whole["physics"] * 1e3,
                "ratio": whole["physics"] / whole["today"],
                "step_today_ms": step["today"] * 1e3,
                "step_physics_ms": step["physics"] * 1e3,
                "step_ratio": step["physics"] / step["today"],
            }
        )
    return rows


def _sections(text: str) -> set[int]:
    """``--only``'s value: section numbers, comma-separated."""
    try:
        return {int(x) for x in text.split(",")}
    except ValueError:
        raise argparse.ArgumentTypeError(f"section numbers separated by commas, e.g. 2,12; got {text!r}") from None


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(
        prog="python -m mjtrack.bench",
        description=__doc__.split("Each section runs")[0].replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--quick", action="store_true", help="N = 4 and 64 only, shorter runs")
    ap.add_argument(
        "--only",
        type=_sections,
        default=set(range(1, 15)),
        metavar="1,2,...",
        help="run only these sections (numbers as printed)",
    )
    args = ap.parse_args(argv)
    if not args.only or not args.only <= set(range(1, 15)):
        ap.error(f"--only: no section {', '.join(map(str, sorted(args.only - set(range(1, 15))))) or 'given'}; "
                 "the sections are 1 to 14")  # fmt: skip
    if len(args.only) > 1:
        # One fresh process per section: an earlier section's heap (a 1024-UAV
        # model alone leaves ~0.6 GB) would make every later fork slower, and
        # the recorders, the video and the sweep all fork workers.
        import subprocess
        import sys

        for k in sorted(args.only):
            cmd = [sys.executable, "-m", "mjtrack.bench", "--only", str(k)] + (["--quick"] if args.quick else [])
            if subprocess.run(cmd).returncode:
                raise SystemExit(f"benchmark section {k} failed")
        return
    sizes = [4, 64] if args.quick else [4, 64, 256, 1024]
    want = args.only.__contains__

    if want(1):
        print("1. Numerical core per tick (sensing + network + KCF + controller)")
        print(f"{'N':>6} {'degree':>7} {'vectorised ms':>14} {'per-agent ms':>13} {'speed-up':>9} {'max |diff|':>11}")
        for r in bench_core(sizes):
            print(
                f"{r['n']:>6} {r['mean_degree']:>7.1f} {r['tick_ms']:>14.3f} {r['naive_ms']:>13.2f} "
                f"{r['speedup']:>8.1f}x {r['max_diff']:>11.1e}"
            )

    if want(2):
        print("\n2. MuJoCo plant per sensor tick (T = 0.1 s, 20 physics steps)")
        print(f"{'N':>6} {'mj_step us':>11} {'bare ms':>9} {'full loop ms':>13} {'full/bare':>10} {'x real time':>12}")
        by_n = {}
        for r in bench_mujoco(sizes):
            by_n[r["n"]] = r
            print(
                f"{r['n']:>6} {r['bare_step_us']:>11.1f} {r['bare_tick_ms']:>9.3f} {r['full_tick_ms']:>13.3f} "
                f"{r['ratio']:>9.2f}x {r['real_time_factor']:>11.1f}x"
            )
        big = by_n.get(1024)
        print(
            f"   goals: full/bare <= 3x at N = 4 ({_goal(by_n[4]['ratio'] <= 3.0)}); at N = 1024 full/bare <= 1.5x "
            "and >= 8x real time ("
            + (
                "not run: --quick"
                if big is None
                else f"{_goal(big['ratio'] <= 1.5)}, {_goal(big['real_time_factor'] >= 8)}"
            )
            + ")"
        )

    if want(3):
        s = load_scenario(EXAMPLE1)
        walls = [Simulation(s, "mujoco").run()["wall_time_s"] for _ in range(3)]
        print(f"\n3. Paper Example 1, 60 s on the MuJoCo plant: {min(walls):.3f} s wall (best of 3)")

    if want(4):
        r = bench_recorders(reps=3 if args.quick else 7)
        print("\n4. Recorders on paper Example 1 (60 s, MuJoCo plant), medians of alternating runs")
        print(
            f"   no recorders {r['bare_s']:.3f} s, MCAP + Rerun {r['recorded_s']:.3f} s: they add "
            f"{r['added_ratio']:.2f}x the recorder-free loop (goal <= 0.4x, as in section 12: "
            f"{_goal(r['added_ratio'] <= 0.4)}); "
            f"run.mcap {r['mcap_bytes'] / 1e6:.2f} MB, run.rrd {r['rrd_bytes'] / 1e6:.2f} MB"
        )

    if want(5):
        v = bench_video(20.0 if args.quick else 60.0)
        print(
            f"\n5. Video of Example 1, 640x480 at 30 fps, {v['frames']} frames "
            f"(MUJOCO_GL={os.environ.get('MUJOCO_GL')})"
        )
        print(f"   bare mujoco.Renderer render + read   {v['bare_ms']:7.2f} ms/frame")
        print(
            f"   video recorder, whole run            {v['full_ms']:7.2f} ms/frame  = {v['ratio']:.2f}x bare "
            f"(goal <= 1.3x: {_goal(v['ratio'] <= 1.3)}), {v['full_wall_s']:.1f} s wall"
        )
        print(
            f"   serial render + overlays + encode    {v['serial_ms']:7.2f} ms/frame  = {v['serial_ratio']:.2f}x bare, "
            f"{v['serial_wall_s']:.1f} s wall"
        )

    if want(6):
        sw = bench_sweep(8 if args.quick else 32)
        print(f"\n6. Sweep of {sw['runs']} runs of Example 1 (60 s, MuJoCo), {sw['cores']} cores")
        for eng in ("serial", "local", "ray"):
            r = sw[eng]
            extra = f" (+ {sw['ray_start_s']:.1f} s to start the local Ray cluster)" if eng == "ray" else ""
            judged = "(the baseline)" if eng == "serial" else f"(goal >= 1.8x: {_goal(r['speedup'] >= 1.8)})"
            print(
                f"   {eng:<7} {r['wall_s']:7.2f} s wall  speed-up {r['speedup']:.2f}x {judged}  "
                f"overhead {r['overhead_per_run_s'] * 1e3:6.1f} ms/run{extra}"
            )

    if want(7):
        lg = bench_logs(1.0 if args.quick else 10.0)
        print("\n7. Reading logs back with mjtrack.load_run")
        for name, r in lg.items():
            print(
                f"   {name:<16} {r['mb']:7.1f} MB, q {r['shape']}: all topics {r['all_s']:6.2f} s, "
                f"/team/metrics only {r['team_s']:6.2f} s"
            )

    if want(8):
        cs = bench_cold_start(5 if args.quick else 10)
        print(f"\n8. Cold start, medians of {cs['rounds']} alternating rounds")
        print(f"   import floor (numpy, scipy.spatial, mujoco)   {cs['floor_s']:.3f} s")
        print(
            f"   mjtrack run paper_example1 --no-mcap --no-rerun {cs['cli_s']:.3f} s  = floor + "
            f"{cs['extra_s']:.3f} s (goal <= floor + 0.3 s: {_goal(cs['extra_s'] <= 0.3)})"
        )

    if want(9):
        mem = bench_memory(5.0 if args.quick else 60.0)
        print(
            f"\n9. Memory of a recorded run: {mem['sim_s'] / 60:.0f} min simulated, {mem['n']} UAVs, MCAP + Rerun, "
            f"{mem['wall_s']:.0f} s wall; run.mcap {mem['bytes'].get('run.mcap', 0) / 1e6:.0f} MB, "
            f"run.rrd {mem['bytes'].get('run.rrd', 0) / 1e6:.0f} MB"
        )
        for name, p in mem["processes"].items():
            # (--quick: seconds of wall time, mostly start-up, say nothing of growth)
            verdict = "not judged: --quick is too short" if args.quick else _goal(p["growth_mb_per_min"] <= 10.0)
            print(
                f"   {name:<16} RSS {p['start_mb']:7.0f} -> {p['end_mb']:7.0f} MB (max {p['max_mb']:.0f}), "
                f"growth {p['growth_mb_per_min']:+7.1f} MB/min of wall time (goal <= 10: {verdict})"
            )

    if want(10):
        rows = bench_estimators((4,) if args.quick else (4, 256))
        print("\n10. Estimators: loop per tick (kinematic plant), ms")
        names = [k for k in rows[0] if k != "n"]
        print(f"{'N':>6} " + " ".join(f"{k:>16}" for k in names))
        for r in rows:
            print(f"{r['n']:>6} " + " ".join(f"{r[k]:>16.3f}" for k in names))
        for r in rows:
            print(
                f"   N = {r['n']}: three shadows add {r['kcf + 3 shadows'] - r['kcf']:.3f} ms a tick "
                f"({r['kcf + 3 shadows'] / r['kcf']:.2f}x the KCF loop)"
            )

    if want(13):
        rows = bench_faults((4, 256) if args.quick else (4, 1024), reps=3 if args.quick else 5)
        print("\n13. Faults (every kind at once) against none, per tick")
        for r in rows:
            goal = 1.3 if r["n"] <= 4 else 1.2
            met = _goal(r["loop_ratio"] <= goal) if r["n"] in (4, 1024) else "not judged: the goals are at N = 4, 1024"
            print(
                f"   N = {r['n']:>5}: full loop (MuJoCo) {r['loop_off_ms']:.3f} -> {r['loop_on_ms']:.3f} ms "
                "(best batches), "
                f"{r['loop_ratio']:.2f}x (median of paired batches, the dearer of with and without the UAV failure: "
                f"{r['loop_ratio_failure']:.2f}x, {r['loop_ratio_no_failure']:.2f}x; goal <= {goal}x: {met}); the "
                "numerical work alone, same state: "
                f"{r['off_ms']:.3f} -> {r['on_ms']:.3f} ms = {r['ratio']:.2f}x"
            )

    if want(14):
        rows = bench_physics((4, 256) if args.quick else (4, 1024), reps=3 if args.quick else 5)
        print("\n14. Physics (8 m/s wind, Dryden turbulence, bank-to-turn) against still air and the servo airframe")
        for r in rows:
            goal = 1.2 if r["n"] <= 4 else 1.1
            met = _goal(r["ratio"] <= goal) if r["n"] in (4, 1024) else "not judged: the goals are at N = 4, 1024"
            print(
                f"   N = {r['n']:>5}: full loop {r['today_ms']:.3f} -> {r['physics_ms']:.3f} ms a tick = "
                f"{r['ratio']:.2f}x (goal <= {goal}x: {met}); plant step alone {r['step_today_ms']:.3f} -> "
                f"{r['step_physics_ms']:.3f} ms = {r['step_ratio']:.2f}x"
            )

    if want(11):
        states, runs = bench_safety(256 if args.quick else 1024)
        n = states[0]["n"]
        judged = n == 1024

        def safety_goal(ratio: float) -> str:
            return "goal <= 1.3x" + (": " + _goal(ratio <= 1.3) if judged else ", at N = 1024: not judged")

        print(f"\n11. Safety filters against the controller, N = {n}, per tick (alternating, best of each)")
        for r in states:
            print(f"   {r['case']} ({r['links']} links): controller {r['ctl_ms']:.3f} ms")
            for layer in SAFETY_LAYERS:
                print(
                    f"      {layer:<9} {r[layer + '_ms']:.3f} ms = {r[layer + '_ratio']:.2f}x "
                    f"({r[layer + '_active']} UAVs filtered; {safety_goal(r[layer + '_ratio'])})"
                )
        for r in runs:
            print(
                f"   over a 30 s run on the 150 m grid, flown with {r['layer']} ({r['samples']} ticks timed, "
                f"{r['active']:.0f} UAVs filtered on average): controller {r['ctl_ms']:.3f} ms, filter "
                f"{r['filter_ms']:.3f} ms = {r['ratio']:.2f}x, worst tick {r['worst']:.2f}x ({safety_goal(r['ratio'])})"
            )

    if want(12):
        print()
        bench_scale(args.quick)


if __name__ == "__main__":
    main()
