<!-- The vehicle stack above a flat ground (Menagerie-style scene for the model test and quick looks). -->
<mujoco model="mars_edl_vehicle scene">
  <include file="vehicle.xml"/>
  <statistic center="0 0 0" extent="8"/>
  <visual>
    <global offwidth="512" offheight="512"/>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
  </visual>
  <asset>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.55 0.35 0.25"
             rgb2="0.5 0.32 0.22" markrgb="0.7 0.5 0.4" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5"/>
  </asset>
  <worldbody>
    <light pos="0 0 50" dir="0 0 -1" directional="true"/>
    <geom name="ground" type="plane" size="0 0 0.05" pos="0 0 -3" material="groundplane"
          contype="1" conaffinity="1"/>
  </worldbody>
  <keyframe>
    <!-- Stack 5 m above the ground, at rest: vehicle, heatshield, backshell free joints (qpos 7 each). -->
    <key name="hover" qpos="0 0 2 1 0 0 0  0 0 0.45 1 0 0 0  0 0 3.3 1 0 0 0"/>
  </keyframe>
</mujoco>
