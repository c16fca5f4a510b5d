"""The one-pass scene composer against the attach-built scene it replaced."""

import math

import mujoco
import numpy as np
import pytest

from mjtrack.experiments.bench import team_scenario
from mjtrack.resources import models_dir
from mjtrack.sim.plants import scene as S
from mjtrack.style import uav_colours

_INTEGRATORS = {
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
}


def _configure_uav(spec, scenario):
    """The vehicle's settings through the MjSpec API (as mjtrack 0.2 set them)."""
    mj, ctl = scenario.mujoco, scenario.control
    m, c = mj.uav_mass_kg, mj.drag_coefficient_nspm
    a_lo, a_hi = ctl.accel_limits_mps2
    w_lo, w_hi = ctl.turn_rate_limits_rps
    v_max = ctl.speed_limits_mps[1]
    u_max = math.hypot(max(abs(a_lo), abs(a_hi)), v_max * max(abs(w_lo), abs(w_hi)))
    body = spec.body("airframe")
    body.pos = [0.0, 0.0, mj.altitude_m]
    body.mass = m
    body.inertia = np.asarray(body.inertia) * (m / 18.0)
    for j in ("x", "y"):
        spec.joint(j).damping = [c, 0.0, 0.0]
    kv = m / mj.speed_servo_tau_s
    for name in ("vel_x", "vel_y"):
        a = spec.actuator(name)
        a.gainprm[0] = kv + c
        a.biasprm[:3] = [0.0, 0.0, -kv]
        a.ctrlrange = [-mj.thrust_margin * u_max, mj.thrust_margin * u_max]
        a.forcerange = [-(mj.thrust_margin * m * u_max + c * v_max), mj.thrust_margin * m * u_max + c * v_max]
    izz = float(np.asarray(body.inertia)[2])
    yaw = spec.actuator("yaw_rate")
    kv_yaw = izz / mj.yaw_servo_tau_s
    yaw.gainprm[0] = kv_yaw
    yaw.biasprm[:3] = [0.0, 0.0, -kv_yaw]
    yaw.ctrlrange = [w_lo, w_hi]
    tq = mj.thrust_margin * kv_yaw * (w_hi - w_lo)
    yaw.forcelimited = True
    yaw.forcerange = [-tq, tq]


def _configure_target(spec, scenario):
    mj = scenario.mujoco
    body = spec.body("chassis")
    m = mj.target_mass_kg
    body.mass = m
    body.inertia = np.asarray(body.inertia) * (m / 1500.0)
    kv = m / mj.target_servo_tau_s
    for name in ("acc_x", "acc_y"):
        a = spec.actuator(name)
        a.gainprm[0] = kv
        a.biasprm[:3] = [0.0, 0.0, -kv]
    yaw = spec.actuator("yaw_rate")
    kv_yaw = float(np.asarray(body.inertia)[2]) / mj.target_servo_tau_s
    yaw.gainprm[0] = kv_yaw
    yaw.biasprm[:3] = [0.0, 0.0, -kv_yaw]


def attach_scene(scenario) -> mujoco.MjModel:
    """The reference: the scene composed as mjtrack 0.2 did, one MjSpec.attach
    per UAV (a copy of each vehicle's spec under its prefix), then the same
    keyframe. Quadratic in N: for small teams only."""
    d = models_dir()
    arena = mujoco.MjSpec.from_file(str(d / "arena.xml"))
    arena.option.timestep = scenario.timing.physics_timestep_s
    arena.option.integrator = _INTEGRATORS[scenario.mujoco.integrator]
    arena.copy_during_attach = True
    q0 = scenario.uav_positions()
    n = q0.shape[0]
    pts = np.vstack([q0, [scenario.target.initial_position_m]])
    centre = pts.mean(axis=0)
    arena.stat.center = [centre[0], centre[1], 0.0]
    arena.stat.extent = float(np.ptp(pts, axis=0).max()) + 500.0
    uav = mujoco.MjSpec.from_file(str(d / "uav.xml"))
    _configure_uav(uav, scenario)
    colours = uav_colours(n)
    for i in range(n):
        prefix = S.UAV_PREFIX.format(i=i)
        arena.attach(uav, frame=arena.worldbody.add_frame(pos=[q0[i, 0], q0[i, 1], 0.0]), prefix=prefix)
        for g in S.UAV_MARKERS:
            arena.geom(prefix + g).rgba = colours[i]
    target = mujoco.MjSpec.from_file(str(d / "target.xml"))
    _configure_target(target, scenario)
    tx, ty = scenario.target.initial_position_m
    arena.attach(target, frame=arena.worldbody.add_frame(pos=[tx, ty, 0.0]), prefix=S.TARGET_PREFIX)
    model = arena.compile()
    idx = S.resolve_index(model, n)
    arena.add_key(name=S.KEYFRAME, **S._initial_state(scenario, idx, model.nq, model.na, model.qpos0))
    return arena.compile()


