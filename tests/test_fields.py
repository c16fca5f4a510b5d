"""The field table is the one vocabulary: records, batches, schemas, the reader and the tables follow it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import mjtrack
from mjtrack.sim.fields import FIELD, FIELDS, GROUPS, TOPICS

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def short_run():
    return mjtrack.run(
        mjtrack.load_scenario(Path(__file__).parent.parent / "scenarios" / "paper_example1.toml"),
        plant="kinematic",
        duration_s=3.0,
        covariances=True,
    )


def test_every_field_is_recorded_with_its_shape(short_run):
    b = short_run.ticks
    assert set(b.fields) == {f.name for f in FIELDS if not f.optional}  # (a run without faults has no fault fields)
    K, n, L = len(b), short_run.n, int(b.link_offsets[-1])
    for f in FIELDS:
        if f.optional:
            continue
        lead = {"uav": (K, n), "target": (K,), "team": (K,), "link": (L,)}[f.group]
        assert getattr(b, f.name).shape == lead + f.shape, f.name


def test_names_are_unique_and_documented():
    assert len(FIELD) == len(FIELDS)
    cols = [(f.group, c) for f in FIELDS for c in f.cols]
    assert len(set(cols)) == len(cols)
    for f in FIELDS:
        assert f.doc and f.kind in ("realised", "commanded", "estimated", "measured", "derived")
        assert f.flattened or len(f.cols) in (1, f.size), f.name
    # one meaning per name: commanded and realised inputs are told apart
    assert FIELD["a_cmd"].kind == "commanded" and FIELD["a_real"].kind == "realised"
    assert FIELD["M_trace"].doc.startswith("trace of M")


def test_protobuf_schemas_are_the_table():
    from mjtrack.record.schemas import SCHEMAS
    from mjtrack.sim.fields import ESTIMATOR_FIELDS, ESTIMATOR_MESSAGE

    for group, cls in SCHEMAS.items():
        names = [fd.name for fd in cls.DESCRIPTOR.fields]
        fields = GROUPS[group] if group != "estimator" else ESTIMATOR_FIELDS
        assert names == ["t"] + [c for f in fields for c in f.cols]
        assert cls.DESCRIPTOR.name == (TOPICS[group][1] if group != "estimator" else ESTIMATOR_MESSAGE)


def test_realised_inputs_are_the_differences_of_the_state(short_run):
    r = short_run
    np.testing.assert_allclose(r.a_real[1:], np.diff(r.speed, axis=0) / 0.1, atol=1e-12)
    np.testing.assert_allclose(r.w_real[1:], np.diff(r.heading, axis=0) / 0.1, atol=1e-12)
    assert not r.a_real[0].any()
    np.testing.assert_allclose(r.M_trace, np.trace(r.M, axis1=2, axis2=3))
    np.testing.assert_allclose(r.error, np.linalg.norm(r.x_hat[..., :2] - r.target[:, None, :2], axis=2))


def test_frames_carry_every_column_but_the_flattened_covariance(short_run):
    uavs = short_run.frame("uavs")
    expect = ["t", "uav"] + [c for f in GROUPS["uav"] if not f.flattened and not f.optional for c in f.cols]
    assert list(uavs.columns) == expect and len(uavs) == len(short_run.ticks) * short_run.n
    links = short_run.frame("links")
    assert list(links.columns) == ["t", "i", "j", "distance", "initial"]
    assert len(links) == short_run.ticks.link_offsets[-1]
    with pytest.raises(ValueError, match="unknown table"):
        short_run.frame("nope")


def test_a_log_of_mjtrack_0_1_still_reads():
    """A log written by mjtrack 0.1 (fields r, a, w; no ranges or G_0 in the metadata)
    reads with today's names and equals the arrays that run produced in memory."""
    log = mjtrack.load_run(DATA / "legacy_v0_1_example1_3s.mcap")
    expected = np.load(DATA / "legacy_v0_1_example1_3s_expected.npz")
    newer = {  # (0.2)
        *("state_error", "nees", "mean_state_error", "mean_nees", "energy", "feedback_error_max"),
        *("safety_active", "safety_active_count", "uavs_alive", "detections", "delivery_ratio", "message_age"),
        *("min_failed_distance", "safety_unresolved", "safety_unresolved_count"),
        *("pairs_within_r", "initial_links_beyond_R"),
    }
    assert set(log.fields) == {f.name for f in FIELDS if not f.optional} - newer
    for name in expected.files:
        np.testing.assert_allclose(getattr(log, name), expected[name], rtol=0, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(log.a_real[1:], np.diff(log.speed, axis=0) / 0.1, atol=1e-9)  # old "a"
    h = log.header
    assert (h.n, h.R, h.r, h.r_a, h.plant, h.seed) == (4, 350.0, 50.0, 120.0, "kinematic", 1)
    assert sorted(zip(h.initial_i.tolist(), h.initial_j.tolist())) == [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    assert log.end.completed and log.end.ticks == 30
    m = mjtrack.run_metrics(log)
    assert m["n_ticks"] == 30 and m["claim_links_kept"]
    eta = log.x_hat - log.target[:, None, :]
    assert m["final_mean_state_error_m"] == pytest.approx(np.linalg.norm(eta[-1], axis=1).mean())
    assert m["guarantee_energy_initial"] == pytest.approx(3559.5, abs=0.1) and m["guarantee_applies"] is False
    assert m["max_pairs_within_r"] is None and m["initial_links_beyond_R_at_end"] is None  # (not known: not 0)
    assert m["kernel_compile_s"] is None  # (NaN in the end record: not recorded then)


def test_the_readme_field_table_is_the_table():
    """README's 'What a tick holds' is the field table, as mjtrack.sim.fields.markdown_table prints it."""
    from mjtrack.sim.fields import markdown_table

    text = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    assert markdown_table() in text, "README's field table is out of date: paste markdown_table() in"
    rows = [line for line in text.splitlines() if line.startswith("| `") and "` | `/" in line]
    assert [r.split("`")[1] for r in rows] == [f.name for f in FIELDS]
