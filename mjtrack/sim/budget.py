"""What a run will need, estimated before it starts: memory, wall time and disk.

The command line refuses a run that cannot fit (more memory than the machine
has free, a log larger than the disk's free space) and asks for an explicit
``--allow-large`` before one that is merely huge (over an hour, or logs over
10 GB). The coefficients are deliberately generous upper estimates from the
benchmark on the 2-core reference machine (``python -m mjtrack.bench``):

* kinematic plant: about 50 kB per UAV; 0.5 ms plus 4 us per UAV a tick, and
  10 us more for each of a team's first 64 UAVs (the dense per-agent paths of
  small teams). Measured 2026-12-21 evening, load average 1.8: 0.34-0.5 ms at
  N = 4, 0.61-0.72 at 16, 1.09 at 64, 2.55 at 256, 3.41 at 1024 (the
  coefficients before, 0.15 ms plus 3 us, were 1.9-3.4x low up to 256 UAVs);
* MuJoCo plant: 60 kB per UAV (the model, its data and the loop's arrays;
  measured 2026-12-21, proportional set sizes of the whole process tree, 5 s
  runs of ``swarm1024`` resized: 258 MB at 1024 UAVs, 337 MB at 4096; it was
  1 MB per UAV, from a scene composer long replaced: 4.3 GB estimated at
  4096); a tick costs
  the kinematic plant's loop plus, for each physics step in it, 5 us plus
  0.6 us per UAV (at the default 20 steps a tick 0.1 ms plus 12 us per UAV:
  N = 1024, 17.9 ms measured in that state, 11 ms on a quiet day; at 100 000
  steps a tick, a 1 us physics step, 4 UAVs took 0.68 s a tick);
* either plant, 0.1 us a tick per link (the neighbour search, the filter's
  and the controller's pair terms: 62-75 ns measured on dense 1024-UAV
  grids), for the initial graph's links with its mean degree grown 1.5x (a
  team tracking one target pulls together: 92 -> 131 and 304 -> 463
  measured on dense grids) and to at least 32 (a sparse team closing in:
  15 -> 51 on ``swarm1024``);
* a team's links: up to 100 bytes each, for up to 64 neighbours per UAV;
* tables over every pair of UAVs: 1 byte (G_0's membership), and 8 more
  with an imperfect network (17 with Gilbert-Elliott loss);
* the recorders' workers and their batches: 150 MB plus 200 kB per UAV
  (measured as above: 333 MB more at 1024 UAVs, 895 MB at 4096);
* recordings: about 1 kB per UAV and tick for run.mcap and run.rrd together
  (Example 1: 0.8 kB; a 256-UAV grid: 0.6 kB for the MCAP alone);
* a video: 60 ms a 640 x 480 frame (in proportion to its pixels) plus
  1.3 ms per UAV (Mesa's software renderer; Example 1: 17-54 ms measured;
  64 / 256 / 1024 UAVs: 0.19 / 0.43 / 1.1 s, the render worker's start
  included), and 10 kB a frame on the disk (Example 1: 1 kB).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from .scenario import Scenario

__all__ = ["Budget", "estimate", "problems", "available_memory_bytes", "LONG_RUN_S", "LARGE_LOG_BYTES"]

#: Beyond this estimated wall time a run needs --allow-large.
LONG_RUN_S = 3600.0
#: Beyond this estimated size of its recordings a run needs --allow-large.
LARGE_LOG_BYTES = 10e9

#: the interpreter, numpy, MuJoCo and the recorders' worker (peak RSS of Example 1 on MuJoCo: 78 MB, 184 MB
#: with its recorders; a large team also loads scipy and numba). It was 400 MB, which a sweep multiplies by
#: its workers: 64 workers of Example 1 asked for 26 GB where each used about 71 MB.
_BASE_MEMORY = 200e6
_PER_UAV_MEMORY = {"mujoco": 60e3, "kinematic": 50e3}
_RECORDER_MEMORY = (150e6, 200e3)  # the recorders' workers and batches: fixed, per UAV
_PER_TICK_S = (0.5e-3, 4e-6)  # the loop's own work a tick: fixed, per UAV
#: and per UAV of a team's first 64: such teams run the dense per-agent numpy paths (DENSE_MAX_N)
_PER_SMALL_TEAM_UAV_S = 10e-6
_PER_PHYSICS_STEP_S = (5e-6, 0.6e-6)  # the MuJoCo plant's mj_step: fixed, per UAV
_PER_LINK_S = 0.1e-6
_LOG_BYTES_PER_UAV_TICK = 1000.0
_FRAME_S, _FRAME_PER_UAV_S, _FRAME_BYTES, _FRAME_PIXELS = 60e-3, 1.3e-3, 10e3, 640 * 480


@dataclass(frozen=True)
class Budget:
    """Estimated needs of one run: memory_bytes (peak), wall_s (the loop, and
    its video) and log_bytes (its recordings and video, 0 without)."""

    memory_bytes: float
    wall_s: float
    log_bytes: float

    def of_runs(self, runs: int, workers: int = 1, cores: int | None = None) -> Budget:
        """The budget of ``runs`` such runs shared out among ``workers`` processes
        (a sweep, a study) on ``cores`` cores (None: as many as workers): each
        worker holds one run's memory at a time, and at most ``cores`` of them
        run at once (3 workers on 2 cores took the time of 2: a sweep that
        --workers 2 was refused for passed with --workers 3)."""
        if runs <= 1:
            return self
        parallel = max(1, min(workers, cores) if cores is not None else workers)
        return Budget(self.memory_bytes * min(runs, workers), self.wall_s * runs / parallel, self.log_bytes * runs)


def estimate(
    scenario: Scenario,
    plant: str,
    recorders: bool,
    duration_s: float | None = None,
    video: tuple[int, int, int] | None = None,
) -> Budget:
    """The :class:`Budget` of running ``scenario`` on ``plant`` (with or without
    recorders; with a video of (fps, width, height), its rendering and file too)."""
    n = scenario.n_uav
    duration = duration_s if duration_s is not None else scenario.run.duration_s
    ticks = duration / scenario.timing.sensor_period_s
    kind = plant if plant in _PER_UAV_MEMORY else "mujoco"
    links = n * min(n - 1, 64)
    per_pair = 1.0 + (
        0.0 if not scenario.comms_faulty else 17.0 if scenario.comms.loss_model == "gilbert_elliott" else 8.0
    )
    memory = _BASE_MEMORY + n * _PER_UAV_MEMORY[kind] + links * 100.0 + per_pair * n * n
    if recorders:
        memory += _RECORDER_MEMORY[0] + _RECORDER_MEMORY[1] * n
    base, per_uav = _PER_TICK_S
    per_tick = base + per_uav * n + _PER_SMALL_TEAM_UAV_S * min(n, 64) + _PER_LINK_S * expected_links(scenario)
    if kind == "mujoco":
        step, step_per_uav = _PER_PHYSICS_STEP_S
        per_tick += scenario.substeps * (step + step_per_uav * n)
    wall, log = ticks * per_tick, ticks * n * _LOG_BYTES_PER_UAV_TICK if recorders else 0.0
    if video is not None:  # (the loop waits for the render workers: their time adds to its own)
        fps, width, height = video
        frames, scale = duration * fps, max(1.0, width * height / _FRAME_PIXELS)
        wall += frames * (_FRAME_S * scale + _FRAME_PER_UAV_S * n)
        log += frames * _FRAME_BYTES * scale
    return Budget(memory, wall, log)


def expected_links(scenario: Scenario) -> float:
    """The links of a tick over the run, for the time estimate (see the
    module doc): the initial graph's mean degree grown 1.5x, at least 32, at
    most the complete graph's."""
    from ..core.network import proximity_graph

    n = scenario.n_uav
    if n < 2:
        return 0.0
    pairs = proximity_graph(scenario.uav_positions(), scenario.network.comm_range_m).n_links
    return n * min(n - 1.0, max(1.5 * 2 * pairs / n, 32.0)) / 2


