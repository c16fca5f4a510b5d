"""Recorders: run.mcap, run.rrd and run.mp4 read back with readers that are not ours."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import av
import numpy as np
import pytest
from conftest import EXAMPLES
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

import mjtrack
from mjtrack.analysis.logs import iter_batches, iter_ticks, read_header
from mjtrack.cli import main
from mjtrack.record import Recorders, VideoOptions, VideoRecorder
from mjtrack.record.events import ERROR, WARNING, EventDetector
from mjtrack.record.frames import FrameRenderer, frame_states
from mjtrack.record.mcap_writer import TOPICS
from mjtrack.record.rerun_writer import ENTITIES
from mjtrack.record.video import render_ticks
from mjtrack.sim.loop import Simulation
from mjtrack.sim.results import TickCollector

DURATION = 12.0
VIDEO = VideoOptions(width=160, height=120, fps=10, camera="topdown")
TIMING_KEYS = {"wall_time_s", "real_time_factor", "kernel_compile_s"}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Example 1 for 12 s on the MuJoCo plant with every recorder, plus the in-memory records."""
    out = tmp_path_factory.mktemp("rec")
    s = mjtrack.load_scenario(EXAMPLES[0])
    col = TickCollector(covariances=True)
    video = VideoRecorder(out / "run.mp4", VIDEO, still=out / "run.png")
    summary = Simulation(s, "mujoco", duration_s=DURATION).run([col, Recorders(out), video])
    bare = Simulation(s, "mujoco", duration_s=DURATION).run()
    return out, s, col.ticks, summary, bare, video


def _reader(path):
    f = open(path, "rb")
    return f, make_reader(f, decoder_factories=[DecoderFactory()])


def test_outputs_complete(recorded):
    out = recorded[0]
    for name in ("run.mcap", "run.rrd", "run.mp4", "run.png"):
        assert (out / name).stat().st_size > 1000, name
    assert not list(out.glob("*.partial"))


def test_recorders_do_not_change_results(recorded):
    _, _, _, summary, bare, _ = recorded
    strip = lambda d: {k: v for k, v in d.items() if k not in TIMING_KEYS}
    assert strip(summary) == strip(bare)


def test_mcap_topics_schemas_counts_and_times(recorded):
    out, s, traj, *_ = recorded
    f, r = _reader(out / "run.mcap")
    with f:
        summ = r.get_summary()
        names = {c.topic: summ.schemas[c.schema_id].name for c in summ.channels.values()}
        counts = {summ.channels[cid].topic: n for cid, n in summ.statistics.channel_message_counts.items()}
        assert dict(names.items()) == TOPICS
        K = traj.t.size
        for topic in ("/tf", "/scene", "/uavs/state", "/uavs/links", "/target/state", "/team/metrics"):
            assert counts[topic] == K, topic
        assert {c.compression for c in summ.chunk_indexes} == {"zstd"}
        for topic in ("/uavs/state", "/scene"):
            t = np.array([m.log_time for _, _, m in r.iter_messages(topics=[topic])])
            assert np.all(np.diff(t) > 0)
            np.testing.assert_array_equal(t, np.round(traj.t * 1e9).astype(np.int64))
        md = {m.name: m.metadata for m in r.iter_metadata()}
        assert md["mjtrack"]["seed"] == str(s.run.seed) and md["mjtrack"]["plant"] == "mujoco"
        assert "mujoco" in json.loads(md["mjtrack"]["versions"])
        assert md["mjtrack.end"]["completed"] == "true" and md["mjtrack.end"]["ticks"] == str(K)
        assert md["mjtrack.end"]["mujoco_warnings"] == "0" and float(md["mjtrack.end"]["wall_time_s"]) > 0
        att = {a.name: a.data for a in r.iter_attachments()}
        assert att["scenario.toml"].decode() == s.with_overrides({"run.duration_s": DURATION}).text  # (what ran)
        assert att["model.xml"].startswith(b"<mujoco")


def test_mcap_values_equal_the_records(recorded):
    out, _, traj, *_ = recorded
    f, r = _reader(out / "run.mcap")
    with f:
        msgs = [m for _, _, _, m in r.iter_decoded_messages(topics=["/uavs/state"])]
        team = [m for _, _, _, m in r.iter_decoded_messages(topics=["/team/metrics"])]
        tgt = [m for _, _, _, m in r.iter_decoded_messages(topics=["/target/state"])]
    q = np.array([np.column_stack([m.x, m.y]) for m in msgs])
    np.testing.assert_array_equal(q, traj.q)
    np.testing.assert_array_equal(np.array([m.est_x for m in msgs]), traj.x_hat[:, :, 0])
    np.testing.assert_array_equal(np.array([np.reshape(m.cov, (-1, 4, 4)) for m in msgs]), traj.M)
    np.testing.assert_array_equal(np.array([m.rho for m in msgs]), traj.rho)
    np.testing.assert_array_equal(np.array([m.a_cmd for m in msgs]), traj.a_cmd)
    np.testing.assert_array_equal(np.array([[m.x, m.y, m.vx, m.vy] for m in tgt]), traj.target)
    err = np.linalg.norm(traj.x_hat[:, :, :2] - traj.target[:, None, :2], axis=2).mean(axis=1)
    np.testing.assert_allclose([m.mean_error for m in team], err, rtol=1e-12)
    # Realised acceleration: backward difference of the logged speed.
    sp = np.array([m.speed for m in msgs])
    np.testing.assert_allclose(np.array([m.a_real for m in msgs])[1:], np.diff(sp, axis=0) / 0.1, atol=1e-9)


