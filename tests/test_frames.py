"""Video frames that explain themselves, checked on the pixels: every UAV in frame,
clear of the text boxes, numbered, on a metric scale; the target visible; the legend
drawn as the scene is."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT

import mjtrack
from mjtrack.record.frames import MARKER_PX, SCALE_BAR_AT, CameraRig, FrameRenderer, Layout, View, frame_states
from mjtrack.record.video import VideoOptions
from mjtrack.style import TARGET_RGBA

pytestmark = pytest.mark.video


@pytest.fixture(scope="module")
def example1():
    """Paper Example 1, 60 s on the MuJoCo plant: (header, ticks)."""
    run = mjtrack.run(mjtrack.load_scenario(EXAMPLES[0]), covariances=True)
    return run.header, list(run.ticks)


@pytest.fixture(scope="module")
def swarm16():
    """16 UAVs chasing a target that starts outside the team, 40 s (kinematic)."""
    run = mjtrack.run(ROOT / "scenarios" / "swarm16_manoeuvring.toml", plant="kinematic", duration_s=40.0)
    return run.header, list(run.ticks)


def _boxes(fr: FrameRenderer) -> list[tuple[int, int, int, int]]:
    """(u0, v0, u1, v1) of the status box and the legend as drawn by ``fr``."""
    H = fr.o.height
    out = []
    if fr._status is not None:
        h, w = fr._status.shape[:2]
        out.append((6, 6, 6 + w, 6 + h))
    if fr._legend is not None:
        h, w = fr._legend.shape[:2]
        out.append((6, H - h - 6, 6 + w, H - 6))
    return out


def _in(box, uv, pad=0.0):
    u0, v0, u1, v1 = box
    return u0 - pad <= uv[0] <= u1 + pad and v0 - pad <= uv[1] <= v1 + pad


CASES = [
    ("topdown", 640, 480),
    ("overview", 1280, 720),
    ("overview", 640, 480),
    ("group", 640, 480),
    ("target", 640, 480),
]


@pytest.mark.parametrize("camera,width,height", CASES)
def test_every_uav_and_the_target_stay_in_frame_and_clear_of_the_boxes(example1, camera, width, height):
    header, ticks = example1
    fr = FrameRenderer(header, VideoOptions(width=width, height=height, fps=10, camera=camera))
    fr._text(np.zeros((height, width, 3), np.uint8), next(frame_states(ticks, 10)))  # size the boxes
    boxes = _boxes(fr)
    assert len(boxes) == 2
    worst = math.inf
    for f in frame_states(ticks, 10):  # 600 frames: the camera of each, without rendering
        fr.advance(f)
        pts = fr.rig.points(f)
        uv = fr.view.project(pts)
        assert np.isfinite(uv).all()
        for p in uv:
            assert 0 <= p[0] <= width and 0 <= p[1] <= height, (f.t, p)
            for b in boxes:  # a marker is MARKER_PX long: its whole length stays clear
                assert not _in(b, p, pad=MARKER_PX / 2), (f.t, p, b)
            # and clear of the scale bar and its label (bottom right)
            assert p[0] < 0.5 * width or p[1] < SCALE_BAR_AT * height - 40 - MARKER_PX / 2, (f.t, p)
        worst = min(worst, float(np.min([[p[0] - b[2] for b in boxes] for p in uv])))
    assert worst > 0


def test_the_group_camera_keeps_a_spread_team_in_frame(swarm16):
    header, ticks = swarm16
    fr = FrameRenderer(header, VideoOptions(width=640, height=480, fps=5, camera="group"))
    for f in frame_states(ticks, 5):
        fr.advance(f)
        uv = fr.view.project(fr.rig.points(f))
        u0, v0, u1, v1 = fr.layout.rect
        assert (uv[:, 0] >= 0).all() and (uv[:, 0] <= 640).all() and (uv[:, 1] >= 0).all() and (uv[:, 1] <= 480).all()
        assert (uv[:, 0] >= u0 - 1).all() and (uv[:, 1] <= v1 + 1).all(), (f.t, uv)


def test_view_projection_is_the_one_mujoco_renders_with(example1):
    header, ticks = example1
    fr = FrameRenderer(header, VideoOptions(width=320, height=240, fps=10, camera="overview"))
    f = list(frame_states(ticks[:40], 10))[-1]
    fr.frame(f)
    pts = np.array([[*f.q[0], 100.0], [*f.target[:2], 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(fr.view.project(pts), fr.project(pts), atol=0.05)
    g = fr.view.ground_point(*fr.view.project(pts[1:2])[0])
    np.testing.assert_allclose(g, pts[1], atol=1e-6)


def _white(img):
    return img.min(axis=2) > 215


def _black(img):
    return img.max(axis=2) < 45


def _label_at(img, u, v):
    """A MuJoCo label (white text with a black outline) starting near pixel (u, v)."""
    H, W = img.shape[:2]
    box = img[max(int(v) - 28, 0) : min(int(v) + 12, H), max(int(u) - 6, 0) : min(int(u) + 40, W)]
    return _white(box).sum() >= 6 and _black(box).sum() >= 6


@pytest.mark.parametrize("camera,width,height", CASES[:2])
@pytest.mark.parametrize("t", [2.0, 30.0, 59.0])
def test_frames_show_each_uav_numbered_on_a_metric_scale(example1, camera, width, height, t, tmp_path):
    header, ticks = example1
    fr = FrameRenderer(header, VideoOptions(width=width, height=height, fps=10, camera=camera))
    states = list(frame_states(ticks, 10))
    for f in states:
        if abs(f.t - t) < 1e-6:
            img = fr.frame(f)
            break
        fr.advance(f)
    from PIL import Image

    Image.fromarray(img).save(tmp_path / f"{camera}_{width}x{height}_t{t:g}.png")
    view: View = fr.view
    z = header.altitude_m
    uv = view.project(np.column_stack([f.q, np.full(header.n, z)]))
    colours = (fr.colours[:, :3] * 255).astype(float)
    _, up, right = view.axes()
    ppm = view.px_per_m()
    for i, ((u, v), c) in enumerate(zip(uv, colours)):
        # The airframe's marker in the UAV's colour, where the state says (not covered).
        r = 3
        patch = img[int(v) - r : int(v) + r + 1, int(u) - r : int(u) + r + 1].reshape(-1, 3).astype(float)
        cos = patch @ c / (np.linalg.norm(patch, axis=1) * np.linalg.norm(c) + 1e-9)
        assert cos.max() > 0.99, (i, u, v)
        # Its number beside it.
        lu, lv = view.project([np.array([*f.q[i], z]) + (right * 1.2 + up * 0.6) * (MARKER_PX / ppm)])[0]
        assert _label_at(img, lu, lv), (i, lu, lv)
    # The target ringed in red.
    tu, tv = view.project([[*f.target[:2], 1.5]])[0]
    ring = img[int(tv) - 30 : int(tv) + 31, int(tu) - 30 : int(tu) + 31].reshape(-1, 3).astype(int)
    red = (ring[:, 0] > 150) & (ring[:, 1] < 90) & (ring[:, 2] < 90)
    assert red.sum() > 15
    # A scale bar at the bottom right: a white bar 8-25 % of the width, with its label.
    strip = img[int(0.8 * height) :, int(0.55 * width) :]
    runs = [_longest_run(row) for row in _white(strip)]
    assert 0.08 * width <= max(runs) <= 0.25 * width
    assert _black(strip).sum() > 50  # the bar's outline and the label's
    # The text boxes: light text on a dark box.
    for b in _boxes(fr):
        box = img[b[1] : b[3], b[0] : b[2]]
        assert _white(box).sum() > 50 and np.median(box) < 80


def test_the_scale_bar_measures_the_distances_between_uavs(example1):
    """Top-down, the team flies 100 m above the ground, 17-21 % nearer the
    camera: the bar is in the team's plane, so its pixels per metre are the
    UAVs' (two UAVs' pixel distance over their distance in metres)."""
    from mjtrack.record.frames import _nice

    header, ticks = example1
    width, height = 640, 480
    fr = FrameRenderer(header, VideoOptions(width=width, height=height, fps=10, camera="topdown"))
    for f in frame_states(ticks[:80], 10):
        fr.advance(f)
    img = fr.frame(f)
    z = header.altitude_m
    uv = fr.view.project(np.column_stack([f.q, np.full(header.n, z)]))
    i, j = 0, 1 + int(np.argmax(np.linalg.norm(f.q[1:] - f.q[0], axis=1)))
    ppm = np.linalg.norm(uv[i] - uv[j]) / np.linalg.norm(f.q[i] - f.q[j])  # the team plane's scale
    length = _nice(0.2 * width / ppm)
    strip = img[int(0.8 * height) :, int(0.55 * width) :]
    bar = max(_longest_run(row) for row in _white(strip))
    assert bar == pytest.approx(length * ppm, rel=0.04), (bar, length, ppm)


def test_the_target_camera_frames_every_estimate_from_high_above(example1):
    """camera "target": every UAV's 2-sigma ellipse whole in frame (its bounding
    box, the points the rig keeps in view, checked above), the camera at least
    TARGET_HEIGHTS altitudes up through its narrow lens, so the team's plane is
    within 25 % of the ground's scale; the scale bar measures on the ground."""
    from mjtrack.record.frames import _nice

    header, ticks = example1
    width, height = 640, 480
    fr = FrameRenderer(header, VideoOptions(width=width, height=height, fps=10, camera="target"))
    assert fr.fovy == CameraRig.FOVY["target"] and fr.model.vis.global_.fovy == CameraRig.FOVY["target"]
    for f in frame_states(ticks[:300], 10):
        fr.advance(f)
        assert fr.view.distance >= CameraRig.TARGET_HEIGHTS * header.altitude_m
    img = fr.frame(f)
    tk = f.tick
    for i in range(header.n):  # an ellipse's extreme points, each inside the image
        w, v = np.linalg.eigh(tk.M[i, :2, :2])
        ends = tk.x_hat[i, :2] + 2.0 * np.sqrt(w)[:, None] * v.T * np.array([[1.0], [-1.0]])[:, :, None]
        uv = fr.view.project(np.column_stack([ends.reshape(-1, 2), np.zeros(4)]))
        assert ((uv >= 0) & (uv <= [width, height])).all(), (i, uv)
    ground = fr.view.project([[*f.target[:2], 0.0], [f.target[0] + 10.0, f.target[1], 0.0]])
    ppm = np.linalg.norm(ground[1] - ground[0]) / 10.0  # the ground's scale at the target
    plane = fr.view.project([[*f.target[:2], header.altitude_m], [f.target[0] + 10.0, f.target[1], header.altitude_m]])
    assert 1.0 < np.linalg.norm(plane[1] - plane[0]) / 10.0 / ppm <= 1.25
    length = _nice(0.2 * width / ppm)
    strip = img[int(0.8 * height) :, int(0.55 * width) :]
    bar = max(_longest_run(row, gap=3) for row in _white(strip))  # (a trail below may cross the bar)
    assert bar == pytest.approx(length * ppm, rel=0.04), (bar, length, ppm)


