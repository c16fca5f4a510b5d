"""Plants: what moves the UAVs and the target between sensor ticks.

Both plants share one interface (:class:`Plant`): ``reset()`` returns the
initial :class:`PlantState`; ``step(a, w, target_accel)`` holds the commands
for one sensor period T (zero-order hold) and returns the state at the next
tick; ``description()`` is the plant's model as text (the composed MJCF) and
``diagnostics()`` its warnings. ``kinematic`` integrates the paper's Eq. (10)
exactly and is the reference; ``mujoco`` simulates MJCF bodies moved by
actuator forces (its scene is composed in :mod:`.scene`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple, Protocol

import numpy as np

__all__ = ["PlantState", "Plant", "make_plant", "PLANTS"]

PLANTS = ("mujoco", "kinematic")


class PlantState(NamedTuple):
    """True state of UAVs and target at one instant.

    q: (N, 2) UAV positions, m (world x, y).
    p: (N, 2) UAV velocities over the ground, m/s.
    speed: (N,) p_v, m/s: the airspeed |p - W| in a wind W (the speed the
        limits and the autopilot act on), |p| in still air.
    heading: (N,) theta, rad (unwrapped): where the airframe points, which is
        the direction of its air-relative velocity (in a wind the ground track
        differs by the drift angle).
    target: (4,) [q_xi, p_xi], m and m/s.
    """

    q: np.ndarray
    p: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    target: np.ndarray


class Plant(Protocol):
    """What moves the UAVs and the target (see the module doc)."""

    #: short name, as in ``--plant`` and the logs.
    name: str

    def reset(self, rng: Mapping[str, np.random.Generator] | None = None) -> PlantState:
        """Put the plant in the scenario's initial state and return it.

        rng: the run's named streams (:func:`mjtrack.sim.loop.spawn_streams`);
        a plant draws what it needs from its own ones (the MuJoCo plant: the
        ``wind`` field and the ``airframe`` spread), the same draws for the
        same streams. None: those of the scenario's ``run.seed``.
        """
        ...

    def step(self, a: np.ndarray, w: np.ndarray, target_accel: np.ndarray) -> PlantState:
        """Advance one sensor period with a (N,) m/s^2, w (N,) rad/s and the
        target acceleration (2,) m/s^2 held constant."""
        ...

    def description(self) -> str:
        """The plant's model as text: the composed MJCF, or "" when it has none."""
        ...

    def diagnostics(self) -> dict[str, int] | None:
        """Warnings raised so far by name (MuJoCo's), or None for a plant that has none."""
        ...


def make_plant(name: str, scenario) -> Plant:
    """The plant called ``name`` (``mujoco`` or ``kinematic``) for ``scenario``."""
    if name == "kinematic":
        from .kinematic import KinematicPlant

        return KinematicPlant(scenario)
    if name == "mujoco":
        from .mujoco_plant import MujocoPlant

        return MujocoPlant(scenario)
    raise ValueError(f"unknown plant {name!r}; choose one of {', '.join(PLANTS)}")
