"""A thousand UAVs end to end: the shipped swarm1024 scenario through the CLI,
with both recorders, read back."""

import json

import numpy as np
import pytest

from mjtrack.analysis.runlog import load_run
from mjtrack.cli import main
from mjtrack.resources import scenario_path


@pytest.mark.slow
def test_swarm1024_runs_and_its_logs_read_back(tmp_path):
    out = tmp_path / "swarm"
    assert main(["run", str(scenario_path("swarm1024")), "--duration", "1.5", "--out", str(out)]) in (0, None)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_uav"] == 1024 and summary["n_ticks"] == 15
    run = load_run(out / "run.mcap")
    assert run.q.shape == (15, 1024, 2) and np.isfinite(run.x_hat).all()
    # the numbers in the log are the run's: links from the log equal a fresh graph of the logged positions
    from mjtrack.core.network import proximity_graph

    k = 7
    g = proximity_graph(run.q[k], run.header.R)
    lo, hi = run.ticks.link_offsets[k], run.ticks.link_offsets[k + 1]
    np.testing.assert_array_equal(run.ticks.link_i[lo:hi], g.a)
    np.testing.assert_array_equal(run.ticks.link_j[lo:hi], g.b)
    assert "uav1023/vel_x" in run.header.model_xml  # the composed scene rides along as model.xml
    assert (out / "run.rrd").stat().st_size > 0