def test_the_target_camera_leaves_out_failed_and_far_estimates(example1):
    """A failed UAV's stale estimate (its covariance growing) and a diverged one
    km away are left out of the target camera's fit, which stays on the target
    (they took it out to 50 km, a frame of sky); the others' boxes stay in."""
    header, ticks = example1
    f = next(frame_states(ticks[100:102], 10))

    class Tick:  # (what the rig reads of a tick)
        x_hat = f.tick.x_hat.copy()
        M = f.tick.M.copy()
        alive = np.array([True, False, True, True])

        def has(self, name: str) -> bool:
            return name == "alive"

    tk = Tick()
    tk.x_hat[2, :2] += 5000.0  # diverged
    tk.M[1, :2, :2] *= 1e6  # failed: its covariance grows, stale
    g = type(f)(f.t, f.q, f.heading, f.target, tk, f.lambda2)  # type: ignore[arg-type]
    rig = CameraRig("target", 10, CameraRig.FOVY["target"], 640, 480, header.altitude_m, (200, 40, 630, 440))
    pts = rig.points(g)
    assert len(pts) == 1 + 2 * 2  # the target, and the two corners of UAVs 0 and 3's boxes
    np.testing.assert_allclose(pts[0, :2], f.target[:2])
    for i in (0, 3):
        half = 2.0 * np.sqrt(np.diag(tk.M[i, :2, :2]))
        assert any(np.allclose(p[:2], tk.x_hat[i, :2] - half) for p in pts)
    s = rig.fit(pts, 90.0)
    assert CameraRig.TARGET_HEIGHTS * header.altitude_m <= s[2] < 2000.0