def available_memory_bytes() -> float | None:
    """Memory the system can give a new process now (Linux ``MemAvailable``), or None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def _size(x: float) -> str:
    return f"{x / 1e9:.3g} GB" if x >= 1e9 else f"{x / 1e6:.3g} MB" if x >= 1e6 else f"{x / 1e3:.3g} kB"


def _duration(s: float) -> str:
    return f"{s:.3g} s" if s < 120 else f"{s / 60:.3g} min" if s < 7200 else f"{s / 3600:.3g} h"


def problems(b: Budget, out: Path | None, allow_large: bool) -> list[str]:
    """What stands in the way of a run with budget ``b`` writing to ``out``, one
    phrase each (to follow "this run"); empty means go ahead. Every estimate
    is a generous one, so ``allow_large`` lets the user try anyway."""
    if allow_large:
        return []
    found = []
    mem = available_memory_bytes()
    if mem is not None and b.memory_bytes > mem:
        found.append(f"needs about {_size(b.memory_bytes)} of memory, and this machine has {_size(mem)} free")
    if out is not None and b.log_bytes:
        probe = out
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        free = shutil.disk_usage(probe).free
        if b.log_bytes > free:
            found.append(
                f"needs about {_size(b.log_bytes)} for its recordings, and {probe} has {_size(free)} free "
                "(--no-mcap --no-rerun runs without them)"
            )
    if b.wall_s > LONG_RUN_S:
        found.append(f"would take about {_duration(b.wall_s)} on this machine")
    if b.log_bytes > LARGE_LOG_BYTES:
        found.append(f"would write about {_size(b.log_bytes)} of recordings")
    return found
