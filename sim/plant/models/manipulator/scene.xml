<mujoco model="orientation_manipulator_3pss scene">
  <include file="manipulator.xml"/>

  <statistic center="0 0 -0.02" extent="0.12"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="120" elevation="-20"/>
  </visual>

  <worldbody>
    <light pos="0 0 0.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0.2 0.2 0.01" pos="0 0 -0.06" contype="0" conaffinity="0"
        rgba="0.85 0.85 0.85 1"/>
  </worldbody>
</mujoco>
