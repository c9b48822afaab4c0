<!-- The parachute alone, tethered to a 100 kg test payload above a flat ground (model test scene). -->
<mujoco model="mars_parachute scene">
  <include file="parachute.xml"/>
  <statistic center="0 0 0" extent="30"/>
  <visual>
    <global offwidth="512" offheight="512"/>
  </visual>
  <worldbody>
    <light pos="0 0 80" dir="0 0 -1" directional="true"/>
    <geom name="ground" type="plane" size="0 0 0.05" pos="0 0 -20" contype="1" conaffinity="1"/>
    <body name="payload" pos="0 0 0">
      <freejoint name="payload_root"/>
      <geom name="payload" type="box" size="0.5 0.5 0.5" mass="100" contype="2" conaffinity="1"/>
      <site name="payload_attach" pos="0 0 0.5" size="0.05"/>
    </body>
  </worldbody>
  <tendon>
    <spatial name="tether" limited="true" range="0 40" width="0.03" rgba="0.9 0.9 0.9 1">
      <site site="payload_attach"/>
      <site site="confluence"/>
    </spatial>
  </tendon>
</mujoco>
