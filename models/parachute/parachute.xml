<!--
  Disk-gap-band parachute, MSL-class: nominal diameter D0 = 21.5 m, drag coefficient ~0.6 (applied by
  edl.world from the scenario's [parachute] section, with the wind-relative velocity, at the canopy's
  centre of mass). 45 kg canopy + lines.

  The confluence point (where the tether attaches) coincides with the centre of mass, so neither the tether
  nor the drag produces a torque: the canopy's attitude does not enter the translational dynamics and is
  shown as initialised (axis +z). The canopy geoms start hidden (alpha 0, "packed") and edl.world shows them
  at deployment. No geom collides with anything (a canopy passes through the ground).
  With [vehicle] aero_model = "tables" (the default) edl.truth.world moves the confluence site line_length_m
  ahead of the canopy's centre of pressure (the canopy + lines a pendulum on the riser), gives it the packed
  inertia until line stretch and applies its drag, static moment and damping (docs/world.md).
-->
<mujoco model="mars_parachute">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 -3.711" integrator="implicitfast" density="0" viscosity="0"/>
  <worldbody>
    <body name="parachute" pos="0 0 2.75">
      <freejoint name="parachute_root"/>
      <inertial pos="0 0 0" mass="45" diaginertia="40 40 60"/>
      <geom name="canopy_disk" type="ellipsoid" size="10.75 10.75 3.5" pos="0 0 0" contype="0" conaffinity="0"
            group="1" mass="0" rgba="0.95 0.55 0.2 0"/>
      <geom name="canopy_band" type="cylinder" size="10.9 1.2" pos="0 0 -4.5" contype="0" conaffinity="0"
            group="1" mass="0" rgba="0.95 0.95 0.95 0"/>
      <site name="confluence" pos="0 0 0" size="0.1" group="4"/>
    </body>
  </worldbody>
</mujoco>
