"""The MuJoCo plant: UAVs and target as MJCF bodies moved by actuator forces.

Per sensor tick (zero-order hold over T = n_sub physics steps):

* UAVs: the turn-rate servo gets w_i. The velocity-vector autopilot's
  set-point (its integrator state ``act``) is ramped over the tick to
      p_des = clip(|act| + a_i T, p_v,min, p_v,max) [cos, sin](theta_i + w_i T),
  i.e. the speed Eq. (10) reaches with a_i, pointing where the airframe will
  point. Its control is the planar acceleration (p_des - act) / T, Eq. (11)'s
  u_i. The servo force then drives the airframe's velocity to the set-point
  inside every physics step, which is what removes side-slip.
* Target: the acceleration w(k) is the control of its integrator velocity
  servos, so its velocity ramps by T w(k) as the discrete CV model says; a
  yaw servo turns the body to face its velocity.

Air (``[wind]``, :class:`~mjtrack.core.wind.WindField`). A fixed-wing
aircraft flies relative to the air: its speed limits, its autopilot's
feedback and its drag all act on the air-relative velocity p - W. The slide
servo's force (kv + c) s - kv p and the drag -c p are linear, so the same
forces on the air-relative velocity, (kv + c) s - kv (p - W) - c (p - W), are
the servo's own with its set-point shifted by the wind: s -> s + W. So ``act``
holds the *ground* velocity set-point, air set-point plus W, and the air moves
the airframe through MuJoCo's dynamics (nothing edits qpos or qvel): a UAV
holding its heading drifts with the wind, its ground speed leaves
[p_v,min, p_v,max] while its airspeed does not. W is the field at where each
UAV will be at the end of the tick (q + p T, t + T), evaluated once a tick and
ramped linearly over it with the set-point. The target is a ground vehicle:
no wind. The state's ``speed`` is then the airspeed |p - W| and ``heading``
the airframe's yaw, i.e. the direction of its air velocity (p is over the
ground), so the controller commands airspeed and air heading.

Bank-to-turn airframe (``mujoco.airframe = "bank_to_turn"``). The controller's
w_i becomes a bank command phi_cmd = atan(w_i V / g), clipped to the bank
limit; first-order roll dynamics with time constant roll_tau_s, their rate
bounded by the roll-rate limit p_max, make it the bank angle phi:
dphi/dt = clip((c - phi) / tau, -p_max, p_max), solved exactly over the
tick with the command c held: phi rolls at p_max towards c while
|c - phi| > tau p_max, then follows c + (phi_1 - c) e^{-(t - t_1) / tau}
(so a smaller tau never rolls slower, and the limit is the rate, not a cap
on the command); and the yaw servo gets the coordinated turn's rate
w = g tan(phi) / V_air, averaged over the tick along that path (midpoint
rule). The paper's |w| <= w_max stays the
controller's limit. The roll is not a MuJoCo joint: a roll hinge, which
would only follow phi, made every ``mj_step`` 1.4x dearer (N = 512,
measured), so videos bank the airframe by turning its geoms instead, with phi
recovered from the logged turn rate and airspeed (phi = atan(w V / g),
:mod:`mjtrack.record.frames`).

Mass spread (``mujoco.mass_spread`` s). Each UAV's mass (and inertia) and
drag are scaled by 1 + U(-s, s), drawn at :meth:`reset` from the run's
``airframe`` stream; the autopilot stays tuned for the nominal values (its
gains and drag feed-forward are the nominal airframe's), and the drag it
does not feed forward, (c_i - c) W in a wind, is applied through
``qfrc_applied``. (The MJCF of :meth:`description` holds the nominal values.)

With no wind, the servo airframe and no spread the plant is exactly the
earlier one: the same model, the same arithmetic, bit for bit.

State is read back from MuJoCo's own arrays: position is the body's origin
plus its slide qpos, velocity its slide qvel, heading its yaw qpos. The
scene lays every UAV's joints, actuators and activations out as one block
per UAV, so the plant holds (N, k) *views* of qpos, qvel, ctrl and act
(resolved once from names, checked to be blocks): a tick reads and writes
them without index gathers. Nothing writes qpos or qvel after the keyframe
reset.

The plant's ``model`` is the physics only: the vehicles' bodies, joints,
inertia and actuators, without the airframe and marker geoms (massless
drawing parts; see :func:`~mjtrack.sim.plants.scene.build_scene`), which
made a step of 1024 UAVs a fifth slower. The full model, what the video,
the viewer and ``model.xml`` use, is :meth:`description`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np

from ...core.wind import WindField
from ..scenario import SettingWarning, warn_idle
from . import PlantState
from .scene import KEYFRAME, G, build_scene, largest_command_mps2

__all__ = ["MujocoPlant", "SettingWarning", "warn_of_settings"]


def warn_of_settings(scenario: Any) -> None:
    """Warn (:class:`SettingWarning`; once per message, so once in a sweep) of a
    wind the UAVs cannot fly against, of gusts faster than the autopilot can
    follow, and of airframe and turbulence values changed from their
    defaults where they have no effect."""
    from ..scenario import MujocoSection, WindSection  # (the plants package is imported by the scenario's)

    src, wind, mj = scenario.source, scenario.wind, scenario.mujoco
    v_max = scenario.control.speed_limits_mps[1]
    if wind.speed_mps >= v_max:
        warnings.warn(
            f"{src}: wind.speed_mps: {wind.speed_mps:g} m/s is not below the UAVs' top airspeed "
            f"(control.speed_limits_mps: {v_max:g} m/s): flying against it, they are blown back",
            SettingWarning,
            stacklevel=3,
        )
    if wind.turbulence != "none" and wind.turbulence_intensity_mps > 0:
        # The autopilot follows the gusts with what its control range has beyond the largest command (the
        # scene's thrust margin): a frozen field with exp(-r / L) correlation changes by sigma sqrt(2 (1 -
        # exp(-d / L))) over the d = (v_max + wind) T a UAV flies in a tick. Beyond that margin the commands
        # are clipped and airspeed leaves control.speed_limits_mps (L = 20 m: by up to 3.7 m/s, unreported).
        T = scenario.timing.sensor_period_s
        margin = (mj.thrust_margin - 1.0) * largest_command_mps2(scenario)
        sigma, L = wind.turbulence_intensity_mps, wind.scale_length_m
        step = sigma * math.sqrt(2.0 * -math.expm1(-(v_max + wind.speed_mps) * T / L))  # m/s a tick, 1 sigma
        if step / T > margin:
            warnings.warn(
                f"{src}: wind.turbulence_intensity_mps, wind.scale_length_m: gusts of {sigma:g} m/s over {L:g} m "
                f"change the air by {step:.2g} m/s a tick (1 sigma; {step / T:.3g} m/s^2 to follow), beyond the "
                f"autopilot's {margin:.3g} m/s^2 beside its largest command (mujoco.thrust_margin: "
                f"{mj.thrust_margin:g}): its commands are clipped and airspeed leaves control.speed_limits_mps",
                SettingWarning,
                stacklevel=3,
            )
    if wind.turbulence == "dryden" and wind.turbulence_intensity_mps == 0:
        warnings.warn(
            f'{src}: wind.turbulence: "dryden" has no effect with wind.turbulence_intensity_mps = 0 (no gusts)',
            SettingWarning,
            stacklevel=3,
        )
    idle: list[tuple[Any, Any, str, str, str]] = []  # (values, model, section, key ignored, the setting)
    if wind.turbulence == "none":
        idle += [(wind, WindSection, "wind", k, 'wind.turbulence = "none"')
                 for k in ("turbulence_intensity_mps", "scale_length_m")]  # fmt: skip
    if mj.airframe == "servo":
        idle += [(mj, MujocoSection, "mujoco", k, 'mujoco.airframe = "servo"')
                 for k in ("bank_limit_rad", "roll_rate_limit_rps", "roll_tau_s")]  # fmt: skip
    warn_idle(src, idle)


class MujocoPlant:
    """MuJoCo plant for a scenario (see module docstring)."""

    name = "mujoco"

    def __init__(self, scenario):
        from ..scenario import check_plant

        check_plant(scenario, "mujoco")
        self.scenario = scenario
        warn_of_settings(scenario)
        self.scene = build_scene(scenario, visuals=False)  # simulated only: renderers load to_xml()
        self._xml: str | None = None
        self.model = self.scene.model
        self.data = mujoco.MjData(self.model)
        self.T = scenario.timing.sensor_period_s
        self.n_sub = scenario.substeps
        self.v_min, self.v_max = scenario.control.speed_limits_mps
        mj = scenario.mujoco
        self.bank_to_turn = mj.airframe == "bank_to_turn"
        ix, d = self.scene.index, self.data
        # views of MjData's arrays, taken once (each attribute access builds a new wrapper)
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        qpos = _block_view(d.qpos, ix.uav_qpos, "qpos")  # (N, 3) x, y, yaw
        self._q_xy, self._q_yaw = qpos[:, :2], qpos[:, 2]
        self._v_xy = _block_view(d.qvel, ix.uav_dof, "qvel")[:, :2]
        ctrl = _block_view(d.ctrl, ix.uav_ctrl, "ctrl")
        self._c_xy, self._c_yaw = ctrl[:, :2], ctrl[:, 2]
        self._act_xy = _block_view(d.act, ix.uav_act, "act")  # velocity set-points over the ground, (N, 2)
        # the same planar vectors as complex numbers x + i y, (N,) views
        self._act_z = self._act_xy.view(np.complex128)[:, 0]
        self._c_z = self._c_xy.view(np.complex128)[:, 0]
        self._origin = ix.uav_origin
        if self.bank_to_turn:
            self._phi = np.zeros(ix.uav_body.shape[0])  # bank angles phi, rad (wings level at the start)
            self._bank_limit = mj.bank_limit_rad
            self._tau, self._p_max = mj.roll_tau_s, mj.roll_rate_limit_rps
            self._band = mj.roll_tau_s * mj.roll_rate_limit_rps  # |c - phi| beyond which the rate is p_max
            self._decay_mid = math.exp(-0.5 * self.T / mj.roll_tau_s)  # (the exponential alone, at T/2 and T)
            self._decay_T = math.exp(-self.T / mj.roll_tau_s)
            self._roll_t = np.array([[0.5 * self.T], [self.T]])  # the midpoint and the end, (2, 1) s
        self._t_q = [int(k) for k in ix.target_qpos]  # x, y, yaw (scalars: the target is one body)
        self._t_v = [int(k) for k in ix.target_dof[:2]]
        self._t_c = [int(k) for k in ix.target_ctrl]
        self._t_origin = [float(v) for v in ix.target_origin]
        # nominal airframe parameters (mass spread scales copies of these at each reset)
        self._body, self._dof_xy = ix.uav_body, ix.uav_dof[:, :2]
        self._mass0 = self.model.body_mass[ix.uav_body].copy()
        self._inertia0 = self.model.body_inertia[ix.uav_body].copy()
        self._drag0 = self.model.dof_damping[self._dof_xy].copy()
        self.air: WindField | None = None
        self._w: np.ndarray | None = None  # (N,) the wind in the set-points now, x + i y m/s (None: still air)
        self._v_z = self._v_xy.view(np.complex128)[:, 0]  # ground velocities, x + i y
        self._dc: np.ndarray | None = None  # (N, 1) drag the autopilot does not feed forward, N s/m
        self._t = 0.0

    def reset(self, rng: Mapping[str, np.random.Generator] | None = None) -> PlantState:
        """The initial state; draws the wind field and the mass spread from
        ``rng``'s ``wind`` and ``airframe`` streams (None: the scenario seed's)."""
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key(KEYFRAME).id)
        s = self.scenario
        wind, spread = s.wind, s.mujoco.mass_spread
        if rng is None and (wind.active or spread > 0):
            from ..loop import spawn_streams

            rng = spawn_streams(s.run.seed)
        self._t, self.air, self._w, self._dc = 0.0, None, None, None
        if self.bank_to_turn:
            self._phi[:] = 0.0
        if spread > 0:
            assert rng is not None
            u = rng["airframe"].uniform(-spread, spread, (self._mass0.shape[0], 2))  # (N, [mass, drag])
            m = self.model
            m.body_mass[self._body] = self._mass0 * (1.0 + u[:, 0])
            m.body_inertia[self._body] = self._inertia0 * (1.0 + u[:, :1])
            m.dof_damping[self._dof_xy] = self._drag0 * (1.0 + u[:, 1:])
            self._dc = self._drag0[:, :1] * u[:, 1:]
            # The UAVs are MuJoCo "simple bodies": their block of the mass matrix is a constant of the model,
            # set at compile time, so the new masses reach the dynamics only through mj_setConst (the
            # documented way for domain randomisation; without it only the drag changed: every UAV
            # accelerated as one of the nominal mass). It costs O(N nv): 0.6 s a reset at N = 1024.
            mujoco.mj_setConst(m, self.data)
        if wind.active:
            assert rng is not None
            self.air = WindField(
                wind.speed_mps,
                wind.direction_rad,
                wind.turbulence,
                wind.turbulence_intensity_mps,
                wind.scale_length_m,
                rng["wind"],
            )
            # Start in trim: flying at the initial airspeed along the heading, carried by the air.
            self._w = self.air(self._origin + self._q_xy, 0.0).view(np.complex128)[:, 0]
            self._v_z += self._w
            self._act_z += self._w
        mujoco.mj_forward(self.model, self.data)
        return self.state()

    def state(self) -> PlantState:
        q = self._origin + self._q_xy
        p = self._v_xy.copy()
        speed = np.hypot(p[:, 0], p[:, 1]) if self._w is None else np.abs(self._v_z - self._w)  # airspeed
        qpos, qvel, (ix, iy, _), (vx, vy) = self._qpos, self._qvel, self._t_q, self._t_v
        x = np.array([self._t_origin[0] + qpos[ix], self._t_origin[1] + qpos[iy], qvel[vx], qvel[vy]])
        return PlantState(q, p, speed, self._q_yaw.copy(), x)

    def step(self, a, w, target_accel) -> PlantState:
        T = self.T
        sp = self._act_z  # velocity set-points over the ground, x + i y
        w_now = self._w
        sp_air = sp if w_now is None else sp - w_now
        s_air = np.abs(sp_air)
        s_des = np.minimum(np.maximum(s_air + a * T, self.v_min), self.v_max)
        if self.bank_to_turn:
            w = self._bank_to_turn(w, 0.5 * (s_air + s_des))
        # planar acceleration taking the set-point to s_des e^{i psi} over T, psi = theta + w T
        if self.air is None:
            self._c_z[:] = (s_des * np.exp(1j * (self._q_yaw + w * T)) - sp) / T
        else:  # ... plus the air the UAV will be in at the end of the tick
            assert w_now is not None
            w_next = w_now
            if self.air.turbulent:  # (a steady wind is the same everywhere)
                at = self._origin + self._q_xy + self._v_xy * T
                w_next = self.air(at, self._t + T).view(np.complex128)[:, 0]
            self._c_z[:] = (s_des * np.exp(1j * (self._q_yaw + w * T)) + w_next - sp) / T
            if self._dc is not None:  # the drag the autopilot does not feed forward acts on the air too
                mean = 0.5 * (w_now + w_next)
                self.data.qfrc_applied[self._dof_xy] = self._dc * np.stack([mean.real, mean.imag], axis=1)
            self._w = w_next
        self._c_yaw[:] = w

        ctrl, qpos, qvel = self._ctrl, self._qpos, self._qvel
        cx, cy, cyaw = self._t_c
        ctrl[cx], ctrl[cy] = target_accel
        vx, vy = float(qvel[self._t_v[0]]), float(qvel[self._t_v[1]])
        if vx * vx + vy * vy > 1e-6:  # yaw servo: face the velocity, turning the short way
            err = math.atan2(vy, vx) - float(qpos[self._t_q[2]])
            ctrl[cyaw] = math.atan2(math.sin(err), math.cos(err)) / T
        mujoco.mj_step(self.model, self.data, nstep=self.n_sub)
        self._t += T
        return self.state()

    def _bank_to_turn(self, w: np.ndarray, v_air: np.ndarray) -> np.ndarray:
        """Roll over one tick for the turn-rate command w (N,) rad/s at airspeed
        v_air (N,) m/s: advances phi to the tick's end and returns the
        coordinated turn's mean rate over the tick, (N,) rad/s (see the module doc)."""
        phi0, lim = self._phi, self._bank_limit
        c = np.minimum(np.maximum(np.arctan(w * v_air / G), -lim), lim)  # the bank command, within the bank limit
        d = phi0 - c
        # the mean turn rate over the tick by the midpoint rule (second order: within 1.7e-3 rad/s of
        # the exact mean for tau = 0.3 s, T = 0.1 s, V >= 20 m/s, over every bank and roll)
        if np.abs(d).max() <= self._band:  # no UAV at the roll-rate limit (most ticks): the exponential alone
            mid, self._phi = c + d * self._decay_mid, c + d * self._decay_T
        else:
            mid, self._phi = self._roll(phi0, c, d)
        turn: np.ndarray = G / v_air * np.tan(mid)
        return turn

    def _roll(self, phi0: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
        """phi at the tick's midpoint and end, (2, N) rad, of dphi/dt = clip((c - phi)
        / tau, -p_max, p_max) from phi0 (N,), d = phi0 - c: towards c at p_max
        until t1, where |c - phi| = tau p_max, then exponentially (see the module doc)."""
        towards, gap, t = -np.sign(d), np.abs(d), self._roll_t
        t1 = np.maximum(gap - self._band, 0.0) / self._p_max  # (N,) s
        linear = phi0 + towards * self._p_max * np.minimum(t, t1)
        settling = c - towards * np.minimum(gap, self._band) * np.exp(-np.maximum(t - t1, 0.0) / self._tau)
        out: np.ndarray = np.where(t <= t1, linear, settling)
        return out

    def bank(self) -> np.ndarray | None:
        """(N,) the bank angles phi, rad (None: the servo airframe does not bank)."""
        return self._phi.copy() if self.bank_to_turn else None

    def diagnostics(self) -> dict[str, int]:
        """MuJoCo warnings raised so far, by name (empty when there were none)."""
        return {mujoco.mjtWarning(k).name: int(w.number) for k, w in enumerate(self.data.warning) if w.number}

    def description(self) -> str:
        """The composed scene as MJCF (with the ``init`` keyframe); made once."""
        if self._xml is None:
            self._xml = self.scene.to_xml()
        return self._xml


def _block_view(arr: np.ndarray, idx: np.ndarray, what: str) -> np.ndarray:
    """The (N, k) view of ``arr`` addressed by ``idx`` (N, k), which must be one
    block per UAV with its k entries consecutive: idx[i, c] = idx[0, 0] + i s + c."""
    n, k = idx.shape
    stride = int(idx[1, 0] - idx[0, 0]) if n > 1 else k
    start = int(idx[0, 0])
    if stride < k or np.any(idx != start + stride * np.arange(n)[:, None] + np.arange(k)):
        raise RuntimeError(f"the composed scene's UAV {what} addresses are not one block per UAV: {idx.tolist()}")
    return arr[start : start + n * stride].reshape(n, stride)[:, :k]
