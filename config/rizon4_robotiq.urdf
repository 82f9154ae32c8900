<?xml version="1.0"?>
<!--
  Flexiv Rizon 4 (7 DoF) with a Robotiq 2F-85 tool centre point: the validator's default robot.
  Kinematics from flexivrobotics/flexiv_description config/Rizon4/*.yaml (docs/validator.md, Kinematics):
  joint origins and axes as published; limits are the HARD limits (the validator adds its own
  joint_limit_margin, 0.1 rad by default, which is about the soft-limit band); velocities in rad/s.
  The fixed flange->tcp joint puts the TCP 0.2 m along the flange z axis (fingertips of a
  2F-85 plus an adapter); the validator's tip_offset parameter adjusts it without editing this.
  Inertials are minimal placeholders so that kinematics libraries load the model; do not use
  this file for dynamics.
-->
<robot name="rizon4_robotiq">
  <link name="base_link">
    <inertial><origin xyz="0 0 0.05"/><mass value="3.7"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="link1">
    <inertial><origin xyz="0 0 0.1"/><mass value="3.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="link2">
    <inertial><origin xyz="0 0 0.1"/><mass value="2.5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="link3">
    <inertial><origin xyz="0 0 0.1"/><mass value="2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="link4">
    <inertial><origin xyz="0 0 0.1"/><mass value="2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="link5">
    <inertial><origin xyz="0 0 0.1"/><mass value="1.5"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/></inertial>
  </link>
  <link name="link6">
    <inertial><origin xyz="0 0 0.05"/><mass value="1.5"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/></inertial>
  </link>
  <link name="link7">
    <inertial><origin xyz="0 0 0.04"/><mass value="0.5"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
  </link>
  <link name="flange"/>
  <link name="tcp">
    <!-- Robotiq 2F-85 and adapter, about 0.9 kg, lumped at the fingers' base. -->
    <inertial><origin xyz="0 0 -0.12"/><mass value="0.9"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/></inertial>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.155" rpy="0 0 -3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="-2.8798" upper="2.8798" velocity="2.0944" effort="123"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0.03 0.21" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.3562" upper="2.3562" velocity="2.0944" effort="123"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0 0.035 0.205" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0543" upper="3.0543" velocity="2.4435" effort="64"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="-0.02 -0.03 0.19" rpy="0 0 -3.141592653589793"/><axis xyz="0 1 0"/>
    <limit lower="-1.9548" upper="2.7751" velocity="2.4435" effort="64"/>
  </joint>
  <joint name="joint5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="-0.02 0.025 0.195" rpy="0 0 -3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="-3.0543" upper="3.0543" velocity="4.8869" effort="39"/>
  </joint>
  <joint name="joint6" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0 0.03 0.19" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.4835" upper="4.6251" velocity="4.8869" effort="39"/>
  </joint>
  <joint name="joint7" type="revolute">
    <parent link="link6"/><child link="link7"/>
    <origin xyz="-0.015 0.073 0.11" rpy="0 -1.5707963267948966 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0543" upper="3.0543" velocity="4.8869" effort="39"/>
  </joint>
  <joint name="flange_joint" type="fixed">
    <parent link="link7"/><child link="flange"/>
    <origin xyz="0 0 0.081" rpy="0 0 -3.141592653589793"/>
  </joint>
  <joint name="tcp_joint" type="fixed">
    <parent link="flange"/><child link="tcp"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
  </joint>
</robot>
