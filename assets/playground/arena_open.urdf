<?xml version="1.0"?>
<!-- PlayGround arena, the original U-shaped arena: four 7.5 x 0.2 x 2.8 m walls, open on the +x side.
     The floor is a 30 x 30 x 0.1 m box with its top face at z = 0 (load this body with its
     base at (0, 0, -0.05) and useFixedBase). Friction: floor 1.0 (high, like the original's
     mu 100; the combined friction is the product of both surfaces' values); walls frictionless
     (the robot slides along them);
     restitution 1.0 so that the ball's own 0.6 is the effective bounce. Walls are fixed links of
     the floor body (do not merge them: the floor link gets its own collision filter). -->
<robot name="arena_open">
  <material name="floor"><color rgba="0.78 0.80 0.74 1"/></material>
  <material name="wall"><color rgba="0.62 0.66 0.72 1"/></material>
  <link name="floor">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><geometry><box size="30 30 0.1"/></geometry><material name="floor"/></visual>
    <collision><geometry><box size="30 30 0.1"/></geometry></collision>
    <contact><lateral_friction value="1.0"/><restitution value="1.0"/></contact>
  </link>
  <link name="wall_north_west">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><geometry><box size="7.5 0.2 2.8"/></geometry><material name="wall"/></visual>
    <collision><geometry><box size="7.5 0.2 2.8"/></geometry></collision>
    <contact><lateral_friction value="0.0"/><restitution value="1.0"/></contact>
  </link>
  <joint name="wall_north_west_joint" type="fixed">
    <parent link="floor"/><child link="wall_north_west"/><origin xyz="-2 5.7 1.45"/>
  </joint>
  <link name="wall_south_west">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><geometry><box size="7.5 0.2 2.8"/></geometry><material name="wall"/></visual>
    <collision><geometry><box size="7.5 0.2 2.8"/></geometry></collision>
    <contact><lateral_friction value="0.0"/><restitution value="1.0"/></contact>
  </link>
  <joint name="wall_south_west_joint" type="fixed">
    <parent link="floor"/><child link="wall_south_west"/><origin xyz="-2 -5.7 1.45"/>
  </joint>
  <link name="wall_west_north">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><geometry><box size="0.2 7.5 2.8"/></geometry><material name="wall"/></visual>
    <collision><geometry><box size="0.2 7.5 2.8"/></geometry></collision>
    <contact><lateral_friction value="0.0"/><restitution value="1.0"/></contact>
  </link>
  <joint name="wall_west_north_joint" type="fixed">
    <parent link="floor"/><child link="wall_west_north"/><origin xyz="-5.7 2 1.45"/>
  </joint>
  <link name="wall_west_south">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><geometry><box size="0.2 7.5 2.8"/></geometry><material name="wall"/></visual>
    <collision><geometry><box size="0.2 7.5 2.8"/></geometry></collision>
    <contact><lateral_friction value="0.0"/><restitution value="1.0"/></contact>
  </link>
  <joint name="wall_west_south_joint" type="fixed">
    <parent link="floor"/><child link="wall_west_south"/><origin xyz="-5.7 -2 1.45"/>
  </joint>
</robot>