#: Model fields compared: structure, the bodies' placement and inertia, the
#: joints, every geom's look, the actuators with their gains, biases and
#: ranges, the options and the keyframe.
FIELDS = (
    "nq nv nu na nbody njnt ngeom nsite ncam nlight nkey body_parentid body_pos body_quat body_ipos body_iquat "
    "body_mass body_inertia body_jntnum body_jntadr jnt_type jnt_bodyid jnt_qposadr jnt_dofadr jnt_axis jnt_pos "
    "jnt_limited dof_damping dof_armature geom_type geom_bodyid geom_size geom_pos geom_quat geom_rgba geom_group "
    "geom_contype geom_conaffinity site_pos site_size cam_pos cam_quat cam_mode light_pos light_dir "
    "actuator_trntype actuator_trnid actuator_dyntype actuator_gaintype actuator_biastype actuator_gainprm "
    "actuator_biasprm actuator_dynprm actuator_ctrlrange actuator_forcerange actuator_ctrllimited "
    "actuator_forcelimited actuator_actadr actuator_actearly actuator_gear key_qpos key_qvel key_act key_time"
).split()


def _names(m: mujoco.MjModel, objtype, count: int) -> list:
    return [mujoco.mj_id2name(m, objtype, i) for i in range(count)]


@pytest.mark.parametrize("n", [1, 4, 33])
def test_one_pass_scene_equals_attach_built_scene(n):
    s = team_scenario(n)
    if n == 4:  # Example 1's own layout and target
        s = team_scenario(4).with_overrides({"control.speed_limits_mps": [18.0, 32.0], "mujoco.uav_mass_kg": 12.0})
    new, ref = S.build_scene(s).model, attach_scene(s)
    for f in FIELDS:
        a, b = getattr(new, f), getattr(ref, f)
        np.testing.assert_array_equal(a, b, err_msg=f)
    np.testing.assert_array_equal(new.opt.timestep, ref.opt.timestep)
    assert new.opt.integrator == ref.opt.integrator and new.opt.disableflags == ref.opt.disableflags
    np.testing.assert_allclose(new.stat.center, ref.stat.center)
    assert new.stat.extent == ref.stat.extent
    for objtype, count in (
        (mujoco.mjtObj.mjOBJ_BODY, new.nbody),
        (mujoco.mjtObj.mjOBJ_JOINT, new.njnt),
        (mujoco.mjtObj.mjOBJ_GEOM, new.ngeom),
        (mujoco.mjtObj.mjOBJ_SITE, new.nsite),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, new.nu),
        (mujoco.mjtObj.mjOBJ_CAMERA, new.ncam),
        (mujoco.mjtObj.mjOBJ_KEY, new.nkey),
    ):
        assert _names(new, objtype, count) == _names(ref, objtype, count)
    # and the two step alike
    dn, dr = mujoco.MjData(new), mujoco.MjData(ref)
    for m, d in ((new, dn), (ref, dr)):
        mujoco.mj_resetDataKeyframe(m, d, 0)
        d.ctrl[:] = 0.3 * m.actuator_ctrlrange[:, 1]
        mujoco.mj_step(m, d, 50)
    np.testing.assert_array_equal(dn.qpos, dr.qpos)


#: What a scene without visuals leaves out: the vehicles' geoms and sites (and its textures are 8 x 8).
VISUAL_FIELDS = {"ngeom", "nsite", "geom_type", "geom_bodyid", "geom_size", "geom_pos", "geom_quat", "geom_rgba",
                 "geom_group", "geom_contype", "geom_conaffinity", "site_pos", "site_size"}  # fmt: skip


@pytest.mark.parametrize("airframe", ["servo", "bank_to_turn"])
def test_a_scene_without_visuals_simulates_alike_and_saves_them(airframe):
    s = team_scenario(4).with_overrides({"mujoco.airframe": airframe})
    full, bare = S.build_scene(s), S.build_scene(s, visuals=False)
    for f in FIELDS:
        if f not in VISUAL_FIELDS:
            np.testing.assert_array_equal(getattr(bare.model, f), getattr(full.model, f), err_msg=f)
    assert (bare.model.ngeom, bare.model.nsite) == (1, 0)  # the ground only
    assert list(bare.model.tex_width) == [8, 8] and list(full.model.tex_width) == [512, 512]
    assert bare.to_xml() == full.to_xml()  # what renderers and model.xml get: the full model
    again = mujoco.MjModel.from_xml_string(bare.to_xml())
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(again, f), getattr(full.model, f), err_msg=f)
    # the dynamics are the same to the bit
    db, df = mujoco.MjData(bare.model), mujoco.MjData(full.model)
    for m, d in ((bare.model, db), (full.model, df)):
        mujoco.mj_resetDataKeyframe(m, d, 0)
        d.ctrl[:] = 0.3 * m.actuator_ctrlrange[:, 1]
        mujoco.mj_step(m, d, 200)
    for f in ("qpos", "qvel", "act", "qacc", "xpos", "xquat"):
        np.testing.assert_array_equal(getattr(db, f), getattr(df, f), err_msg=f)


