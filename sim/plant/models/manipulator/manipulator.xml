<!--
  3P-S-S/S parallel orientation manipulator driven by three voice-coil actuators.
  Geometry, parameters and the constraint-softness choices are documented in README.md.
  Units: SI (m, kg, s, N, V, A).
-->
<mujoco model="orientation_manipulator_3pss">
  <compiler angle="radian" autolimits="true"/>

  <!-- The timestep is overwritten by sim.plant (tick_s / substeps); 12 us is 48 us / 4. -->
  <option timestep="12e-6" integrator="implicitfast" solver="Newton" iterations="50" tolerance="1e-10"
      gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <default>
    <default class="manipulator">
      <!-- Visual geometry only: masses and inertias come from the explicit <inertial> elements. -->
      <geom contype="0" conaffinity="0" group="2" density="0"/>
      <!-- MuJoCo's soft defaults let the end stops be overrun by millimetres and the Coulomb friction
           creep below its threshold; a time constant below 2*timestep is clamped to 2*timestep, so
           "1e-9" means "as stiff as the timestep allows". -->
      <joint solreflimit="1e-9 1" solimplimit="0.9999 0.9999 0.001 0.5 2"
          solreffriction="1e-9 1" solimpfriction="0.9999 0.9999 0.001 0.5 2"/>
      <equality solref="1e-9 1" solimp="0.9999 0.9999 0.001 0.5 2"/>
      <default class="voice_coil">
        <!-- Eq. (1) of the paper: Coulomb 0.5 N (frictionloss) + viscous 0.16 N s/m (damping).
             Stroke 12 mm, hard end stops at +-6 mm around the stroke centre. -->
        <joint type="slide" axis="0 0 1" range="-0.006 0.006" damping="0.16" frictionloss="0.5"/>
        <!-- Table I: motor constant 3.31 N/A (= back-EMF constant 3.31 V s/m), 8.7 ohm, 327 uH.
             The voltage is clamped to the H-bridge supply; sim.plant overwrites the range. -->
        <dcmotor motorconst="3.31 3.31" resistance="8.7" inductance="327e-6 0" ctrlrange="-24 24"/>
        <geom type="cylinder" size="0.006 0.005" rgba="0.55 0.55 0.6 1"/>
      </default>
      <default class="link">
        <!-- Lower spherical joint as two hinges (a universal joint): the link's spin about its own
             axis is an idle DOF of an S-S link, and dropping it removes a DOF with 1e-8 kg m^2
             inertia (README.md). The upper spherical joint is the equality connect. -->
        <joint type="hinge"/>
        <geom type="capsule" size="0.0015" fromto="0 0 0 0 0 0.048" rgba="0.8 0.6 0.2 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- Platform: central spherical joint at the origin, legs attached on a 20 mm radius at
         90, 210 and 330 deg. Table II: 58.46 g (with a 50 g payload), principal moments
         4.35e-6 (about the platform normal z) and 4.64e-6 kg m^2. -->
    <body name="platform" childclass="manipulator">
      <joint name="platform_ball" type="ball"/>
      <inertial pos="0 0 0" mass="58.46e-3" diaginertia="4.64e-6 4.64e-6 4.35e-6"/>
      <geom type="cylinder" size="0.024 0.002" rgba="0.3 0.4 0.7 1"/>
      <site name="platform_a" pos="0.0000000000 0.0200000000 0"/>
      <site name="platform_b" pos="-0.0173205081 -0.0100000000 0"/>
      <site name="platform_c" pos="0.0173205081 -0.0100000000 0"/>
    </body>

    <!-- Actuators: vertical slide axes on a 36.77 mm circle; the slider body origin is the centre
         of the lower spherical joint, 36.77 mm below the platform plane at stroke centre. Each link
         (48 mm) leans 40 deg from vertical in the tangential direction. Table II: actuator moving
         mass 31.96 g; link 3.94 g, principal moments 1.09e-8 (axial) and 7.58e-7 kg m^2. -->
    <body name="slider_a" childclass="voice_coil" pos="-0.0308538053 0.0200000000 -0.0367701333">
      <joint name="slider_a"/>
      <inertial pos="0 0 0" mass="31.96e-3" diaginertia="1e-6 1e-6 1e-6"/>
      <geom/>
      <body name="link_a" childclass="link" zaxis="0.6427876097 0 0.7660444431">
        <joint name="link_a_x" axis="1 0 0"/>
        <joint name="link_a_y" axis="0 1 0"/>
        <inertial pos="0 0 0.024" mass="3.94e-3" diaginertia="7.58e-7 7.58e-7 1.09e-8"/>
        <geom/>
        <site name="link_a_tip" pos="0 0 0.048"/>
      </body>
    </body>
    <body name="slider_b" childclass="voice_coil" pos="-0.0018936054 -0.0367201792 -0.0367701333">
      <joint name="slider_b"/>
      <inertial pos="0 0 0" mass="31.96e-3" diaginertia="1e-6 1e-6 1e-6"/>
      <geom/>
      <body name="link_b" childclass="link" zaxis="-0.3213938048 0.5566703992 0.7660444431">
        <joint name="link_b_x" axis="1 0 0"/>
        <joint name="link_b_y" axis="0 1 0"/>
        <inertial pos="0 0 0.024" mass="3.94e-3" diaginertia="7.58e-7 7.58e-7 1.09e-8"/>
        <geom/>
        <site name="link_b_tip" pos="0 0 0.048"/>
      </body>
    </body>
    <body name="slider_c" childclass="voice_coil" pos="0.0327474107 0.0167201792 -0.0367701333">
      <joint name="slider_c"/>
      <inertial pos="0 0 0" mass="31.96e-3" diaginertia="1e-6 1e-6 1e-6"/>
      <geom/>
      <body name="link_c" childclass="link" zaxis="-0.3213938048 -0.5566703992 0.7660444431">
        <joint name="link_c_x" axis="1 0 0"/>
        <joint name="link_c_y" axis="0 1 0"/>
        <inertial pos="0 0 0.024" mass="3.94e-3" diaginertia="7.58e-7 7.58e-7 1.09e-8"/>
        <geom/>
        <site name="link_c_tip" pos="0 0 0.048"/>
      </body>
    </body>
  </worldbody>

  <!-- Upper spherical joints: close each leg's loop at the platform. -->
  <equality>
    <connect name="loop_a" class="manipulator" site1="link_a_tip" site2="platform_a"/>
    <connect name="loop_b" class="manipulator" site1="link_b_tip" site2="platform_b"/>
    <connect name="loop_c" class="manipulator" site1="link_c_tip" site2="platform_c"/>
  </equality>

  <actuator>
    <dcmotor name="coil_a" class="voice_coil" joint="slider_a"/>
    <dcmotor name="coil_b" class="voice_coil" joint="slider_b"/>
    <dcmotor name="coil_c" class="voice_coil" joint="slider_c"/>
  </actuator>
</mujoco>
