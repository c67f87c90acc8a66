<?xml version="1.0"?>
<!-- PlayGround ball: solid sphere r 0.127 m, 0.15 kg (I = 2/5 m r^2), restitution 0.6.
     The env colours it red (goal) or blue. -->
<robot name="ball">
  <link name="ball">
    <inertial>
      <mass value="0.15"/>
      <inertia ixx="0.00096774" ixy="0" ixz="0" iyy="0.00096774" iyz="0" izz="0.00096774"/>
    </inertial>
    <visual><geometry><sphere radius="0.127"/></geometry><material name="red"><color rgba="0.85 0.05 0.05 1"/></material></visual>
    <collision><geometry><sphere radius="0.127"/></geometry></collision>
    <contact>
      <lateral_friction value="0.6"/>
      <rolling_friction value="0.0"/>
      <spinning_friction value="0.0"/>
      <restitution value="0.6"/>
    </contact>
  </link>
</robot>
