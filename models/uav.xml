<!--
  Small fixed-wing UAV at constant altitude (ScanEagle-class proportions:
  3.1 m span, 1.6 m length, 18 kg).

  Degrees of freedom: slide `x`, slide `y` (world axes) and hinge `yaw`.
  There is no vertical joint, so altitude is constant by construction.

  Actuators (all joint transmissions, so cost stays linear in the number of
  UAVs; a site transmission along the body axis was measured O(N^2)):
    vel_x, vel_y  velocity-vector autopilot. dyntype="integrator": the control
                  is the planar acceleration command u = (u_x, u_y) of the
                  paper's Eq. (11); the actuator state `act` integrates it into
                  a velocity set-point, and the force
                      F = (kv + c) act - kv qvel
                  drives the airframe towards that set-point with time
                  constant m / kv while feed-forwarding the drag c act.
                  The lateral part of this servo is what suppresses side-slip.
    yaw_rate      turn-rate servo on the yaw hinge: torque kv_yaw (w - yawdot),
                  control range [-w_max, w_max].
  Gains, mass, drag and ranges here are placeholders; mjtrack.scene sets them
  from the scenario's [mujoco] and [control] sections.
-->
<mujoco model="uav">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="uav">
      <joint limited="false" armature="0" damping="0"/>
      <geom contype="0" conaffinity="0" group="2" density="0"/>
      <default class="airframe">
        <geom group="2" rgba="0.85 0.87 0.9 1"/>
      </default>
      <default class="marker">
        <!-- Visual only: no mass, no collisions, drawn in group 1 so that an
             airframe a few metres long stays visible on a kilometre-wide scene. -->
        <geom group="1" mass="0" rgba="0.1 0.5 0.9 0.9"/>
      </default>
      <default class="slide_servo">
        <general dyntype="integrator" gaintype="fixed" biastype="affine"
                 gainprm="900" biasprm="0 0 -900" actearly="true"
                 ctrllimited="true" ctrlrange="-10.3 10.3"
                 forcelimited="true" forcerange="-300 300"/>
      </default>
      <default class="yaw_servo">
        <velocity kv="10" ctrllimited="true" ctrlrange="-0.3 0.3"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="airframe" childclass="uav" pos="0 0 100">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="18" diaginertia="3.2 1.4 4.4"/>
      <geom name="fuselage" class="airframe" type="capsule" fromto="-0.75 0 0 0.8 0 0" size="0.1"/>
      <geom name="wing" class="airframe" type="box" pos="0.1 0 0.05" size="0.18 1.55 0.015"/>
      <geom name="tailplane" class="airframe" type="box" pos="-0.7 0 0.05" size="0.1 0.45 0.01"/>
      <geom name="fin" class="airframe" type="box" pos="-0.7 0 0.22" size="0.1 0.01 0.18"/>
      <geom name="marker_body" class="marker" type="ellipsoid" size="9 2.5 1.2"/>
      <geom name="marker_wing" class="marker" type="box" pos="-1 0 0" size="2.5 9 0.4"/>
      <site name="imu" pos="0 0 0" size="0.05" group="3"/>
    </body>
  </worldbody>

  <actuator>
    <general name="vel_x" class="slide_servo" joint="x"/>
    <general name="vel_y" class="slide_servo" joint="y"/>
    <velocity name="yaw_rate" class="yaw_servo" joint="yaw"/>
  </actuator>
</mujoco>