def test_a_large_teams_markers_and_lines_are_smaller_so_they_stay_apart():
    """16 px markers and 3 px links drew 1024 UAVs as one slab: a team's markers get
    at most 0.6 of their spacing over 0.8 of the frame's shorter side (4 px at least),
    its lines as much thinner (1 px at least); small teams are as they were."""
    from mjtrack.record.frames import MIN_MARKER_PX, team_marker_px

    assert team_marker_px(4, 640, 480) == team_marker_px(207, 640, 480) == MARKER_PX
    assert team_marker_px(1024, 640, 480) == pytest.approx(0.6 * 0.8 * 480 / 32)  # 7.2 px, 9 px apart
    assert team_marker_px(4096, 640, 480) == team_marker_px(10**5, 1920, 1080) == MIN_MARKER_PX
    sizes = [team_marker_px(n, 1280, 720) for n in (16, 256, 1024, 4096)]
    assert sizes == sorted(sizes, reverse=True)
    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides({"uavs.grid": {"count": 1024, "spacing_m": 150.0}})
    run = mjtrack.run(s, plant="kinematic", duration_s=0.2, covariances=True)
    fr = FrameRenderer(run.header, VideoOptions(width=640, height=480, fps=10, camera="overview"))
    f = next(frame_states(list(run.ticks), 10))
    fr.frame(f)
    scn = fr.renderer.scene
    z = run.header.altitude_m
    team = [scn.geoms[g] for g in range(scn.ngeom) if scn.geoms[g].type == 103 and abs(scn.geoms[g].pos[2] - z) < 1]
    widths = [round(float(g.size[0]), 2) for g in team]  # (103: mjGEOM_LINE, its width in size[0], px)
    initial = int(run.ticks.link_initial[: run.ticks.link_offsets[1]].sum())
    assert fr._marker_px == pytest.approx(7.2) and widths.count(1.35) == initial > 1000  # 3 px * 7.2 / 16
    assert sum(w > 1.35 for w in widths) <= 3, sorted(set(widths))  # (the scale bar and its two ticks)


