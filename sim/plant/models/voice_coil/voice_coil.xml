<!--
  Single voice-coil actuator (the rig of the paper's Table V): one slider on a vertical slide
  joint with hard end stops, Coulomb + viscous friction and the Table I coil.
  The moving mass is the nominal 24.55 g; sim.plant sets another one (e.g. the perturbed 52.45 g)
  through MjSpec before compiling. Units: SI. See README.md.
-->
<mujoco model="voice_coil">
  <compiler angle="radian" autolimits="true"/>

  <!-- The timestep is overwritten by sim.plant (tick_s / substeps). -->
  <option timestep="12e-6" integrator="implicitfast" solver="Newton" iterations="50" tolerance="1e-10"
      gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <default>
    <default class="voice_coil">
      <geom type="cylinder" size="0.006 0.005" contype="0" conaffinity="0" group="2" density="0"
          rgba="0.55 0.55 0.6 1"/>
      <!-- Same actuator as in the manipulator: eq. (1) friction, 12 mm stroke with hard stops, and
           constraint softness pushed to the stiffest the timestep allows (see README.md). -->
      <joint type="slide" axis="0 0 1" range="-0.006 0.006" damping="0.16" frictionloss="0.5"
          solreflimit="1e-9 1" solimplimit="0.9999 0.9999 0.001 0.5 2"
          solreffriction="1e-9 1" solimpfriction="0.9999 0.9999 0.001 0.5 2"/>
      <dcmotor motorconst="3.31 3.31" resistance="8.7" inductance="327e-6 0" ctrlrange="-24 24"/>
    </default>
  </default>

  <worldbody>
    <body name="slider" childclass="voice_coil">
      <joint name="slider"/>
      <inertial pos="0 0 0" mass="24.55e-3" diaginertia="1e-6 1e-6 1e-6"/>
      <geom/>
    </body>
  </worldbody>

  <actuator>
    <dcmotor name="coil" class="voice_coil" joint="slider"/>
  </actuator>
</mujoco>
