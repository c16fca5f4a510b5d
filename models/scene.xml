<!-- A viewable scene with one UAV and the target, e.g. for
     `python -m mujoco.viewer --mjcf=models/scene.xml`. Simulations compose
     N UAVs in code (mjtrack.scene) with the same prefixes. -->
<mujoco model="mjtrack scene">
  <include file="arena.xml"/>
  <asset>
    <model name="uav" file="uav.xml"/>
    <model name="target" file="target.xml"/>
  </asset>
  <worldbody>
    <frame pos="200 200 0">
      <attach model="uav" body="airframe" prefix="uav0/"/>
    </frame>
    <frame pos="600 600 0">
      <attach model="target" body="chassis" prefix="target/"/>
    </frame>
  </worldbody>
</mujoco>
