"""mjtrack: multi-UAV cooperative target tracking on MuJoCo physics.

Quick use::

    import mjtrack
    s = mjtrack.load_scenario("scenarios/paper_example1.toml")
    s = s.with_overrides({"estimation.consensus_gain": 0.0})
    res = mjtrack.run(s, plant="kinematic")
    res.summary["mean_error_after_10s_m"], res.x_hat.shape   # (K, N, 4)
    log = mjtrack.load_run("out/r/run.mcap")                 # the same names, read from a log

The package is layered; a module imports only from the layers below it
(``tests/test_layers.py`` checks this):

    core/         the numerical core (numpy, scipy): motion, sensing, network, estimation, control, metrics
    sim/          the runtime: scenarios, the loop, records and the field table, plants and the MJCF scene
    record/       writers: MCAP, Rerun and video recorders
    analysis/     the read side: logs, metrics, figures, report, export
    experiments/  sweeps, fidelity studies, benchmarks
    cli.py        the ``mjtrack`` command

with ``files``, ``style``, ``resources`` (helpers every layer may use) at
the bottom. Names here are imported on first use, so ``import mjtrack``
stays cheap.
"""

from __future__ import annotations

import os as _os
import sys as _sys

from ._lazy import lazy_attributes as _lazy_attributes

# MuJoCo chooses its OpenGL backend when it is first imported; headless Linux
# renders offscreen through EGL (Mesa llvmpipe on a CPU, the driver on a GPU).
_USER_GL = "MUJOCO_GL" in _os.environ
if _sys.platform.startswith("linux") and "mujoco" not in _sys.modules:
    _os.environ.setdefault("MUJOCO_GL", "egl")
    _os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])

#: The OpenGL backend offscreen rendering uses (``MUJOCO_GL`` as the user set
#: it, else EGL on Linux): what the video workers get, even where this process
#: itself loads no OpenGL (:func:`no_gl_in_process`).
RENDER_GL = _os.environ.get("MUJOCO_GL", "")


def no_gl_in_process() -> None:
    """Let MuJoCo load no OpenGL in this process (``MUJOCO_GL=disable``).

    For commands that never render in their own process (the video renders
    in worker processes, which get :data:`RENDER_GL`): loading EGL costs
    about 30 ms of every start. Does nothing once ``mujoco`` is imported, or
    where the user chose a backend.
    """
    if not _USER_GL and "mujoco" not in _sys.modules and _os.environ.get("MUJOCO_GL") == "egl":
        _os.environ["MUJOCO_GL"] = "disable"


__version__ = "0.2.0"

__all__ = [
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "parse_scenario",
    "Simulation",
    "StepRecord",
    "RunHeader",
    "RunEnd",
    "RunData",
    "TickCollector",
    "FIELDS",
    "run",
    "load_run",
    "run_metrics",
    "__version__",
]

__getattr__, __dir__ = _lazy_attributes(
    __name__,
    {
        "Scenario": ".sim.scenario",
        "ScenarioError": ".sim.scenario",
        "load_scenario": ".sim.scenario",
        "parse_scenario": ".sim.scenario",
        "Simulation": ".sim.loop",
        "StepRecord": ".sim.records",
        "RunHeader": ".sim.records",
        "RunEnd": ".sim.records",
        "RunData": ".sim.results",
        "TickCollector": ".sim.results",
        "FIELDS": ".sim.fields",
        "run": ".sim.results",
        "load_run": ".analysis.runlog",
        "run_metrics": ".analysis.metrics",
    },
)