def test_mcap_scene_equals_the_records(recorded):
    """/scene and /tf decoded back: glyphs, links, estimates with 2-sigma ellipses, trails."""
    out, _, traj, *_ = recorded
    f, r = _reader(out / "run.mcap")
    with f:
        scenes = [m for _, _, _, m in r.iter_decoded_messages(topics=["/scene"])]
        tfs = [m for _, _, _, m in r.iter_decoded_messages(topics=["/tf"])]
    n = traj.q.shape[1]
    for k in (0, 1, 61, len(scenes) - 1):
        ents = {e.id.split("/")[0]: e for e in scenes[k].entities}
        q, th = traj.q[k], traj.heading[k]
        arrows = ents["uavs"].arrows
        np.testing.assert_allclose([[a.pose.position.x, a.pose.position.y] for a in arrows], q, rtol=1e-12)
        np.testing.assert_allclose(
            [2 * np.arctan2(a.pose.orientation.z, a.pose.orientation.w) for a in arrows],
            (th + np.pi) % (2 * np.pi) - np.pi,
            atol=1e-9,
        )
        tf = {t.child_frame_id: t for t in tfs[k].transforms}
        np.testing.assert_allclose([[tf[f"uav{i}"].translation.x, tf[f"uav{i}"].translation.y] for i in range(n)], q)
        assert tf["target"].translation.x == pytest.approx(traj.target[k, 0])
        init = np.array([[p.x, p.y] for p in ents["links"].lines[0].points]).reshape(-1, 2, 2)
        assert init.shape == (6, 2, 2) and not ents["links"].lines[1].points  # Example 1 keeps its 6 links
        for a, b in init:
            assert np.min(np.linalg.norm(q - a, axis=1)) < 1e-9 and np.min(np.linalg.norm(q - b, axis=1)) < 1e-9
        for e in scenes[k].entities:  # every entity stamped with the tick's time
            assert e.timestamp.seconds * 10**9 + e.timestamp.nanos == round(traj.t[k] * 1e9), e.id
        cube = ents["target"].cubes[0].pose
        np.testing.assert_allclose([cube.position.x, cube.position.y], traj.target[k, :2], rtol=1e-12)
        np.testing.assert_allclose(
            2 * np.arctan2(cube.orientation.z, cube.orientation.w), np.arctan2(traj.target[k, 3], traj.target[k, 2])
        )
        sp = ents["estimates"].spheres
        for i in range(n):
            dot, ell = sp[2 * i], sp[2 * i + 1]
            np.testing.assert_allclose([dot.pose.position.x, dot.pose.position.y], traj.x_hat[k, i, :2])
            np.testing.assert_allclose([ell.pose.position.x, ell.pose.position.y], traj.x_hat[k, i, :2])
            lam, vec = np.linalg.eigh(traj.M[k, i, :2, :2])  # ascending
            np.testing.assert_allclose([ell.size.x, ell.size.y], 4 * np.sqrt(lam[::-1]), rtol=1e-9)
            major = 2 * np.arctan2(ell.pose.orientation.z, ell.pose.orientation.w)  # the ellipse's x axis
            if lam[1] > 1.01 * lam[0]:  # (a round ellipse has no axis)
                assert abs(np.sin(major - np.arctan2(vec[1, 1], vec[0, 1]))) < 1e-6  # along the largest eigenvector
        if k == 0:
            assert "trail" not in ents
        else:
            tr = ents["trail"]
            assert tr.lifetime.seconds == 30
            pts = np.array([[p.x, p.y] for p in tr.lines[0].points]).reshape(n, 2, 2)
            np.testing.assert_allclose(pts[:, 0], traj.q[k - 1]) and np.testing.assert_allclose(pts[:, 1], q)
            assert len(tr.lines[0].colors) == 2 * n and len(tr.lines[1].points) == 2


def test_mcap_read_by_rerun_independent_decoder(recorded):
    from rerun.chunk import McapReader

    r = McapReader(recorded[0] / "run.mcap")
    info = {c.topic: (c.schema.name, c.message_count) for c in r.info().channels}
    assert info["/tf"] == ("foxglove.FrameTransforms", recorded[2].t.size)
    assert info["/scene"][0] == "foxglove.SceneUpdate"
    ents = {c.entity_path for c in r.stream().to_chunks()}
    assert {"/tf", "/scene", "/uavs/state", "/team/metrics"} <= ents
    lo, hi = r.time_bounds()
    assert lo == 0 and hi == round(recorded[2].t[-1] * 1e9)


def test_mjtrack_log_reader_round_trip(recorded):
    out, s, traj, *_ = recorded
    h = read_header(out / "run.mcap")
    assert h.n == 4 and h.plant == "mujoco" and h.scenario_toml == s.with_overrides({"run.duration_s": DURATION}).text
    ticks = list(iter_ticks(out / "run.mcap"))
    assert len(ticks) == traj.t.size
    np.testing.assert_array_equal(np.array([t.heading for t in ticks]), traj.heading)
    assert h.initial_i.size == 6  # example 1: complete graph on 4 UAVs


