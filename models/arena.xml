<!--
  Arena: a 10 km x 10 km ground plane with a 100 m grid, sky, one directional
  light and three named cameras. No gravity and no contacts: vehicles are held
  at constant altitude by their joint structure, and nothing collides.
-->
<mujoco model="arena">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" gravity="0 0 0">
    <flag contact="disable"/>
  </option>
  <statistic center="600 400 0" extent="1200"/>
  <visual>
    <global offwidth="1920" offheight="1080" azimuth="-90" elevation="-60"/>
    <map znear="0.5" zfar="40000"/>
    <quality shadowsize="4096"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.45 0.62 0.85" rgb2="0.9 0.93 0.97" width="512" height="512"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.42 0.52 0.36" rgb2="0.46 0.56 0.40"
             mark="edge" markrgb="0.3 0.36 0.27" width="512" height="512"/>
    <material name="ground" texture="grid" texrepeat="100 100" reflectance="0"/>
  </asset>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 5000" dir="0.3 0.2 -1" diffuse="0.7 0.7 0.7" castshadow="false"/>
    <geom name="ground" type="plane" size="5000 5000 1" material="ground" contype="0" conaffinity="0"/>
    <camera name="overview" mode="fixed" pos="600 -900 1400" xyaxes="1 0 0 0 0.7 0.7"/>
    <camera name="topdown" mode="fixed" pos="600 400 2500" xyaxes="1 0 0 0 1 0"/>
  </worldbody>
</mujoco>
