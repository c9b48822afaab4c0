<!--
  Scene template of the EDL world: the vehicle stack (../vehicle/vehicle.xml) with the parachute
  (../parachute/parachute.xml) packed in the backshell canister, the tether between the backshell bridle
  and the canopy confluence, and a flat ground. edl.world loads this file, replaces the ground by the
  terrain levels, and sets masses, drag, camera and sensors from the scenario.

  Tether (riser + suspension lines, 40 m): a spatial tendon with an upper length limit, i.e. a rope that
  only pulls. Until deployment the canopy is welded to the backshell ("parachute_stowed").
-->
<mujoco model="mars_edl scene">
  <include file="../vehicle/vehicle.xml"/>
  <include file="../parachute/parachute.xml"/>
  <statistic center="0 0 0" extent="20"/>
  <visual>
    <global offwidth="512" offheight="512"/>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
  </visual>
  <worldbody>
    <light name="sun" pos="0 0 100" dir="0.3 0.2 -1" directional="true"/>
    <geom name="ground" type="plane" size="0 0 0.05" pos="0 0 -3" rgba="0.6 0.4 0.3 1"
          contype="1" conaffinity="1"/>
  </worldbody>
  <tendon>
    <spatial name="tether" limited="true" range="0 40" width="0.04" rgba="0.9 0.9 0.9 1">
      <site site="bridle"/>
      <site site="confluence"/>
    </spatial>
  </tendon>
  <equality>
    <weld name="parachute_stowed" body1="parachute" body2="backshell"/>
  </equality>
  <keyframe>
    <key name="hover"
         qpos="0 0 2 1 0 0 0  0 0 0.45 1 0 0 0  0 0 3.3 1 0 0 0  0 0 4.75 1 0 0 0"/>
  </keyframe>
</mujoco>
