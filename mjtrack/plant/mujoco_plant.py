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

State is read back from MuJoCo's own arrays through index gathers: position
is the body's origin plus its slide qpos, velocity its slide qvel, heading
its yaw qpos. Nothing writes qpos or qvel after the keyframe reset.
"""

from __future__ import annotations

import numpy as np
import mujoco

from ..scene import KEYFRAME, build_scene
from . import PlantState

__all__ = ["MujocoPlant"]


class MujocoPlant:
    """MuJoCo plant for a scenario (see module docstring)."""

    name = "mujoco"

    def __init__(self, scenario):
        self.scenario = scenario
        self.scene = build_scene(scenario)
        self.model = self.scene.model
        self.data = mujoco.MjData(self.model)
        self.T = scenario.timing.sensor_period_s
        self.n_sub = scenario.substeps
        self.v_min, self.v_max = scenario.control.speed_limits_mps
        ix = self.scene.index
        self._q_xy, self._q_yaw = ix.uav_qpos[:, :2], ix.uav_qpos[:, 2]
        self._v_xy = ix.uav_dof[:, :2]
        self._c_xy, self._c_yaw = ix.uav_ctrl[:, :2], ix.uav_ctrl[:, 2]
        self._act_xy = ix.uav_act
        self._origin = ix.uav_origin
        self._t_qxy, self._t_yaw = ix.target_qpos[:2], ix.target_qpos[2]
        self._t_vxy = ix.target_dof[:2]
        self._t_cxy, self._t_cyaw = ix.target_ctrl[:2], ix.target_ctrl[2]

    def reset(self) -> PlantState:
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key(KEYFRAME).id)
        mujoco.mj_forward(self.model, self.data)
        return self.state()

    def state(self) -> PlantState:
        d = self.data
        qpos, qvel = d.qpos, d.qvel
        q = self._origin + qpos[self._q_xy]
        p = qvel[self._v_xy]
        speed = np.sqrt(p[:, 0] ** 2 + p[:, 1] ** 2)
        x = np.concatenate([self.scene.index.target_origin + qpos[self._t_qxy], qvel[self._t_vxy]])
        return PlantState(q, p, speed, qpos[self._q_yaw].copy(), x)

    def step(self, a, w, target_accel) -> PlantState:
        d, T = self.data, self.T
        sp = d.act[self._act_xy]  # velocity set-points, (N, 2)
        s = np.sqrt(sp[:, 0] ** 2 + sp[:, 1] ** 2)
        s_des = np.clip(s + a * T, self.v_min, self.v_max)
        psi = d.qpos[self._q_yaw] + w * T
        p_des = s_des[:, None] * np.stack([np.cos(psi), np.sin(psi)], axis=1)
        d.ctrl[self._c_xy] = (p_des - sp) / T
        d.ctrl[self._c_yaw] = w

        d.ctrl[self._t_cxy] = target_accel
        vt = d.qvel[self._t_vxy]
        if vt @ vt > 1e-6:
            err = np.arctan2(vt[1], vt[0]) - d.qpos[self._t_yaw]
            d.ctrl[self._t_cyaw] = np.arctan2(np.sin(err), np.cos(err)) / T
        mujoco.mj_step(self.model, d, nstep=self.n_sub)
        return self.state()

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far, by name (empty when there were none)."""
        return {mujoco.mjtWarning(k).name: int(w.number) for k, w in enumerate(self.data.warning)
                if w.number}

    def to_xml(self) -> str:
        """The compiled scene as MJCF."""
        return self.scene.to_xml()