def test_trails_are_thinned_not_the_target_where_the_scene_is_full(example1):
    """With room for fewer geoms than every trail segment (4096 UAVs' trails and links
    filled the renderer's 200 000), the trails keep every other knot or fewer and are
    drawn last: the target's ring and the scale bar are drawn whole, the trails still
    reach each UAV."""
    import mujoco

    from mjtrack.record.frames import _RING_SEGMENTS

    header, ticks = example1
    fr = FrameRenderer(header, VideoOptions(width=640, height=480, fps=10, camera="topdown"))
    for f in frame_states(ticks[:300], 10):
        fr.advance(f)

    def lines(scn, rgba):
        return [
            scn.geoms[g] for g in range(scn.ngeom) if scn.geoms[g].type == 103 and np.allclose(scn.geoms[g].rgba, rgba)
        ]

    full = mujoco.MjvScene(fr.model, maxgeom=20_000)
    fr.overlays.draw(full, f, fr.view)
    trail = (*fr.overlays.colours[0, :3], 0.8)
    had = lines(full, trail)
    assert len(had) >= 30
    small = mujoco.MjvScene(fr.model, maxgeom=full.ngeom - 2 * len(had))  # (room for about half the trails)
    fr.overlays.draw(small, f, fr.view)
    assert small.ngeom <= small.maxgeom

    red = np.array(TARGET_RGBA, np.float32)
    assert len(lines(small, red)) == len(lines(full, red)) >= _RING_SEGMENTS  # the ring and path, whole
    got = lines(small, trail)
    assert 0 < len(got) <= len(had) // 2 + 1
    # a segment still reaches the UAV (one within its own length of it)
    assert any(np.linalg.norm(np.asarray(g.pos)[:2] - f.q[0]) <= float(g.size[2]) + 1.0 for g in got)


def _longest_run(row: np.ndarray, gap: int = 0) -> int:
    """The longest run of True in ``row``, bridging gaps of up to ``gap`` False."""
    best = cur = off = 0
    for x in row:
        if x:
            cur, off = cur + 1 + off, 0
        elif cur and off < gap:
            off += 1
        else:
            cur = off = 0
        best = max(best, cur)
    return best


