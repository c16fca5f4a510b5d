"""Imperfect physics on the MuJoCo plant: wind, the bank-to-turn airframe, mass spread."""

import itertools
import warnings

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT

import mjtrack
from mjtrack.cli import main
from mjtrack.core.wind import WindField
from mjtrack.sim.loop import Simulation, spawn_streams
from mjtrack.sim.plants.mujoco_plant import MujocoPlant
from mjtrack.sim.plants.scene import G, compose_mjcf

WINDY = ROOT / "scenarios" / "windy_example1.toml"


def _pair(example1, **over):
    """Two UAVs 2 km apart, heading +x and -x at 21 m/s (limits [20, 30] m/s)."""
    return example1.with_overrides(
        {"uavs.positions_m": [[0.0, 0.0], [0.0, 2000.0]], "uavs.initial_heading_rad": [0.0, np.pi], **over}
    )


def _fly(plant, ticks, a, w, every_tick=None):
    st = plant.reset()
    for _ in range(ticks):
        st = plant.step(a, w, np.zeros(2))
        if every_tick is not None:
            every_tick(st)
    return st


def _records(s, plant="mujoco", seed=None):
    sim = Simulation(s, plant, seed=seed)
    return [
        np.concatenate([*(np.ravel(x) for x in r.truth), r.x_hat.ravel(), r.command.a, r.command.w, r.target_accel])
        for r in sim.steps()
    ]


def test_still_air_and_the_servo_airframe_are_todays_plant_bit_for_bit(example1):
    """Wind 0, turbulence none, servo airframe, no delay, no spread, written out:
    the same model text and the same records, to the last bit, as the defaults."""
    s = example1.with_overrides({"run.duration_s": 10.0})
    explicit = s.with_overrides(
        {
            "wind.speed_mps": 0.0,
            "wind.direction_rad": 1.0,
            "wind.turbulence": "none",
            "mujoco.airframe": "servo",
            "mujoco.mass_spread": 0.0,
            "control.command_delay_ticks": 0,
        }
    )
    assert compose_mjcf(explicit) == compose_mjcf(s)
    for a, b in zip(_records(s), _records(explicit), strict=True):
        np.testing.assert_array_equal(a, b)
    # and the plant is told nothing new: no wind, no roll
    plant = MujocoPlant(s)
    plant.reset()
    assert plant.air is None and plant.bank() is None


def test_steady_wind_drifts_a_uav_holding_its_heading_by_the_wind_vector(example1):
    """Constant heading for 60 s in an 8 m/s wind: the ground track is the still-air
    one moved by W t (to 1 %); the airspeed stays in [20, 30] m/s while the ground
    speed leaves it (38 m/s downwind at full airspeed, 13 m/s upwind)."""
    W, t_end = 8.0 * np.array([np.cos(0.3), np.sin(0.3)]), 60.0
    a, w = np.array([5.0, 0.0]), np.zeros(2)  # UAV 0 speeds up to v_max, UAV 1 holds 21 m/s
    still = _fly(MujocoPlant(_pair(example1)), 600, a, w)
    seen = []
    windy = _fly(
        MujocoPlant(_pair(example1, **{"wind.speed_mps": 8.0, "wind.direction_rad": 0.3})),
        600,
        a,
        w,
        lambda st: seen.append((st.speed.copy(), np.hypot(*st.p.T))),
    )
    drift = windy.q - still.q
    assert np.abs(drift - W * t_end).max() < 0.01 * 8.0 * t_end, drift
    np.testing.assert_allclose(windy.heading, still.heading, atol=1e-9)  # the airframe points where it did
    air, ground = np.array([s for s, _ in seen]), np.array([g for _, g in seen])
    assert air.min() >= 20.0 - 1e-6 and air.max() <= 30.0 + 1e-6
    np.testing.assert_allclose(air[-1], [30.0, 21.0], atol=1e-3)
    assert ground[-1, 0] > 30.0 + 7.0 and ground[-1, 1] < 20.0 - 6.0
    np.testing.assert_allclose(windy.p - W, still.p, atol=1e-6)  # ground velocity = air velocity + wind


