<!--
  Ground target: a 4x4 utility vehicle (4.5 m x 2 m, 1500 kg) on the ground
  plane. Slide `x`, slide `y` and hinge `yaw`.

  The target's motion model is the discrete constant-velocity model
  x(k+1) = A x(k) + B w(k) with a random acceleration w(k) held over each
  sensor period. The actuators realise it: acc_x/acc_y are integrator
  velocity servos whose control is the acceleration w(k) (drawn from the
  simulation's generator), exactly as for the UAV's vel_x/vel_y. yaw_rate
  turns the body to face its velocity (cosmetic: the motion model has no
  heading). Gains are set by mjtrack.scene from the scenario.
-->
<mujoco model="target">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="target">
      <joint limited="false" armature="0" damping="0"/>
      <geom contype="0" conaffinity="0" group="2" density="0"/>
      <default class="panel">
        <geom group="2" rgba="0.75 0.2 0.15 1"/>
      </default>
      <default class="wheel">
        <geom group="2" type="cylinder" size="0.4 0.15" euler="1.5708 0 0" rgba="0.1 0.1 0.1 1"/>
      </default>
      <default class="marker">
        <geom group="1" mass="0" rgba="0.9 0.15 0.1 0.9"/>
      </default>
      <default class="slide_servo">
        <general dyntype="integrator" gaintype="fixed" biastype="affine"
                 gainprm="30000" biasprm="0 0 -30000" actearly="true"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="chassis" childclass="target" pos="0 0 0.9">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="1500" diaginertia="600 2600 2900"/>
      <geom name="hull" class="panel" type="box" size="2.25 1.0 0.45"/>
      <geom name="cabin" class="panel" type="box" pos="-0.3 0 0.7" size="1.1 0.9 0.3" rgba="0.3 0.35 0.4 1"/>
      <geom name="wheel_fl" class="wheel" pos="1.4 1.05 -0.5"/>
      <geom name="wheel_fr" class="wheel" pos="1.4 -1.05 -0.5"/>
      <geom name="wheel_rl" class="wheel" pos="-1.4 1.05 -0.5"/>
      <geom name="wheel_rr" class="wheel" pos="-1.4 -1.05 -0.5"/>
      <camera name="follow" mode="trackcom" pos="0 -700 900" xyaxes="1 0 0 0 0.79 0.61"/>
      <geom name="marker" class="marker" type="cylinder" size="10 0.3" pos="0 0 -0.8"/>
    </body>
  </worldbody>

  <actuator>
    <general name="acc_x" class="slide_servo" joint="x"/>
    <general name="acc_y" class="slide_servo" joint="y"/>
    <velocity name="yaw_rate" joint="yaw" kv="3000"/>
  </actuator>
</mujoco>
