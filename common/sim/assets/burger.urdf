<?xml version="1.0"?>
<!--
  A TurtleBot3-Burger-like differential-drive robot, owned by this project (drawn from the
  published dimensions, not copied from ROBOTIS' meshes).

  Frame: base_link sits on the floor (z = 0) at the midpoint of the wheel axle, x forward.
  Footprint 138 mm (x) x 178 mm (y, across the wheels); wheels r = 0.033 m, 0.160 m apart.
  The only collision shape is the circumscribed disc the planner and the spec use
  (common.spec.ROBOT_RADIUS_M = 0.105 m), so collision does not depend on the heading.
  The camera link marks the default camera_height_m (0.17 m); the env renders from
  sim.camera_height_m, so a non-default height moves the eye, not this marker.
  The robot is moved kinematically (see common/sim/robot.py): masses are nominal.
-->
<robot name="burger">
  <material name="dark"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="plate"><color rgba="0.25 0.27 0.30 1"/></material>
  <material name="tyre"><color rgba="0.05 0.05 0.05 1"/></material>
  <material name="lens"><color rgba="0.1 0.2 0.6 1"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0"/>  <!-- at the link frame, so PyBullet's base frame is base_link -->
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
    <visual>
      <origin xyz="-0.032 0 0.095"/>
      <geometry><box size="0.138 0.140 0.150"/></geometry>
      <material name="plate"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.10"/>
      <geometry><cylinder radius="0.105" length="0.18"/></geometry>
    </collision>
  </link>

  <link name="wheel_left">
    <inertial><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
    <visual>
      <origin rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.033" length="0.018"/></geometry>
      <material name="tyre"/>
    </visual>
  </link>
  <joint name="wheel_left_joint" type="fixed">
    <parent link="base_link"/><child link="wheel_left"/>
    <origin xyz="0 0.080 0.033"/>
  </joint>

  <link name="wheel_right">
    <inertial><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
    <visual>
      <origin rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.033" length="0.018"/></geometry>
      <material name="tyre"/>
    </visual>
  </link>
  <joint name="wheel_right_joint" type="fixed">
    <parent link="base_link"/><child link="wheel_right"/>
    <origin xyz="0 -0.080 0.033"/>
  </joint>

  <link name="caster">
    <inertial><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
    <visual>
      <geometry><sphere radius="0.008"/></geometry>
      <material name="dark"/>
    </visual>
  </link>
  <joint name="caster_joint" type="fixed">
    <parent link="base_link"/><child link="caster"/>
    <origin xyz="-0.081 0 0.008"/>
  </joint>

  <link name="lidar">
    <inertial><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
    <visual>
      <geometry><cylinder radius="0.035" length="0.035"/></geometry>
      <material name="dark"/>
    </visual>
  </link>
  <joint name="lidar_joint" type="fixed">
    <parent link="base_link"/><child link="lidar"/>
    <origin xyz="-0.032 0 0.188"/>
  </joint>

  <link name="camera">
    <inertial><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
    <visual>
      <geometry><box size="0.010 0.030 0.015"/></geometry>
      <material name="lens"/>
    </visual>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="base_link"/><child link="camera"/>
    <origin xyz="0.042 0 0.170"/>
  </joint>
</robot>
