<?xml version="1.0"?>
<!-- Pioneer 2DX-like differential-drive robot for the PlayGround env.
     Numbers from shared/spec/playground.md (SocialBot's pioneer2dx model):
     chassis box 0.445 x 0.277 x 0.17 m, 5.67 kg, centre 0.16 m above the ground;
     two driven wheels r 0.11 m, width 0.05 m, 1.5 kg, at x = +0.1, y = +-0.17, axle 0.11 m
     above the ground; a frictionless caster sphere r 0.04 at x = -0.2 (part of the chassis
     body, so the total mass is 8.67 kg); wheel torque limit 1 N m; a forward camera at
     (0.25, 0, 0.20) in the chassis frame (the env renders it with a 120 deg FOV).
     The base link frame is the chassis centre: x forward, y left, z up.
     Mass distribution (a modelling choice, not in the spec): of the chassis' 5.67 kg, 4.5 kg
     (batteries, drive motors and gearboxes) sit in a block on the bottom plate and 1.17 kg
     (body shell, electronics) fill the box, so the robot's centre of mass is 0.11 m above
     the ground, at axle height; a uniform 5.67 kg box would put it at 0.143 m, high enough
     for the robot to roll over in hard turns (see bullet_envs/playground/robot.py). -->
<robot name="pioneer2dx">
  <material name="chassis_orange"><color rgba="0.90 0.55 0.10 1"/></material>
  <material name="tyre_black"><color rgba="0.08 0.08 0.08 1"/></material>
  <material name="caster_grey"><color rgba="0.55 0.55 0.55 1"/></material>
  <material name="camera_black"><color rgba="0.15 0.15 0.2 1"/></material>

  <link name="chassis">
    <!-- body shell and electronics: 1.17 kg spread over the box, I = m (b^2 + c^2) / 12;
         the rest of the chassis mass is the merged "drive_and_batteries" link below -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.17"/>
      <inertia ixx="0.010299" ixy="0" ixz="0" iyy="0.022125" iyz="0" izz="0.026789"/>
    </inertial>
    <visual>
      <geometry><box size="0.445 0.277 0.17"/></geometry>
      <material name="chassis_orange"/>
    </visual>
    <collision>
      <geometry><box size="0.445 0.277 0.17"/></geometry>
    </collision>
    <!-- caster: sphere centre 0.04 above the ground (0.16 - 0.12) -->
    <visual>
      <origin xyz="-0.2 0 -0.12"/>
      <geometry><sphere radius="0.04"/></geometry>
      <material name="caster_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.2 0 -0.12"/>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
    <!-- wheel guards: frictionless boxes around the tyres (0.22 x 0.05 x 0.18 m, 2 cm above
         the ground). The wheels' own sphere colliders touch only the floor (the env sets
         collision filters), so walls, balls and objects meet the robot's real outline and
         never a wheel sphere's side, which would stick out 8.5 cm beyond the tyre and let
         the robot climb walls or lean on them. -->
    <collision>
      <origin xyz="0.1 0.17 -0.05"/>
      <geometry><box size="0.22 0.05 0.18"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.1 -0.17 -0.05"/>
      <geometry><box size="0.22 0.05 0.18"/></geometry>
    </collision>
    <!-- camera housing (visual only, so the overview video shows where the camera is) -->
    <visual>
      <origin xyz="0.235 0 0.20"/>
      <geometry><box size="0.03 0.06 0.04"/></geometry>
      <material name="camera_black"/>
    </visual>
    <!-- the chassis and caster are frictionless (the caster must be); the wheels grip:
         PyBullet multiplies the two surfaces' coefficients, so wheel 1.2 x floor 1.0 = 1.2.
         The original's mu 100 means "no slip"; 1.2 keeps the wheels from slipping in every
         arc the velocity controller drives at moderate speed, and keeps the grip limit
         (about 0.94 g sideways) below the lateral acceleration that tips the robot over
         (about 1.2 g), so in a too-hard turn it skids instead of rolling over. With 2.0 it
         rolled over. -->
    <contact>
      <lateral_friction value="0.0"/>
      <rolling_friction value="0.0"/>
      <spinning_friction value="0.0"/>
    </contact>
  </link>

  <link name="left_wheel">
    <inertial>
      <mass value="1.5"/>
      <!-- solid cylinder along y: Iyy = m r^2 / 2, Ixx = Izz = m (3 r^2 + h^2) / 12 -->
      <inertia ixx="0.004850" ixy="0" ixz="0" iyy="0.009075" iyz="0" izz="0.004850"/>
    </inertial>
    <visual>
      <origin rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.11" length="0.05"/></geometry>
      <material name="tyre_black"/>
    </visual>
    <!-- collision: a sphere of the wheel radius, colliding with the floor only. On flat
         ground it touches at the same single point as the tyre, but sphere contacts are
         analytic and smooth, whereas Bullet's cylinder-box contacts jitter and make the
         robot veer (measured). -->
    <collision>
      <geometry><sphere radius="0.11"/></geometry>
    </collision>
    <contact>
      <lateral_friction value="1.2"/>
      <rolling_friction value="0.0"/>
      <spinning_friction value="0.0"/>
    </contact>
  </link>

  <link name="right_wheel">
    <inertial>
      <mass value="1.5"/>
      <inertia ixx="0.004850" ixy="0" ixz="0" iyy="0.009075" iyz="0" izz="0.004850"/>
    </inertial>
    <visual>
      <origin rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.11" length="0.05"/></geometry>
      <material name="tyre_black"/>
    </visual>
    <!-- collision: a sphere of the wheel radius, colliding with the floor only. On flat
         ground it touches at the same single point as the tyre, but sphere contacts are
         analytic and smooth, whereas Bullet's cylinder-box contacts jitter and make the
         robot veer (measured). -->
    <collision>
      <geometry><sphere radius="0.11"/></geometry>
    </collision>
    <contact>
      <lateral_friction value="1.2"/>
      <rolling_friction value="0.0"/>
      <spinning_friction value="0.0"/>
    </contact>
  </link>

  <!-- batteries, drive motors and gearboxes: 4.5 kg, a solid 0.40 x 0.25 x 0.05 m slab on
       the chassis' bottom deck (centre 0.06 m below the box centre, bottom face flush with
       the box's). No geometry of its own (the chassis box collides and shows). Merged into
       the chassis at load time (URDF_MERGE_FIXED_LINKS): the chassis body then has 5.67 kg
       with its centre of mass 0.0476 m below the box centre. -->
  <link name="drive_and_batteries">
    <inertial>
      <mass value="4.5"/>
      <inertia ixx="0.024375" ixy="0" ixz="0" iyy="0.060938" iyz="0" izz="0.083438"/>
    </inertial>
  </link>
  <joint name="drive_and_batteries_joint" type="fixed">
    <parent link="chassis"/>
    <child link="drive_and_batteries"/>
    <origin xyz="0 0 -0.06"/>
  </joint>

  <!-- camera mount: optical axis along the chassis +x, image up = chassis +z. The env reads
       this joint's origin and renders a 120 deg (horizontal) field of view from it. The link
       is merged into the chassis at load time (URDF_MERGE_FIXED_LINKS), so it costs no
       simulation work and adds no mass. -->
  <link name="camera_link">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="chassis"/>
    <child link="camera_link"/>
    <origin xyz="0.25 0 0.20"/>
  </joint>

  <!-- positive joint velocity (about +y) rolls the wheel forward (+x) -->
  <joint name="left_wheel_joint" type="continuous">
    <parent link="chassis"/>
    <child link="left_wheel"/>
    <origin xyz="0.1 0.17 -0.05"/>
    <axis xyz="0 1 0"/>
    <limit effort="1.0" velocity="100.0"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>

  <joint name="right_wheel_joint" type="continuous">
    <parent link="chassis"/>
    <child link="right_wheel"/>
    <origin xyz="0.1 -0.17 -0.05"/>
    <axis xyz="0 1 0"/>
    <limit effort="1.0" velocity="100.0"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
</robot>