def test_two_variants_of_a_run_are_two_rerun_recordings(tmp_path):
    """Rerun merges files of one recording id: two --set variants of the same
    scenario, seed and plant got the same id, and the viewer overlaid them."""
    from rerun.chunk import RrdReader

    ids = []
    for name, extra in (("a", []), ("b", ["--set", "control.b=1.0"]), ("c", [])):
        args = ["run", str(EXAMPLES[0]), "--plant", "kinematic", "--duration", "1", "--no-mcap", "--no-progress"]
        assert main([*args, *extra, "--out", str(tmp_path / name)]) == 0
        ids.append([r.recording_id for r in RrdReader(tmp_path / name / "run.rrd").recordings()])
    assert ids[0] != ids[1] and ids[0] == ids[2]  # (the same run twice: one recording)
    assert ids[0][0].startswith("paper_example1-seed1-kinematic-")


def test_rrd_loads_with_entities_and_time_range(recorded):
    from rerun.chunk import RrdReader

    rd = RrdReader(recorded[0] / "run.rrd")
    assert [s.application_id for s in rd.recordings()] == ["mjtrack"]
    chunks = rd.stream().to_chunks()
    ents = {c.entity_path.lstrip("/") for c in chunks}
    assert set(ENTITIES) <= ents
    times = np.concatenate(
        [
            np.asarray(c.to_record_batch().column("sim_time").to_numpy()).astype("int64")
            for c in chunks
            if c.entity_path == "/world/uavs" and not c.is_static
        ]
    )
    K = recorded[2].t.size
    assert times.size == K
    assert times.min() == 0 and times.max() == round(recorded[2].t[-1] * 1e9)
    assert len(rd.blueprints()) == 1
    # how the run ended, as the MCAP's mjtrack.end says it (it held only completed and ticks)
    end = next(c for c in chunks if c.entity_path == "/run/end").to_record_batch()
    text = end.column("TextDocument:text").to_pylist()[0][0]
    assert f"completed: true\nticks: {K}\nwall_time_s: " in text and "reason: " in text


def _rrd_rows(path, entity, column):
    """{time_ns: value} of a temporal component column of ``entity`` in an .rrd."""
    from rerun.chunk import RrdReader

    out = {}
    for c in RrdReader(path).stream().to_chunks():
        if c.entity_path == entity and not c.is_static:
            rb = c.to_record_batch()
            t = np.asarray(rb.column("sim_time").to_numpy()).astype("int64")
            out.update(zip(t.tolist(), rb.column(column).to_pylist()))
    return out


def test_rrd_geometry_equals_the_records(recorded):
    """Positions, link segments and 2-sigma ellipses read back from run.rrd, against the records."""
    out, _, traj, *_ = recorded
    path = out / "run.rrd"
    t_ns = np.round(traj.t * 1e9).astype(np.int64)
    uavs = _rrd_rows(path, "/world/uavs", "Points2D:positions")
    links = _rrd_rows(path, "/world/links/initial", "LineStrips2D:strips")
    ells = _rrd_rows(path, "/world/estimates/ellipses", "LineStrips2D:strips")
    for k in (0, 37, traj.t.size - 1):
        q = traj.q[k]
        np.testing.assert_allclose(np.array(uavs[int(t_ns[k])]), q, rtol=1e-6)  # float32 in rerun
        segs = np.array(links[int(t_ns[k])])  # (L, 2, 2): both ends of each initial link
        assert segs.shape == (6, 2, 2)
        ends = {tuple(sorted(int(np.argmin(np.linalg.norm(q - e, axis=1))) for e in seg)) for seg in segs}
        assert ends == {(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)}
        assert len(ells[int(t_ns[k])]) == 4
        for i, strip in enumerate(ells[int(t_ns[k])]):  # every point has Mahalanobis distance 2
            d = np.array(strip) - traj.x_hat[k, i, :2]
            m2 = np.einsum("pi,ij,pj->p", d, np.linalg.inv(traj.M[k, i, :2, :2]), d)
            np.testing.assert_allclose(m2, 4.0, rtol=1e-3)


