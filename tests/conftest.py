from pathlib import Path

import numpy as np
import pytest

import mjtrack

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
EXAMPLES = [ROOT / "scenarios" / "paper_example1.toml", ROOT / "scenarios" / "paper_example2.toml"]


@pytest.fixture
def example1():
    return mjtrack.load_scenario(EXAMPLES[0])


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
