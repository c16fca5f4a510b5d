"""The MuJoCo plant: models, scene composition, actuated response, fidelity."""

import json

import mujoco
import numpy as np
import pytest
from conftest import EXAMPLES, SCENARIOS

from mjtrack.cli import main
from mjtrack.experiments.fidelity import FIDELITY_GOAL, fidelity_report
from mjtrack.resources import models_dir
from mjtrack.sim.plants.mujoco_plant import MujocoPlant
from mjtrack.sim.plants.scene import build_scene
from mjtrack.sim.scenario import load_scenario


def _warnings(data):
    return {mujoco.mjtWarning(k).name: int(w.number) for k, w in enumerate(data.warning) if w.number}


@pytest.mark.parametrize("name", ["uav", "target", "arena", "scene"])
def test_model_files_compile_and_step_without_warnings(name):
    m = mujoco.MjModel.from_xml_path(str(models_dir() / f"{name}.xml"))
    d = mujoco.MjData(m)
    d.ctrl[:] = 0.5 * (m.actuator_ctrlrange[:, 0] + m.actuator_ctrlrange[:, 1]) + 0.1
    mujoco.mj_step(m, d, 500)
    assert not _warnings(d)
    assert np.isfinite(d.qpos).all()


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_composed_scene_of_every_scenario_steps_without_warnings(path):
    s = load_scenario(path)
    plant = MujocoPlant(s)
    plant.reset()
    n = s.n_uav
    rng = np.random.default_rng(0)
    for _ in range(50):
        plant.step(rng.uniform(-5, 5, n), rng.uniform(-0.3, 0.3, n), rng.normal(0, 5, 2))
    assert plant.diagnostics() == {}


def test_every_element_the_code_uses_is_named_and_counts_are_pinned(example1):
    for n, expect in (
        (1, dict(nbody=3, njnt=6, nu=6, na=4, ncam=3)),
        (4, dict(nbody=6, njnt=15, nu=15, na=10, ncam=3)),
    ):
        s = example1.with_overrides({"uavs.positions_m": example1.uavs.positions_m[:n]})
        m = build_scene(s).model
        assert {k: getattr(m, k) for k in expect} == expect
        assert m.ngeom == 1 + 6 * n + 7  # ground, 6 per UAV, 7 for the target
        for objtype, count in (
            (mujoco.mjtObj.mjOBJ_BODY, m.nbody),
            (mujoco.mjtObj.mjOBJ_JOINT, m.njnt),
            (mujoco.mjtObj.mjOBJ_ACTUATOR, m.nu),
            (mujoco.mjtObj.mjOBJ_CAMERA, m.ncam),
        ):
            names = [
                mujoco.mj_id2name(m, objtype, i) for i in range(1 if objtype == mujoco.mjtObj.mjOBJ_BODY else 0, count)
            ]
            assert all(names) and len(set(names)) == len(names)
        assert m.nkey == 1 and m.key(0).name == "init"
    assert "uav3/vel_x" in build_scene(example1).to_xml()


def test_saved_mjcf_round_trips(example1, tmp_path):
    xml = build_scene(example1).to_xml()
    m = mujoco.MjModel.from_xml_string(xml)
    assert m.nu == 15 and m.nkey == 1


def test_state_is_read_from_mujoco_kinematics(example1):
    plant = MujocoPlant(example1)
    plant.reset()
    for _ in range(30):
        st = plant.step(np.full(4, 2.0), np.full(4, 0.2), np.array([1.0, -1.0]))
    mujoco.mj_forward(plant.model, plant.data)  # refresh xpos for the current qpos
    ix = plant.scene.index
    np.testing.assert_allclose(st.q, plant.data.xpos[ix.uav_body, :2], atol=1e-9)
    np.testing.assert_allclose(st.target[:2], plant.data.xpos[ix.target_body, :2], atol=1e-9)


def _fine(example1, **extra):
    """Scenario whose sensor tick is one physics step, to see the response step by step."""
    return example1.with_overrides(
        {"timing.sensor_period_s": 0.005, "timing.physics_timestep_s": 0.005, "run.duration_s": 10.0, **extra}
    )


def test_turn_rate_step_response(example1):
    """A step in w: first-order rise with tau = yaw_servo_tau_s, no overshoot, no slip, level flight."""
    s = _fine(example1)
    tau = s.mujoco.yaw_servo_tau_s
    plant = MujocoPlant(s)
    plant.reset()
    n, dt = 4, 0.005
    rates, slip, alt = [], [], []
    ix = plant.scene.index
    for k in range(400):
        plant.step(np.zeros(n), np.full(n, 0.3), np.zeros(2))
        d = plant.data
        rates.append(d.qvel[ix.uav_dof[0, 2]])
        v = d.qvel[ix.uav_dof[0, :2]]
        th = d.qpos[ix.uav_qpos[0, 2]]
        slip.append(np.arctan2(-v[0] * np.sin(th) + v[1] * np.cos(th), v[0] * np.cos(th) + v[1] * np.sin(th)))
        mujoco.mj_kinematics(plant.model, d)
        alt.append(d.xpos[ix.uav_body, 2].copy())
    rates = np.asarray(rates)
    t = dt * np.arange(1, 401)
    assert rates.max() <= 0.3 * (1 + 1e-6)  # never above the limit
    k63 = np.argmax(rates >= 0.3 * (1 - np.exp(-1)))
    assert 0.5 * tau <= t[k63] <= 2 * tau  # rise time ~ tau
    assert rates[t >= 5 * tau].min() > 0.29
    assert np.abs(slip).max() < 0.01  # side-slip bound stated in README: 0.01 rad
    np.testing.assert_array_equal(np.asarray(alt), s.mujoco.altitude_m)