def test_rrd_trails_are_their_knots_then_a_head(recorded):
    """A trail as the viewer shows it at a tick: the knots last sent (the
    positions at each whole second, sent only at those ticks) then the head
    (sent every tick) from the newest knot to the UAV; so is the target's path."""
    out, _, traj, *_ = recorded
    path = out / "run.rrd"
    t_ns = np.round(traj.t * 1e9).astype(np.int64)
    knots = _rrd_rows(path, "/world/uavs/trails", "LineStrips2D:strips")
    heads = _rrd_rows(path, "/world/uavs/trails/head", "LineStrips2D:strips")
    path_knots = _rrd_rows(path, "/world/target/path", "LineStrips2D:strips")
    path_heads = _rrd_rows(path, "/world/target/path/head", "LineStrips2D:strips")
    every_second = [int(t) for t in t_ns[::10]]  # (T = 0.1 s)
    assert sorted(knots) == sorted(path_knots) == every_second
    assert sorted(heads) == sorted(path_heads) == t_ns.tolist()
    for k in (0, 9, 37, traj.t.size - 1):
        last = 10 * (k // 10)  # the tick of the newest knot
        trail = np.array(knots[int(t_ns[last])])  # (N, knots, 2)
        np.testing.assert_allclose(trail, traj.q[: last + 1 : 10].transpose(1, 0, 2), rtol=1e-6)
        head = np.array(heads[int(t_ns[k])])  # (N, 2, 2)
        np.testing.assert_allclose(head, np.stack([traj.q[last], traj.q[k]], axis=1), rtol=1e-6)
        target_path = np.array(path_knots[int(t_ns[last])])[0]  # (knots, 2)
        np.testing.assert_allclose(target_path, traj.target[: last + 1 : 10, :2], rtol=1e-6)
        np.testing.assert_allclose(np.array(path_heads[int(t_ns[k])])[0], traj.target[[last, k], :2], rtol=1e-6)


def test_rrd_trails_keep_their_last_30_s_across_flushes(tmp_path):
    """A 45 s run sent in batches of 13 ticks, flushed every 7 (mid-interval): from
    t = 30 s a trail holds the last 31 knots (30 s), and knots then head still
    give the UAV's path at every tick."""
    from mjtrack.record.rerun_writer import RerunSink

    run = mjtrack.run(mjtrack.load_scenario(EXAMPLES[0]), plant="kinematic", duration_s=45.0, covariances=True)
    sink = RerunSink(tmp_path / "run.rrd", run.header, flush_ticks=7)
    K = len(run.ticks)
    for lo in range(0, K, 13):
        sink.write(run.ticks.slice(lo, min(lo + 13, K)))
    sink.close(run.end)
    q, t_ns = run.ticks.q, np.round(run.ticks.t * 1e9).astype(np.int64)
    knots = _rrd_rows(tmp_path / "run.rrd", "/world/uavs/trails", "LineStrips2D:strips")
    heads = _rrd_rows(tmp_path / "run.rrd", "/world/uavs/trails/head", "LineStrips2D:strips")
    assert len(knots) == (K - 1) // 10 + 1 and len(heads) == K  # (a knot at ticks 0, 10, ...)
    for k in range(0, K, 7):
        last = 10 * (k // 10)
        first = max(0, last - 300)  # 30 s of knots before the newest
        np.testing.assert_allclose(
            np.array(knots[int(t_ns[last])]), q[first : last + 1 : 10].transpose(1, 0, 2), rtol=1e-6
        )
        np.testing.assert_allclose(np.array(heads[int(t_ns[k])]), np.stack([q[last], q[k]], axis=1), rtol=1e-6)
    assert np.array(knots[int(t_ns[10 * ((K - 1) // 10)])]).shape[1] == 31


def test_rrd_ellipses_of_a_large_team_have_16_sides(tmp_path):
    """Beyond 64 UAVs each 2-sigma ellipse is a closed 16-gon (17 points, within 1.9 %
    of the ellipse: half the bytes of 32 sides), its vertices on the ellipse."""
    from mjtrack.record.rerun_writer import RerunSink

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides({"uavs.grid": {"count": 100, "spacing_m": 150.0}})
    run = mjtrack.run(s, plant="kinematic", duration_s=0.5, covariances=True)
    sink = RerunSink(tmp_path / "run.rrd", run.header)
    sink.write(run.ticks)
    sink.close(run.end)
    ells = _rrd_rows(tmp_path / "run.rrd", "/world/estimates/ellipses", "LineStrips2D:strips")
    k = len(run.ticks) - 1
    strips = ells[round(float(run.ticks.t[k]) * 1e9)]
    assert len(strips) == 100 and {len(x) for x in strips} == {17}
    for i in (0, 57, 99):
        d = np.array(strips[i]) - run.ticks.x_hat[k, i, :2]
        m2 = np.einsum("pi,ij,pj->p", d, np.linalg.inv(run.ticks.M[k, i, :2, :2]), d)
        np.testing.assert_allclose(m2, 4.0, rtol=1e-3)
        np.testing.assert_allclose(strips[i][0], strips[i][-1], rtol=1e-6)  # (closed)


def test_log_batches_equal_the_records(recorded):
    """Every field of every tick read back from run.mcap in batches (concatenated) equals the in-memory batch."""
    from mjtrack.sim.fields import FIELDS, TickBatch

    out, _, traj, *_ = recorded
    back = TickBatch.concat(list(iter_batches(out / "run.mcap", size=7)))
    assert set(back.fields) == {f.name for f in FIELDS if not f.optional} == set(traj.fields)
    np.testing.assert_array_equal(back.t, traj.t)
    np.testing.assert_array_equal(back.link_offsets, traj.link_offsets)
    for f in FIELDS:
        if f.optional:
            continue
        np.testing.assert_array_equal(getattr(back, f.name), getattr(traj, f.name), err_msg=f.name)
    for k in (0, 13, len(traj) - 1):  # ticks as views
        a, c = back[k], traj[k]
        for name in ("k", "t", "q", "x_hat", "M", "link_i", "link_dist", "mean_error", "min_pair"):
            np.testing.assert_array_equal(getattr(a, name), getattr(c, name), err_msg=name)


@pytest.mark.video
def test_video_frames_size_and_content(recorded):
    out, _, traj, _, _, video = recorded
    with av.open(str(out / "run.mp4")) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    expected = int(np.floor(traj.t[-1] * VIDEO.fps + 1e-9)) + 1
    assert len(frames) == expected == video.frames
    assert frames[0].shape == (VIDEO.height, VIDEO.width, 3)
    assert all(f.std() > 10 for f in frames[:: len(frames) // 5])  # not blank
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 2  # changes over time
    # what made it, in the video's own tags and the still's text chunk (read by PyAV and Pillow)
    header = read_header(out / "run.mcap")
    with av.open(str(out / "run.mp4")) as c:
        title, made = c.metadata["title"], json.loads(c.metadata["comment"])
    assert title == f"{header.scenario_name} / {header.plant} / seed {header.seed}"
    assert made["seed"] == str(header.seed) and made["versions"] == header.versions
    assert made["scenario_toml"] == header.scenario_toml
    from PIL import Image

    assert json.loads(Image.open(out / "run.png").text["mjtrack"]) == made


@pytest.mark.video
def test_frame_shows_uavs_and_links_where_the_state_says(recorded):
    out, *_ = recorded
    header = read_header(out / "run.mcap")
    ticks = list(iter_ticks(out / "run.mcap"))[:11]
    opts = VideoOptions(width=320, height=240, fps=10, camera="topdown")
    fr = FrameRenderer(header, opts)
    st = list(frame_states(ticks, opts.fps))[-1]
    img = fr.frame(st, text=False)
    z = header.altitude_m
    uv = fr.project(np.column_stack([st.q, np.full(4, z)])).round().astype(int)
    colours = (fr.colours[:, :3] * 255).astype(int)
    ground = img[uv[:, 1].max() + 30 :, :].reshape(-1, 3).astype(float).mean(axis=0)
    for (u, v), c in zip(uv, colours):
        # Lighting darkens the marker, so compare chromaticity (direction in RGB).
        patch = img[max(v - 2, 0) : v + 3, max(u - 2, 0) : u + 3].reshape(-1, 3).astype(float)
        cos = patch @ c / (np.linalg.norm(patch, axis=1) * np.linalg.norm(c) + 1e-9)
        assert cos.max() > 0.995, (u, v, c, patch)
        assert ground @ c / (np.linalg.norm(ground) * np.linalg.norm(c)) < 0.97  # the ground alone would fail
    # Midpoint of an initial link: the link's white (no UAV is achromatic).
    i, j = ticks[-1].link_i[0], ticks[-1].link_j[0]
    mid = fr.project(np.array([[*(st.q[i] + st.q[j]) / 2, z]]))[0].round().astype(int)
    patch = img[mid[1] - 1 : mid[1] + 2, mid[0] - 1 : mid[0] + 2].reshape(-1, 3).astype(int)
    assert np.any((patch.min(axis=1) > 200) & (np.ptp(patch, axis=1) < 30)), patch


@pytest.mark.video
def test_render_from_log(recorded, tmp_path):
    out, *_ = recorded
    n = render_ticks(
        iter_batches(out / "run.mcap"),
        read_header(out / "run.mcap"),
        VideoOptions(width=160, height=120, fps=5, camera="group"),
        tmp_path / "re.mp4",
        tmp_path / "re.png",
        workers=1,
    )
    with av.open(str(tmp_path / "re.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == n > 30
    assert (tmp_path / "re.png").stat().st_size > 100


class _T:
    def __init__(self, t, i, j, d, sat):
        self.t, self.link_i, self.link_j, self.link_dist = t, np.array(i), np.array(j), np.array(d, float)
        self.saturated = np.array(sat)
        self.a_cmd = self.w_cmd = np.zeros(3)

    def has(self, name):  # (as a Tick: a run without faults)
        return hasattr(self, name)


def test_events_from_synthetic_ticks():
    det = EventDetector(3, r_a=120.0, r=50.0, initial_i=np.array([0, 1]), initial_j=np.array([1, 2]))
    assert det(_T(0.0, [0, 1], [1, 2], [200, 200], [0, 0, 0])) == []
    ev = det(_T(0.1, [0, 0], [1, 2], [110, 300], [0, 1, 0]))  # 1-2 lost (initial), 0-2 formed, 0-1 < r_a
    kinds = sorted(e.kind for e in ev)
    assert kinds == ["initial_link_lost", "link_formed", "saturation", "within_r_a"]
    assert [e.level for e in ev if e.kind == "initial_link_lost"] == [WARNING]
    ev = det(_T(0.2, [0, 0], [1, 2], [40, 300], [0, 1, 0]))
    assert [(e.kind, e.level) for e in ev] == [("within_r", ERROR)]
    assert det(_T(0.3, [0, 0], [1, 2], [40, 300], [0, 1, 0])) == []


def test_events_of_faults_say_what_caused_them():
    """A failed UAV's links go with it (INFO, after its failure: not an initial
    link lost, which the claims over the live UAVs do not count), and a
    scheduled failure of a pair out of range says so."""
    from mjtrack.record.events import INFO

    det = EventDetector(
        3, r_a=120.0, r=50.0, initial_i=np.array([0, 1]), initial_j=np.array([1, 2]), link_failures=((2, 0, 0.2, 0.3),)
    )

    def tick(t, i, j, d, alive):
        x = _T(t, i, j, d, [0, 0, 0])
        x.alive, x.link_delivered = np.array(alive), np.full(len(i), 2)
        return x

    assert det(tick(0.0, [0, 1], [1, 2], [200, 200], [1, 1, 1])) == []
    ev = det(tick(0.1, [], [], [], [1, 0, 1]))  # UAV 1 fails: both its (initial) links go
    assert [(e.kind, e.level) for e in ev] == [("uav_failed", ERROR), ("link_lost", INFO), ("link_lost", INFO)]
    assert all("with failed UAV 1" in e.message for e in ev[1:])
    ev = det(tick(0.2, [], [], [], [1, 0, 1]))  # 0 - 2 scheduled to fail, but not linked
    assert [(e.kind, e.level, e.message) for e in ev] == [
        ("link_failed", INFO, "link failed (scheduled): UAV 2 - UAV 0 (not linked now)")
    ]
    ev = det(tick(0.3, [0], [2], [300], [1, 0, 1]))  # linked again as its failure ends
    assert [(e.kind, e.level) for e in ev] == [("link_formed", INFO), ("link_restored", INFO)]


@pytest.mark.slow
def test_ctrl_c_leaves_a_finalised_mcap(tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "mjtrack",
        "run",
        str(EXAMPLES[0]),
        "--duration",
        "3000",
        "--out",
        str(tmp_path),
        "--plant",
        "kinematic",
    ]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not (tmp_path / "run.mcap.partial").exists() and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(1.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "SIGINT: stopped at t =" in err and "Traceback" not in err
    assert not (tmp_path / "summary.json").exists()
    assert not list(tmp_path.glob("*.partial"))
    f, r = _reader(tmp_path / "run.mcap")
    with f:
        md = {m.name: m.metadata for m in r.iter_metadata()}
        assert md["mjtrack.end"]["completed"] == "false"
        n = r.get_summary().statistics.channel_message_counts
        assert min(n.values()) > 10
    ticks = list(iter_ticks(tmp_path / "run.mcap"))
    assert len(ticks) == int(md["mjtrack.end"]["ticks"])


def _video_run(out, resolution: str) -> subprocess.Popen:
    """``mjtrack run`` of Example 1 with a video, in its own process group, once
    its log exists (so its loop runs)."""
    cmd = [sys.executable, "-m", "mjtrack", "run", str(EXAMPLES[0]), "--duration", "60", "--out", str(out),
           "--video", "--resolution", resolution, "--no-progress"]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 60
    while not (out / "run.mcap.partial").exists() and time.time() < deadline:
        time.sleep(0.05)
    return p


@pytest.mark.slow
@pytest.mark.video
@pytest.mark.parametrize("after_s", [1.0, 2.5, 4.0])
def test_two_quick_ctrl_cs_during_a_video_run_exit_promptly(after_s, tmp_path):
    """Two SIGINTs 0.1 s apart, while the run steps or while its video drains:
    the command exits 130 within seconds, leaving no process behind (it could
    hang: a signal halfway through a message to a worker garbled that
    worker's stream, and one during the logs' closing left their workers to
    an exit handler that waited for them)."""
    p = _video_run(tmp_path, "160x120")
    time.sleep(after_s)
    for _ in range(2):
        os.killpg(p.pid, signal.SIGINT)  # (to the group, as a terminal's Ctrl-C)
        time.sleep(0.1)
    try:
        _, err = p.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        raise AssertionError("the run did not exit within 30 s of two Ctrl-Cs") from None
    assert p.returncode in (0, 130), err  # (0: it had finished before the signals)
    assert "Traceback" not in err
    left = subprocess.run(["pgrep", "-g", str(p.pid)], capture_output=True, text=True).stdout.split()
    assert not left, left


@pytest.mark.slow
@pytest.mark.video
def test_a_second_ctrl_c_stops_a_draining_video_at_once(tmp_path):
    """The first Ctrl-C stops the run and lets the video render its backlog; a
    second one stops that at once: the logs finalised, the video left .partial
    and named so. (The main thread waited in a send the signals were held for,
    or in a join a signal delivered to the encoder thread did not wake: the
    second Ctrl-C did nothing, for 4 s here and 42 s at 1024 UAVs.)"""
    p = _video_run(tmp_path, "320x240")
    time.sleep(3.0)
    os.killpg(p.pid, signal.SIGINT)
    time.sleep(0.5)
    os.killpg(p.pid, signal.SIGINT)
    t2 = time.time()
    _, err = p.communicate(timeout=60)
    assert time.time() - t2 < 2.0, err
    assert p.returncode == 130 and "Traceback" not in err, err
    assert (tmp_path / "run.mcap").exists() and (tmp_path / "run.rrd").exists()
    assert (tmp_path / "run.mp4.partial").exists() and "incomplete" in err and "run.mp4.partial" in err, err


def test_an_interrupted_close_stops_the_recorder_workers_at_once(tmp_path, monkeypatch):
    """A Ctrl-C while the recorders close their logs stops their workers then and
    there (they ignore SIGTERM, so left to multiprocessing's exit handler they
    could keep it waiting); they close their logs as abandoned first, within
    a short grace."""
    import multiprocessing

    def interrupted(self, end):
        raise KeyboardInterrupt

    monkeypatch.setattr(Recorders, "_close_workers", interrupted)
    rec = Recorders(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        Simulation(mjtrack.load_scenario(EXAMPLES[0]), "kinematic", duration_s=1.0).run([rec])
    assert not [p for p in multiprocessing.active_children() if p.is_alive()]
    assert not rec._workers
    end = mjtrack.load_run(tmp_path / "run.mcap").end
    assert not end.completed and "stopped before the run ended" in end.reason


def test_large_team_scene_every_few_ticks_whatever_the_batches(tmp_path):
    """Beyond 64 UAVs /scene is written every ceil(N / 64) ticks: batches of any
    size (one tick, none of them a scene tick) give the same /scene ticks."""
    from mjtrack.record.mcap_writer import McapSink

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"uavs.positions_m": None, "uavs.grid": {"count": 130, "spacing_m": 150.0}, "run.duration_s": 1.2}
    )
    run = mjtrack.run(s, plant="kinematic", covariances=True)
    b, K = run.ticks, len(run.ticks.t)
    for size in (1, 2, 25):
        sink = McapSink(tmp_path / f"b{size}.mcap", run.header)
        assert sink.scene_every == 3
        for lo in range(0, K, size):
            sink.write(b.slice(lo, min(lo + size, K)))
        sink.close(run.end)
        f, r = _reader(tmp_path / f"b{size}.mcap")
        with f:
            times = [m.log_time for _, _, m in r.iter_messages(topics=["/scene"])]
        assert times == [round(t * 1e9) for t in b.t[::3]], size


@pytest.mark.parametrize("name", ["paper_example1", "grid16"])
def test_event_detector_quiet_batches_change_nothing(name):
    """EventDetector.batch gives the events that passing every tick gives,
    tick by tick (falling back to the ticks where it returns None), and takes
    most batches whole."""
    from mjtrack.core.network import LinkSet
    from mjtrack.sim.fields import TickBatch

    s = mjtrack.load_scenario(EXAMPLES[0].parent / f"{name}.toml")
    sim = Simulation(s, "kinematic", duration_s=40.0)
    parts = sim.build()
    h = parts.header
    recs = list(sim.steps(parts))
    init = LinkSet(h.n, h.initial_i, h.initial_j)
    batches = [TickBatch.from_records(recs[k : k + 25], init, None, sim.T) for k in range(0, len(recs), 25)]

    def detector():
        return EventDetector(h.n, h.r_a, h.r, h.initial_i, h.initial_j)

    every, fast, whole, from_batch = detector(), detector(), 0, 0
    want = [[(e.t, e.level, e.kind, e.message) for e in every(tick)] for b in batches for tick in b]
    got = []
    for b in batches:
        ev = fast.batch(b)
        whole += ev is not None
        from_batch += sum(map(len, ev)) if ev is not None else 0
        got += [[(e.t, e.level, e.kind, e.message) for e in x] for x in (ev if ev is not None else map(fast, b))]
    assert got == want and any(want)
    assert whole > 0 and from_batch > 0  # (close pairs and saturation starts found batch-wise)


def test_recorders_worker_layouts_write_the_same_files(tmp_path):
    """Both sinks in one worker (small teams' default) or one each: the same
    MCAP messages (and as the MCAP sink run inline) and the same Rerun data.
    (Rerun is not run inline here: its threads would stay in this process,
    and forking a process with threads risks a child stuck on a lock.)"""
    from rerun.chunk import RrdReader

    s = mjtrack.load_scenario(EXAMPLES[0])
    out = {}
    layouts = (("inline", {"sinks": ("mcap",), "background": False}), ("one", {"workers": 1}), ("two", {"workers": 2}))
    for name, kw in layouts:
        (tmp_path / name).mkdir()
        Simulation(s, "kinematic", duration_s=10.0).run([Recorders(tmp_path / name, **kw)])
        with open(tmp_path / name / "run.mcap", "rb") as f:
            out[name] = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]
    assert out["one"] == out["inline"] == out["two"] and len(out["inline"]) > 600
    rrd = {}
    for name in ("one", "two"):
        rows: dict = {}
        for c in RrdReader(tmp_path / name / "run.rrd").stream().to_chunks():
            if not c.is_static:
                rb = c.to_record_batch()
                for col in rb.schema.names:
                    if "rowid" not in col.lower().replace("_", ""):
                        rows.setdefault((c.entity_path, col), []).extend(rb.column(col).to_pylist())
        rrd[name] = rows
    assert rrd["one"] == rrd["two"] and len(rrd["one"]) > 20


def test_workers_start_from_a_clean_server_where_native_threads_run(tmp_path):
    """A process with a Rerun recording of its own (native threads a fork would
    copy without their threads) starts the recorder workers from a forkserver;
    the files are the same either way. In a fresh process it forks."""
    code = f"""
import json, sys
from pathlib import Path
import mjtrack
from mjtrack.record import workers
from mjtrack.record.workers import Recorders
s = mjtrack.load_scenario({str(EXAMPLES[0])!r}).with_overrides({{"run.duration_s": 2.0}})
out = Path({str(tmp_path)!r})
(out / "a").mkdir(); (out / "b").mkdir()
first = workers._start_method()
mjtrack.Simulation(s, "kinematic").run([Recorders(out / "a")])
mjtrack.Simulation(s, "kinematic").run([Recorders(out / "b", background=False)])  # Rerun threads in this process
second = workers._start_method()
mjtrack.Simulation(s, "kinematic").run([Recorders(out / "b")])
print(json.dumps([first, second]))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == ["fork", "forkserver"]
    a, b = (list(iter_ticks(tmp_path / d / "run.mcap")) for d in "ab")
    assert len(a) == len(b) == 20
    np.testing.assert_array_equal(np.array([t.q for t in a]), np.array([t.q for t in b]))
    from rerun.chunk import RrdReader

    assert [r.application_id for r in RrdReader(tmp_path / "b" / "run.rrd").recordings()] == ["mjtrack"]


def test_the_rrd_closes_at_once_while_a_forked_process_holds_its_pipe(tmp_path):
    """Inline recorders, and a process forked mid-run (as a video worker is)
    that outlives the run: it holds a copy of the write end of the pipe that
    run.rrd is written through, and the file still closes at once, complete."""
    import os

    from rerun.chunk import RrdReader

    class Fork:
        pid = 0

        def start(self, header):
            pass

        def __call__(self, rec):
            if rec.k == 5:
                self.pid = os.fork()
                if self.pid == 0:  # the child: hold every descriptor for a while
                    time.sleep(30)
                    os._exit(0)

        def finish(self, end):
            pass

    fork = Fork()
    t0 = time.monotonic()
    try:
        Simulation(mjtrack.load_scenario(EXAMPLES[0]), "kinematic", duration_s=3.0).run(
            [fork, Recorders(tmp_path, ("rerun",), background=False)]
        )
        elapsed = time.monotonic() - t0
    finally:
        if fork.pid:
            os.kill(fork.pid, signal.SIGKILL)
            os.waitpid(fork.pid, 0)
    assert elapsed < 15, elapsed
    chunks = RrdReader(tmp_path / "run.rrd").stream().to_chunks()
    assert sum(c.num_rows for c in chunks if c.entity_path == "/world/uavs" and not c.is_static) == 30


def test_the_rrd_file_pump_closes_twice_and_leaks_nothing_when_rerun_refuses(tmp_path, monkeypatch):
    import os

    from mjtrack.record import rerun_writer
    from mjtrack.sim.records import RunHeader

    def fds():
        return len(os.listdir("/proc/self/fd"))

    class Silent:  # a recording that opens the pipe and writes nothing
        def save(self, path, **kwargs):
            pass

    pump = rerun_writer._FilePump(tmp_path / "a.rrd")
    pump.connect(Silent())
    pump.close()
    pump.close()  # (a worker closing its sinks again after a failure)
    before = fds()

    def refuse(self, path, **kwargs):
        raise RuntimeError("no blueprint")

    monkeypatch.setattr(rerun_writer.rr.RecordingStream, "save", refuse)  # Rerun refuses the pipe
    sim = Simulation(mjtrack.load_scenario(EXAMPLES[0]), "kinematic", duration_s=1.0)
    header = sim.build().header
    assert isinstance(header, RunHeader)
    with pytest.raises(RuntimeError, match="no blueprint"):
        rerun_writer.RerunSink(tmp_path / "b.rrd", header)
    assert fds() == before


@pytest.mark.parametrize("shuffled", [False, True])
def test_event_detector_on_a_large_moving_team_equals_set_arithmetic(rng, shuffled):
    """Links that change every tick at 150 UAVs (the binary-search path, in the
    graph's sorted order and shuffled) against Python sets of the pairs:
    formed, lost (initial or not), newly closer than r_a and within r, with
    the distances the messages give."""
    from mjtrack.core.network import proximity_graph

    n, R, r_a, r = 150, 350.0, 120.0, 50.0
    q = rng.uniform(0, 1800, (n, 2))
    v = rng.normal(0, 8, (n, 2))
    g0 = proximity_graph(q, R)
    det = EventDetector(n, r_a, r, g0.a, g0.b)
    initial = set(zip(g0.a.tolist(), g0.b.tolist()))
    links, close_a, close_r = set(initial), set(), set()
    seen: set[str] = set()
    for k in range(30):
        q = q + v
        g = proximity_graph(q, R)
        order = rng.permutation(g.n_links) if shuffled else np.arange(g.n_links)
        tick = SimpleNamespace(
            t=0.1 * k, link_i=g.a[order], link_j=g.b[order], link_dist=g.dist[order],
            saturated=np.zeros(n, bool), a_cmd=np.zeros(n), w_cmd=np.zeros(n), has=lambda name: False,
        )  # fmt: skip
        got = sorted((e.kind, e.message) for e in det(tick))
        now = set(zip(g.a.tolist(), g.b.tolist()))
        dist = dict(zip(zip(g.a.tolist(), g.b.tolist()), g.dist.tolist()))
        name = lambda p: f"UAV {p[0]} - UAV {p[1]}"
        want = [("link_formed", f"link formed: {name(p)}") for p in now - links]
        want += [
            ("initial_link_lost", f"initial link lost: {name(p)}")
            if p in initial
            else ("link_lost", f"link lost: {name(p)}")
            for p in links - now
        ]
        ca = {p for p in now if dist[p] < r_a}
        cr = {p for p in now if dist[p] <= r}
        want += [("within_r_a", f"{name(p)} closer than r_a = {r_a:g} m ({dist[p]:.1f} m)") for p in ca - close_a]
        want += [("within_r", f"{name(p)} within safety distance r = {r:g} m ({dist[p]:.1f} m)") for p in cr - close_r]
        assert got == sorted(want), k
        seen.update(kind for kind, _ in want)
        links, close_a, close_r = now, ca, cr
    assert seen == {"link_formed", "link_lost", "initial_link_lost", "within_r_a", "within_r"}