def test_the_plant_flies_through_the_dryden_field_at_each_uavs_position(example1):
    """In turbulence the ground velocity minus the air velocity is the field at the
    UAV (to 3 % of sigma, RMS: the tick's linear ramp); over a long flight of UAVs far apart its
    variance is sigma^2 (to 20 %: one field) and the gusts of different UAVs differ."""
    n, sigma = 8, 2.1
    s = example1.with_overrides(
        {
            "uavs.positions_m": [[0.0, 5000.0 * i] for i in range(n)],
            "uavs.initial_heading_rad": 0.0,
            "wind.turbulence": "dryden",
            "wind.turbulence_intensity_mps": sigma,
        }
    )
    plant = MujocoPlant(s)
    st = plant.reset(spawn_streams(7))
    field = WindField(0.0, 0.0, "dryden", sigma, 262.0, spawn_streams(7)["wind"])
    gusts, errs = [], []
    zero = np.zeros(n)
    for k in range(3000):
        st = plant.step(zero, zero, np.zeros(2))
        if k > 10:
            gust = st.p - st.speed[:, None] * np.stack([np.cos(st.heading), np.sin(st.heading)], 1)
            gusts.append(gust)
            errs.append(gust - field(st.q, (k + 1) * s.timing.sensor_period_s))
    g = np.array(gusts)  # (ticks, N, 2)
    # the field at the UAV, up to the tick's ramp (the Dryden spectrum's short wavelengths)
    assert np.sqrt(np.mean(np.square(errs))) < 0.03 * sigma
    assert g.var(axis=0).mean() == pytest.approx(sigma**2, rel=0.2)
    assert np.corrcoef(g[:, 0, 0], g[:, 1, 0])[0, 1] < 0.3  # 5 km = 19 L apart: independent gusts


def test_a_steady_bank_to_turn_turn_is_coordinated(example1):
    """Holding w: the airframe settles at bank phi = atan(w V / g) and turns at
    g tan(phi) / V_air (to 1 %), in still air and in a wind."""
    for wind in (0.0, 8.0):
        s = _pair(example1, **{"mujoco.airframe": "bank_to_turn", "wind.speed_mps": wind})
        plant = MujocoPlant(s)
        w = np.array([0.2, -0.12])
        st = _fly(plant, 100, np.zeros(2), w)
        phi = plant.bank()
        yaw_rate = plant.data.qvel[plant.scene.index.uav_dof[:, 2]]
        np.testing.assert_allclose(yaw_rate, G * np.tan(phi) / st.speed, rtol=0.01)
        np.testing.assert_allclose(yaw_rate, w, rtol=0.01)
        np.testing.assert_allclose(phi, np.arctan(w * st.speed / G), rtol=0.01)