def test_speed_step_response(example1):
    """A step in a: the speed ramps at a_max (after a lag ~ tau), stops at v_max without overshoot."""
    s = _fine(example1)
    tau = s.mujoco.speed_servo_tau_s
    plant = MujocoPlant(s)
    st = plant.reset()
    speeds = [st.speed[0]]
    for _ in range(800):
        st = plant.step(np.full(4, 5.0), np.zeros(4), np.zeros(2))
        speeds.append(st.speed[0])
    v = np.asarray(speeds)
    t = 0.005 * np.arange(v.size)
    acc = np.diff(v) / 0.005
    assert acc.max() <= 5.0 * 1.02
    assert v.max() <= 30.0 * 1.001
    # After the lag, speed follows 21 + 5 t - 5 tau until it saturates at 30 m/s.
    ramp = (t > 5 * tau) & (t < 1.5)
    np.testing.assert_allclose(v[ramp], 21 + 5 * (t[ramp] - tau), atol=0.05)
    assert abs(v[-1] - 30.0) < 0.01


def test_limits_hold_in_realised_closed_loop_motion(example1):
    s = example1.with_overrides(
        {"timing.sensor_period_s": 0.005, "timing.physics_timestep_s": 0.005, "run.duration_s": 30.0}
    )
    import mjtrack

    res = mjtrack.run(s, plant="mujoco")
    a = np.diff(res.speed, axis=0) / 0.005
    w = np.diff(np.unwrap(res.heading, axis=0), axis=0) / 0.005
    assert np.abs(a).max() <= 5.0 * 1.02
    assert np.abs(w).max() <= 0.3 * 1.02
    assert res.speed.min() >= 20 * 0.999 and res.speed.max() <= 30 * 1.001


def test_fidelity_meets_goal_on_example1(tmp_path):
    rc = main(["fidelity", str(EXAMPLES[0]), "--out", str(tmp_path / "f1")])
    assert rc == 0
    f = json.loads((tmp_path / "f1" / "fidelity.json").read_text())
    assert f["speed_rms_error_mps"] < FIDELITY_GOAL["speed_rms_error_mps"]
    assert f["heading_rms_error_rad"] < FIDELITY_GOAL["heading_rms_error_rad"]
    assert f["max_accel_mps2"] <= f["accel_limit_mps2"] * 1.02
    assert f["max_turn_rate_rps"] <= f["turn_rate_limit_rps"] * 1.02
    assert f["meets_goal"] is True
    assert f["position_divergence_60s_m"] >= 0 and f["closed_loop_mujoco_initial_links_kept"]
    png = (tmp_path / "f1" / "fidelity.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_fidelity_degrades_when_servo_is_soft(example1):
    """The numbers are measured, not fixed: a slow autopilot is visibly worse."""
    s = example1.with_overrides({"run.duration_s": 20.0})
    stiff, _ = fidelity_report(s)
    soft, _ = fidelity_report(s.with_overrides({"mujoco.speed_servo_tau_s": 0.5, "mujoco.yaw_servo_tau_s": 0.5}))
    assert soft["heading_rms_error_rad"] > 5 * stiff["heading_rms_error_rad"]
    assert soft["speed_rms_error_mps"] > 2 * stiff["speed_rms_error_mps"]


def test_plant_views_are_mujoco_memory_and_layout_is_checked():
    """The plant's (N, k) views alias MjData (writes reach MuJoCo); a non-block layout is refused."""
    from mjtrack.sim.plants.mujoco_plant import _block_view

    arr = np.arange(12.0)
    v = _block_view(arr, np.array([[0, 1], [3, 4], [6, 7], [9, 10]]), "qpos")
    assert v.shape == (4, 2) and np.shares_memory(v, arr)
    v[2, 1] = -1.0
    assert arr[7] == -1.0
    with pytest.raises(RuntimeError, match="not one block per UAV"):
        _block_view(arr, np.array([[0, 1], [4, 3]]), "qpos")


def test_keyframe_layout_is_checked_against_the_compiled_model(example1, monkeypatch):
    """The scene compiles once with a keyframe laid out in advance; if the layout
    were wrong, it is rebuilt from the compiled model's own addresses."""
    from dataclasses import replace

    from mjtrack.sim.plants import scene

    good = build_scene(example1).model
    predicted = scene._predicted_index
    monkeypatch.setattr(
        scene, "_predicted_index", lambda n: replace(predicted(n), uav_qpos=predicted(n).uav_qpos[::-1])
    )
    again = build_scene(example1).model
    for f in ("key_qpos", "key_qvel", "key_act"):
        np.testing.assert_array_equal(getattr(again, f), getattr(good, f))
    assert good.key_qpos[0][2] == pytest.approx(example1.uav_headings()[0])