@pytest.mark.parametrize("camera", ["overview", "group", "topdown", "target"])
@pytest.mark.parametrize("size", [(160, 120), (320, 240), (640, 480), (1280, 720)])
def test_the_target_is_visible_at_every_camera_and_size(example1, camera, size):
    header, ticks = example1
    w, h = size
    fr = FrameRenderer(header, VideoOptions(width=w, height=h, fps=5, camera=camera))
    for f in frame_states(ticks[:201], 5):  # to t = 20 s
        fr.advance(f)
    img = fr.frame(f)
    tu, tv = fr.view.project([[*f.target[:2], 1.5]])[0]
    assert 0 <= tu < w and 0 <= tv < h
    r = max(12, int(1.6 * MARKER_PX))
    ring = img[max(int(tv) - r, 0) : int(tv) + r + 1, max(int(tu) - r, 0) : int(tu) + r + 1].reshape(-1, 3)
    ring = ring.astype(int)
    red = (ring[:, 0] > 140) & (ring[:, 1] < 100) & (ring[:, 2] < 100)
    assert red.sum() >= 8, (camera, size, red.sum())
    tr = np.array(TARGET_RGBA[:3]) * 255
    assert np.min(np.abs(ring - tr).max(axis=1)) < 60


def test_small_frames_keep_the_team_clear_of_one_status_line():
    lay = Layout.of(160, 120)
    assert lay.column == 0 and lay.rect[1] > lay.font  # below the status line
    big = Layout.of(640, 480, column=200)
    assert big.rect[0] > 200 and big.rect[2] < 640 and big.rect[3] < 480


def test_camera_fit_is_tight_and_centred():
    rig = CameraRig("topdown", 30, 45.0, 640, 480, 100.0, (200, 20, 620, 400))
    pts = np.array([[0.0, 0.0, 100.0], [400.0, 0.0, 100.0], [400.0, 300.0, 100.0], [200.0, 150.0, 0.0]])
    s = rig.fit(pts, 90.0)
    uv = rig._view(s).project(pts)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    assert 200 - 1 <= lo[0] and hi[0] <= 620 + 1 and 20 - 1 <= lo[1] and hi[1] <= 400 + 1
    assert max((hi[0] - lo[0]) / 420, (hi[1] - lo[1]) / 380) > 0.97  # fills the rectangle's long side


def _decor_colours(fr: FrameRenderer, f) -> list[tuple[float, ...]]:
    """The colours of the overlay geoms the renderer's scene holds for frame ``f``."""
    import mujoco

    fr.frame(f, text=False)
    scn = fr.renderer.scene
    return [
        tuple(np.round(scn.geoms[k].rgba, 3))
        for k in range(scn.ngeom)
        if scn.geoms[k].category == mujoco.mjtCatBit.mjCAT_DECOR
    ]


def test_lost_links_are_dashed_and_failed_uavs_crossed_out():
    """A lossy run's frames: every link that lost a packet this tick drawn as
    orange dashes (at least two), a failed UAV as a grey cross; the legend says so.
    A perfect network draws neither."""
    from mjtrack.style import FAILED_UAV_RGBA, LOST_LINK_RGBA

    lossy = ROOT / "scenarios" / "lossy_swarm16.toml"  # UAV 9 fails at 30 s
    run = mjtrack.run(lossy, plant="kinematic", duration_s=31.0, covariances=True)
    ticks = list(run.ticks)
    fr = FrameRenderer(run.header, VideoOptions(width=640, height=480, fps=10, camera="topdown"))
    last = list(frame_states(ticks, 10))[-1]
    colours = _decor_colours(fr, last)
    lost = int((last.tick.link_delivered < 2).sum())
    assert lost > 0 and not last.tick.alive[9] and last.tick.alive.sum() == 15
    orange = tuple(np.round(np.float32(LOST_LINK_RGBA), 3))
    grey = tuple(np.round(np.float32(FAILED_UAV_RGBA), 3))
    assert colours.count(orange) >= 2 * lost
    assert colours.count(grey) == 2  # one cross: two strokes
    from mjtrack.record.frames import status_lines

    assert status_lines(last.t, last.tick, 16)[-1].endswith("UAVs 16 (15 alive)")  # (the status box counts them)
    legend_rows = fr._legend.shape[0]  # (the legend has two more rows: lost link, failed UAV)
    perfect = mjtrack.run(EXAMPLES[0], plant="kinematic", duration_s=2.0, covariances=True)
    fr = FrameRenderer(perfect.header, VideoOptions(width=640, height=480, fps=10, camera="topdown"))
    colours = _decor_colours(fr, list(frame_states(list(perfect.ticks), 10))[-1])
    assert orange not in colours and grey not in colours
    assert legend_rows > fr._legend.shape[0]