def test_saved_scene_of_a_large_team_round_trips():
    """The composed model's MJCF (what model.xml holds) compiles to the same model."""
    sc = S.build_scene(team_scenario(300))
    again = mujoco.MjModel.from_xml_string(sc.to_xml())
    for f in ("nbody", "nu", "ngeom", "body_mass", "actuator_gainprm", "actuator_ctrlrange", "key_qpos", "geom_rgba"):
        np.testing.assert_allclose(getattr(again, f), getattr(sc.model, f), rtol=1e-5, err_msg=f)
    assert math.isclose(float(again.body_pos[1:301, 0].max()), float(sc.model.body_pos[1:301, 0].max()), rel_tol=1e-5)


def test_vehicle_files_with_unsupported_sections_are_refused():
    import xml.etree.ElementTree as ET

    root = ET.fromstring(
        '<mujoco><worldbody><body name="b"><joint name="j"/><geom size="1"/></body></worldbody>'
        '<sensor><jointpos joint="j"/></sensor></mujoco>'
    )
    with pytest.raises(ValueError, match="sensor"):
        S._vehicle_parts(root, "uav.xml", {})
    root = ET.fromstring('<mujoco><compiler angle="degree"/><worldbody><body name="b"/></worldbody></mujoco>')
    with pytest.raises(ValueError, match="compiler"):
        S._vehicle_parts(root, "uav.xml", {"angle": "radian"})


@pytest.mark.parametrize("name", sorted(_INTEGRATORS))
def test_every_scenario_integrator_compiles_to_its_mujoco_integrator(name):
    """Each ``mujoco.integrator`` the scenario accepts gives that integrator
    (MJCF's keywords are case-sensitive: ``Euler``, ``RK4``), and a run steps."""
    s = team_scenario(2, 1.0).with_overrides({"mujoco.integrator": name})
    scene = S.build_scene(s, visuals=False)
    assert scene.model.opt.integrator == _INTEGRATORS[name]
    data = mujoco.MjData(scene.model)
    mujoco.mj_step(scene.model, data, nstep=10)
    assert np.isfinite(data.qpos).all()


@pytest.mark.slow
def test_a_scene_of_8192_uavs_compiles_and_steps():
    """MuJoCo's default arena grows with nv^2 (550 MB of address space at 1024 UAVs) and failed to
    allocate at 8192 ("engine error: Could not allocate memory", the budget having let the run
    through); the scene sizes it for its team: 16 MiB and 4 KiB a vehicle."""
    n = 8192
    m = S.build_scene(team_scenario(n), visuals=False).model
    assert m.narena == (16 << 20) + (4 << 10) * (n + 1)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_step(m, d, 2)
    assert 0 < d.maxuse_arena < m.narena / 8 and np.isfinite(d.qpos).all()


def test_the_ground_reaches_beyond_a_team_larger_than_the_arena():
    """A team near or beyond the 10 km plane's edge gets a ground reaching 3 km past it (and past the
    file's plane), its 100 m squares kept; teams well inside keep the file's plane."""

    def ground(s):
        m = S.build_scene(s, visuals=False).model
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        mat = m.geom_matid[g]
        return m.geom_pos[g][:2], m.geom_size[g][:2], m.mat_texrepeat[mat] / (2 * m.geom_size[g][:2])

    pos, size, per_m = ground(team_scenario(16))
    np.testing.assert_array_equal(size, [5000.0, 5000.0])
    big = team_scenario(16).with_overrides({"uavs.grid.spacing_m": 3000.0})  # 0 .. 9 km
    bpos, bsize, bper_m = ground(big)
    q = np.vstack([big.uav_positions(), [big.target.initial_position_m]])
    assert (bpos - bsize <= np.minimum(q.min(axis=0) - 3000.0, -5000.0)).all()
    assert (bpos + bsize >= np.maximum(q.max(axis=0) + 3000.0, 5000.0)).all()
    np.testing.assert_allclose(bper_m, per_m)  # (the same 100 m squares)
