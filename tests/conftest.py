import os
from pathlib import Path

import numpy as np
import pytest

import mjtrack

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
EXAMPLES = [ROOT / "scenarios" / "paper_example1.toml", ROOT / "scenarios" / "paper_example2.toml"]


@pytest.fixture(autouse=True)
def _keep_the_gl_backend(monkeypatch):
    """Each test gets MUJOCO_GL back as it found it. The CLI's ``main`` turns
    OpenGL off in its own process (``MUJOCO_GL=disable``, see
    :func:`mjtrack.no_gl_in_process`) if MuJoCo is not imported yet; called
    in the test process, that would reach every process a later test starts
    (a video's renderers among them)."""
    if "MUJOCO_GL" in os.environ:
        monkeypatch.setenv("MUJOCO_GL", os.environ["MUJOCO_GL"])
    else:
        monkeypatch.delenv("MUJOCO_GL", raising=False)


@pytest.fixture
def example1():
    return mjtrack.load_scenario(EXAMPLES[0])


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def random_team(rng, n, spread=800.0):
    """A random team's state for kernel tests: initial positions q0 in a square of side
    ``spread`` (m), positions q moved from them, velocities p from speeds 20-30 m/s and
    headings theta, and estimates x_hat near (600, 600)."""
    q0 = rng.uniform(0, spread, (n, 2))
    q = q0 + rng.normal(0, 60, (n, 2))
    theta = rng.uniform(-np.pi, np.pi, n)
    speed = rng.uniform(20, 30, n)
    p = speed[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)
    x_hat = np.hstack([rng.normal(600, 50, (n, 2)), rng.normal(10, 5, (n, 2))])
    return q0, q, p, speed, theta, x_hat