def test_a_uav_whose_safety_layer_gave_up_is_ringed_in_yellow():
    """Two UAVs 60 m apart flying head on with the barrier layer: no command keeps r, so both are marked
    safety_unresolved and each gets a ring of _HALO_SEGMENTS strokes; the legend has a row for it; without
    a layer nothing is ringed and the legend has no such row."""
    from mjtrack.record.frames import _HALO_SEGMENTS
    from mjtrack.style import SAFETY_UNRESOLVED_RGBA

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {
            "uavs.positions_m": [[0.0, 0.0], [60.0, 0.0]],
            "uavs.initial_heading_rad": [0.0, 3.14159],
            "control.safety": "cbf",
        }
    )
    run = mjtrack.run(s, plant="kinematic", duration_s=0.5, covariances=True)
    assert run.safety_unresolved[0].all()
    fr = FrameRenderer(run.header, VideoOptions(width=640, height=480, fps=10, camera="topdown"))
    first = next(iter(frame_states(list(run.ticks), 10)))
    yellow = tuple(np.round(np.float32(SAFETY_UNRESOLVED_RGBA), 3))
    assert _decor_colours(fr, first).count(yellow) == 2 * _HALO_SEGMENTS
    rows = fr._legend.shape[0]
    bare = mjtrack.run(
        s.with_overrides({"control.safety": "none"}), plant="kinematic", duration_s=0.5, covariances=True
    )
    fr = FrameRenderer(bare.header, VideoOptions(width=640, height=480, fps=10, camera="topdown"))
    assert yellow not in _decor_colours(fr, next(iter(frame_states(list(bare.ticks), 10))))
    assert fr._legend.shape[0] < rows


def _labels(fr: FrameRenderer, f) -> list[str]:
    """The text labels of the scene the renderer holds for frame ``f``."""
    fr.frame(f, text=False)
    scn = fr.renderer.scene
    return [scn.geoms[k].label for k in range(scn.ngeom) if scn.geoms[k].label]


def test_large_teams_get_no_numbers_over_them():
    """Up to 64 UAVs each is numbered; beyond, the numbers (a solid block of text
    over a 1024-UAV team, hiding its links and the target) are left out, the
    target keeps its name and the legend stops promising numbers."""
    from mjtrack.experiments.bench import team_scenario
    from mjtrack.record.frames import NUMBERS_MAX_N

    for n in (NUMBERS_MAX_N, NUMBERS_MAX_N + 1):
        run = mjtrack.run(team_scenario(n, 0.3), plant="kinematic", covariances=True)
        fr = FrameRenderer(run.header, VideoOptions(width=640, height=480, fps=10, camera="topdown"))
        labels = _labels(fr, list(frame_states(list(run.ticks), 10))[-1])
        numbers = [x for x in labels if x.isdigit()]
        assert "target" in labels
        assert numbers == ([str(i) for i in range(n)] if n <= NUMBERS_MAX_N else []), n


def test_lambda2_between_samples_is_the_latest_sample_with_its_time():
    """Beyond 64 UAVs lambda_2 is sampled every 20 ticks: the status shows the
    latest sample and when it was taken, not "n/a" in most frames."""
    import math

    from mjtrack.record.frames import frame_states, status_lines
    from mjtrack.viewer import live_ticks

    s = mjtrack.load_scenario(EXAMPLES[0]).with_overrides(
        {"uavs.positions_m": None, "uavs.grid": {"count": 65, "spacing_m": 150.0, "centre_m": [600.0, 600.0]},
         "run.duration_s": 3.0}
    )  # fmt: skip
    sim = mjtrack.Simulation(s, "kinematic")
    states = list(frame_states(live_ticks(sim), 10))
    sampled = {round(f.t, 6): f.tick.lambda2 for f in states if not math.isnan(f.tick.lambda2)}
    assert sorted(sampled) == [0.0, 2.0]  # (every 20 ticks of 0.1 s)
    f = next(f for f in states if abs(f.t - 1.5) < 1e-9)
    assert math.isnan(f.tick.lambda2) and f.lambda2 == (sampled[0.0], 0.0)
    assert status_lines(f.t, f.tick, 65, f.lambda2)[2] == f"lambda_2 {sampled[0.0]:.3f} (at 0.0 s)"
    g = next(f for f in states if abs(f.t - 2.5) < 1e-9)
    assert g.lambda2 == (sampled[2.0], 2.0)