def test_the_roll_response_has_its_time_constant_and_keeps_its_limits(example1):
    """A small bank step follows phi_c (1 - e^{-t / tau}) exactly; full reversals
    never exceed the bank limit or the roll-rate limit, and reach both (a
    reversal rolls at p_max)."""
    tau, phi_max, p_max = 0.4, 0.6, 0.8
    s = _pair(
        example1,
        **{
            "mujoco.airframe": "bank_to_turn",
            "mujoco.roll_tau_s": tau,
            "mujoco.bank_limit_rad": phi_max,
            "mujoco.roll_rate_limit_rps": p_max,
        },
    )
    T = s.timing.sensor_period_s
    plant = MujocoPlant(s)
    st = plant.reset()
    step = 0.25  # below tau p_max = 0.32: no rate limit
    for k in range(1, 31):
        # the command that asks for bank `step` at the tick's mid airspeed (a = 0: the set-point's)
        v_air = np.abs(plant._act_z)
        w = G * np.tan(step) / v_air
        st = plant.step(np.zeros(2), w, np.zeros(2))
        np.testing.assert_allclose(plant.bank(), step * (1.0 - np.exp(-k * T / tau)), rtol=1e-9)
    assert st.heading[0] > s.uav_headings()[0]  # the turn followed the bank

    phis = [plant.bank()]
    for k in range(100):
        w_cmd = np.full(2, 0.5 if (k // 25) % 2 == 0 else -0.5)  # atan(w V / g) > phi_max
        plant.step(np.zeros(2), w_cmd, np.zeros(2))
        phis.append(plant.bank())
    phis = np.array(phis)
    assert 0.99 * phi_max < np.abs(phis).max() <= phi_max + 1e-12
    rates = np.abs(np.diff(phis, axis=0)) / T
    assert rates.max() == pytest.approx(p_max, rel=1e-9) and rates.max() <= p_max * (1 + 1e-12)


def _bank_step(example1, tau, p_max, w, ticks):
    """The bank angles of a turn-rate step w from wings level, ticks + 1 of them (rad)."""
    s = _pair(example1, **{"mujoco.airframe": "bank_to_turn", "mujoco.roll_tau_s": tau,
                           "mujoco.roll_rate_limit_rps": p_max})  # fmt: skip
    plant = MujocoPlant(s)
    plant.reset()
    phis = [plant.bank()[0]]
    for _ in range(ticks):
        plant.step(np.zeros(2), np.full(2, w), np.zeros(2))
        phis.append(plant.bank()[0])
    return np.array(phis), s.timing.sensor_period_s


def test_a_rate_limited_roll_rolls_at_the_limit_then_settles_with_tau(example1):
    """dphi/dt = clip((c - phi) / tau, -p_max, p_max), against its solution by
    hand: a large step rolls at p_max until |c - phi| = tau p_max, then
    settles exponentially; and a faster roll (smaller tau) is never slower.
    (The limit was a cap on the held command, phi0 +- tau p_max, which made
    the roll slower the smaller tau: 5 s to 90 % of the bank at tau = 0.01 s.)"""
    tau, p_max = 0.3, 1.047
    phis, T = _bank_step(example1, tau, p_max, 0.3, 12)
    v = 21.0  # (Example 1's airspeed; the command's bank is atan(w V / g) at the airspeed of each tick)
    c = np.arctan(0.3 * v / G)
    t1 = (c - tau * p_max) / p_max  # 0.25 s
    t = T * np.arange(13)
    want = np.where(t <= t1, p_max * t, c - tau * p_max * np.exp(-(t - t1) / tau))
    np.testing.assert_allclose(phis, want, atol=0.01)  # (the airspeed moves a little: c with it)
    np.testing.assert_allclose(phis[:3], p_max * t[:3], rtol=1e-12)  # the rolling phase: exactly p_max
    t90 = []
    for tau in (0.3, 0.1, 0.05, 0.02, 0.01):
        phis, _ = _bank_step(example1, tau, p_max, 0.3, 40)
        t90.append(T * np.argmax(phis >= 0.9 * phis[-1]))
    assert all(a >= b for a, b in itertools.pairwise(t90)), t90
    assert t90[-1] <= 0.9 * c / p_max + T, t90


def test_the_bank_to_turn_airframe_turns_later_than_the_servo(example1):
    """A turn command: the servo airframe turns at once, the banking one after its roll lag."""
    heading = {}
    for airframe in ("servo", "bank_to_turn"):
        plant = MujocoPlant(_pair(example1, **{"mujoco.airframe": airframe}))
        heading[airframe] = _fly(plant, 5, np.zeros(2), np.full(2, 0.3)).heading
    turned = heading["servo"] - _pair(example1).uav_headings()
    assert (heading["bank_to_turn"] - _pair(example1).uav_headings() < 0.7 * turned).all()


def test_mass_spread_is_seeded_per_uav_and_the_autopilot_stays_nominal(example1):
    s = example1.with_overrides({"mujoco.mass_spread": 0.2})
    plant = MujocoPlant(s)
    ix = plant.scene.index
    plant.reset(spawn_streams(3))
    m1, c1 = plant.model.body_mass[ix.uav_body].copy(), plant.model.dof_damping[ix.uav_dof[:, 0]].copy()
    u = spawn_streams(3)["airframe"].uniform(-0.2, 0.2, (4, 2))
    np.testing.assert_allclose(m1, 18.0 * (1 + u[:, 0]))
    np.testing.assert_allclose(c1, 0.9 * (1 + u[:, 1]))
    gain = plant.model.actuator_gainprm[ix.uav_ctrl[:, 0], 0]
    np.testing.assert_array_equal(gain, gain[0])  # the same nominal autopilot for all
    plant.reset(spawn_streams(4))  # a new run draws afresh, from the nominal values
    assert not np.allclose(plant.model.body_mass[ix.uav_body], m1)
    assert np.all(np.abs(plant.model.body_mass[ix.uav_body] / 18.0 - 1) <= 0.2)


def test_turbulent_airspeed_stays_in_range_where_no_warning_is_given():
    """The warning's threshold against the plant: the shipped windy scenario
    (no warning) holds airspeed within control.speed_limits_mps but for the
    servo's lag (0.5 m/s); with a 20 m scale length (warned of) it leaves
    them by more."""
    v_min, v_max = load_scenario_windy().control.speed_limits_mps
    for L, inside in ((262.0, True), (20.0, False)):
        s = load_scenario_windy().with_overrides({"run.duration_s": 30.0, "wind.scale_length_m": L})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            speed = np.array([r.truth.speed for r in Simulation(s, "mujoco").steps()])
        out = np.maximum(v_min - speed, speed - v_max).max()
        assert (out <= 0.5) == inside, (L, out)


def test_the_autopilot_holds_top_airspeed_against_strong_drag_in_a_tailwind(example1):
    """MuJoCo's damping acts on the ground velocity, so in a tailwind the
    actuator must also cancel c W: with c = 60 N s/m and a 20 m/s wind along
    the first UAV's heading it held 28.98 of a 30 m/s set-point (its force
    limit allowed for c v_max only); both UAVs now reach it."""
    s = _pair(example1, **{"mujoco.drag_coefficient_nspm": 60.0, "wind.speed_mps": 20.0, "wind.direction_rad": 0.0})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (no other warning is wanted here: a strong wind, said as such)
        plant = MujocoPlant(s)
    st = _fly(plant, 100, np.full(2, 5.0), np.zeros(2))  # full throttle to the 30 m/s limit
    np.testing.assert_allclose(st.speed, 30.0, atol=0.02)


def test_mass_spread_reaches_the_dynamics(example1):
    """The drawn masses are the ones MuJoCo integrates: the mass matrix
    (mj_fullM) holds them on the UAVs' slides, and the same force accelerates
    each UAV by F / m_i (the UAVs are simple bodies, whose mass-matrix block
    is a constant of the compiled model: every UAV accelerated as one of 18 kg)."""
    import mujoco

    plant = MujocoPlant(example1.with_overrides({"mujoco.mass_spread": 0.5}))
    plant.reset(spawn_streams(1))
    m, d, ix = plant.model, plant.data, plant.scene.index
    mass = m.body_mass[ix.uav_body].copy()
    assert np.ptp(mass) > 2.0  # (drawn apart)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    dof_x = ix.uav_dof[:, 0]
    np.testing.assert_allclose(M[dof_x, dof_x], mass + m.dof_armature[dof_x], rtol=1e-12)
    d.qvel[:] = 0.0
    d.ctrl[:] = 0.0
    d.qfrc_applied[:] = 0.0
    d.qfrc_applied[dof_x] = 100.0
    m.dof_damping[dof_x] = 0.0  # (no drag, no servo: the applied force alone)
    m.actuator_gainprm[:] = 0.0
    m.actuator_biasprm[:] = 0.0
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qacc[dof_x], 100.0 / (mass + m.dof_armature[dof_x]), rtol=1e-9)


def test_windy_runs_are_deterministic_and_the_wind_stream_is_its_own():
    s = mjtrack.load_scenario(WINDY).with_overrides({"run.duration_s": 10.0, "mujoco.mass_spread": 0.1})
    a, b = _records(s), _records(s)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    other = _records(s, seed=2)
    assert not np.array_equal(a[-1], other[-1])
    # the target's draws do not depend on the air or the airframe: same w(k) in still air
    calm = _records(s.with_overrides({"wind.turbulence": "none", "wind.speed_mps": 0.0, "mujoco.mass_spread": 0.0}))
    np.testing.assert_array_equal(np.array(a)[:, -2:], np.array(calm)[:, -2:])
    # and the plant's field is the one the run's "wind" stream draws
    plant = MujocoPlant(s)
    plant.reset(spawn_streams(s.run.seed))
    w = s.wind
    field = WindField(
        w.speed_mps,
        w.direction_rad,
        w.turbulence,
        w.turbulence_intensity_mps,
        w.scale_length_m,
        spawn_streams(s.run.seed)["wind"],
    )
    q = np.random.default_rng(0).uniform(0, 1000, (5, 2))
    assert plant.air is not None
    np.testing.assert_array_equal(plant.air(q, 3.0), field(q, 3.0))


def test_windy_example1_runs_and_the_kinematic_plant_says_it_ignores_the_air(capsys):
    s = mjtrack.load_scenario(WINDY)
    assert s.wind.active and s.mujoco.airframe == "bank_to_turn"
    with pytest.warns(UserWarning, match="ignores wind and the bank-to-turn airframe"):
        mjtrack.run(s.with_overrides({"run.duration_s": 2.0}), plant="kinematic")


BAD = [
    ("wind.speed_mps", "-1.0", "greater than or equal"),
    ("wind.speed_mps", '"fast"', ""),
    ("wind.direction_rad", "nan", ""),
    ("wind.turbulence", '"gusty"', "none"),
    ("wind.turbulence_intensity_mps", "-0.5", "greater than or equal"),
    ("wind.scale_length_m", "0.0", "greater than"),
    ("mujoco.airframe", '"quadrotor"', "servo"),
    ("mujoco.bank_limit_rad", "1.5", "less than"),
    ("mujoco.bank_limit_rad", "0.0", "greater than"),
    ("mujoco.roll_rate_limit_rps", "0.0", "greater than"),
    ("mujoco.roll_tau_s", "-0.3", "greater than"),
    ("mujoco.mass_spread", "1.0", "less than"),
    ("mujoco.mass_spread", "-0.1", "greater than or equal"),
    ("control.command_delay_ticks", "-1", "greater than or equal"),
]


@pytest.mark.parametrize("key,value,reason", BAD, ids=[f"{k}={v}" for k, v, _ in BAD])
def test_bad_physics_keys_are_refused_with_one_line(tmp_path, capsys, key, value, reason):
    section, name = key.split(".")
    text = EXAMPLES[0].read_text()
    if f"[{section}]" in text:
        text = text.replace(f"[{section}]", f"[{section}]\n{name} = {value}", 1)
    else:
        text += f"\n[{section}]\n{name} = {value}\n"
    path = tmp_path / "bad.toml"
    path.write_text(text)
    rc = main(["run", str(path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err.count("\n") == 0 and err.startswith("error: ") and "Traceback" not in err
    assert str(path) in err and key in err and reason in err, err


def test_videos_bank_the_airframes_of_a_bank_to_turn_run():
    """The drawing model turns each UAV's geoms about its body x axis by the
    coordinated turn's bank, atan(w V / g), from the tick's turn rate and airspeed:
    inner wing down. A servo-airframe run is drawn wings level."""
    from types import SimpleNamespace

    import mujoco

    from mjtrack.record.frames import Banking, render_model
    from mjtrack.sim.plants.scene import resolve_index

    s = mjtrack.load_scenario(WINDY)
    for airframe, banks in (("bank_to_turn", True), ("servo", False)):
        header = Simulation(s.with_overrides({"mujoco.airframe": airframe}), "mujoco").build().header
        m = render_model(header)
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, 0)
        idx = resolve_index(m, header.n)
        w, v = np.array([0.3, -0.2, 0.0, 0.1]), np.full(4, 25.0)
        Banking(m, idx, header)(m, SimpleNamespace(w_real=w, speed=v))
        mujoco.mj_kinematics(m, d)
        phi = np.arctan(w * v / G) if banks else np.zeros(4)
        for i in range(4):
            for geom in ("wing", "marker_wing"):
                left_wing = d.geom_xmat[m.geom(f"uav{i}/{geom}").id].reshape(3, 3)[:, 1]
                assert left_wing[2] == pytest.approx(-np.sin(phi[i]), abs=1e-9)  # a left turn dips the left wing


def load_scenario_windy():
    return mjtrack.load_scenario(WINDY)


def test_settings_that_cannot_work_or_do_nothing_are_warned_of(example1):
    """A wind the UAVs cannot fly against, and airframe or turbulence values that
    the chosen airframe or air ignore, are warned of once, naming the key; the
    shipped windy scenario and a run's own scenario.toml (every default
    written out) are not."""
    import warnings

    from mjtrack.sim.plants.mujoco_plant import SettingWarning

    s = example1.with_overrides({"wind.speed_mps": 35.0, "mujoco.roll_tau_s": 0.1, "wind.scale_length_m": 100.0})
    with pytest.warns(SettingWarning) as got:
        MujocoPlant(s)
    text = " | ".join(str(w.message) for w in got)
    assert "wind.speed_mps: 35 m/s is not below the UAVs' top airspeed" in text
    assert 'mujoco.roll_tau_s: has no effect with mujoco.airframe = "servo"' in text
    assert 'wind.scale_length_m: has no effect with wind.turbulence = "none"' in text
    calm = example1.with_overrides({"wind.turbulence": "dryden", "wind.turbulence_intensity_mps": 0.0})
    with pytest.warns(SettingWarning, match='wind.turbulence: "dryden" has no effect with wind.turbulence_intensity'):
        MujocoPlant(calm)
    # gusts that change faster than the autopilot's margin can follow (the shipped 262 m scale length: 3.6
    # m/s^2 a tick against 5.1; 20 m: 12.4, and the clipped commands took airspeed 3.7 m/s out of range)
    for over in ({"wind.scale_length_m": 20.0}, {"wind.turbulence_intensity_mps": 10.0}):
        with pytest.warns(SettingWarning, match="its commands are clipped and airspeed leaves control.speed_limits"):
            MujocoPlant(load_scenario_windy().with_overrides(over))
    import tomllib

    from mjtrack.sim.scenario import load_scenario, parse_scenario

    for quiet in (load_scenario(WINDY), example1, parse_scenario(tomllib.loads(load_scenario(WINDY).to_toml()))):
        with warnings.catch_warnings():
            warnings.simplefilter("error", SettingWarning)
            MujocoPlant(quiet)
