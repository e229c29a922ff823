<?xml version="1.0"?>
<!--
  lapctl laparoscope arm: the eight-joint arm of Yu et al. (2022), Fig. 1b.

  World frame: z up; the tissue surface is the plane z = 0; the trocar (remote
  centre of motion, RCM) lies at (0, 0, 0.15) m with the shipped set-up values.

  Passive set-up joints (locked during surgery at LaparoscopeArm.setup_joint_values):
    joint1  prismatic z   column lift          [0.00, 0.50] m   set-up 0.30 m
    joint2  revolute  z   shoulder yaw         [-1.57, 1.57] rad set-up 0
    joint3  prismatic x   horizontal boom      [0.20, 0.70] m   set-up 0.45 m
    joint4  revolute  z   wrist yaw            [-3.14, 3.14] rad set-up 0
  Active joints (the RCM is held mechanically: the axes of joint5 and joint6
  intersect at the trocar, modelled here by placing both joint origins on it):
    joint5  revolute  x   scope tilt about the RCM   [-1.05, 1.05] rad (+-60 deg)
    joint6  revolute  y'  scope pitch about the RCM  [-1.05, 1.05] rad (+-60 deg)
    joint7  revolute  z'' roll about the scope axis  [-3.05, 3.05] rad
    joint8  prismatic z'' insertion, RCM to tip      [0.02, 0.20] m
  The scope is a 0-degree, 10 mm, 330 mm rigid laparoscope. Link camera_optical
  sits at the scope tip in the OpenCV optical convention (z along the view, x
  right, y down). At home it looks straight down (world -z).
  Masses and inertias are those of solid boxes/cylinders of the drawn size.
-->
<robot name="lapctl_laparoscope_arm">
  <material name="grey"><color rgba="0.55 0.57 0.6 1"/></material>
  <material name="dark"><color rgba="0.15 0.15 0.17 1"/></material>
  <material name="steel"><color rgba="0.78 0.8 0.82 1"/></material>

  <link name="base_link">
    <inertial><origin xyz="-0.45 0 -0.375"/><mass value="20.0"/>
      <inertia ixx="0.154" ixy="0" ixz="0" iyy="0.154" iyz="0" izz="0.3"/></inertial>
    <visual><origin xyz="-0.45 0 -0.375"/><geometry><box size="0.3 0.3 0.05"/></geometry><material name="dark"/></visual>
  </link>

  <joint name="joint1" type="prismatic">
    <parent link="base_link"/><child link="column_link"/>
    <origin xyz="-0.45 0 -0.35" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.5" effort="500" velocity="0.05"/>
  </joint>
  <link name="column_link">
    <inertial><origin xyz="0 0 0.15"/><mass value="8.0"/>
      <inertia ixx="0.0645" ixy="0" ixz="0" iyy="0.0645" iyz="0" izz="0.009"/></inertial>
    <visual><origin xyz="0 0 0.15"/><geometry><cylinder radius="0.05" length="0.3"/></geometry><material name="grey"/></visual>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="column_link"/><child link="shoulder_link"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.57" upper="1.57" effort="200" velocity="0.5"/>
  </joint>
  <link name="shoulder_link">
    <inertial><origin xyz="0 0 0.03"/><mass value="2.0"/>
      <inertia ixx="0.0018" ixy="0" ixz="0" iyy="0.0018" iyz="0" izz="0.0025"/></inertial>
    <visual><origin xyz="0 0 0.03"/><geometry><cylinder radius="0.05" length="0.06"/></geometry><material name="grey"/></visual>
  </link>

  <joint name="joint3" type="prismatic">
    <parent link="shoulder_link"/><child link="boom_link"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0.2" upper="0.7" effort="300" velocity="0.05"/>
  </joint>
  <link name="boom_link">
    <inertial><origin xyz="-0.2 0 0"/><mass value="3.0"/>
      <inertia ixx="0.0013" ixy="0" ixz="0" iyy="0.0406" iyz="0" izz="0.0406"/></inertial>
    <visual><origin xyz="-0.2 0 0"/><geometry><box size="0.4 0.05 0.05"/></geometry><material name="grey"/></visual>
  </link>

  <joint name="joint4" type="revolute">
    <parent link="boom_link"/><child link="wrist_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="100" velocity="0.5"/>
  </joint>
  <link name="wrist_link">
    <inertial><origin xyz="0 0 -0.03"/><mass value="1.0"/>
      <inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0002"/></inertial>
    <visual><origin xyz="0 0 -0.03"/><geometry><box size="0.04 0.04 0.06"/></geometry><material name="grey"/></visual>
  </link>

  <!-- RCM mechanism: joint5 and joint6 pivot about the trocar, 0.16 m below the wrist. -->
  <joint name="joint5" type="revolute">
    <parent link="wrist_link"/><child link="rcm_tilt_link"/>
    <origin xyz="0 0 -0.16" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.05" upper="1.05" effort="20" velocity="1.0"/>
  </joint>
  <link name="rcm_tilt_link">
    <inertial><mass value="0.1"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
  </link>

  <joint name="joint6" type="revolute">
    <parent link="rcm_tilt_link"/><child link="rcm_pitch_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.05" upper="1.05" effort="20" velocity="1.0"/>
  </joint>
  <link name="rcm_pitch_link">
    <inertial><mass value="0.1"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
  </link>

  <!-- The scope axis points into the patient (world -z at home). -->
  <joint name="joint7" type="revolute">
    <parent link="rcm_pitch_link"/><child link="scope_holder_link"/>
    <origin xyz="0 0 0" rpy="3.141592653589793 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="5" velocity="1.0"/>
  </joint>
  <link name="scope_holder_link">
    <inertial><mass value="0.1"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
  </link>

  <joint name="joint8" type="prismatic">
    <parent link="scope_holder_link"/><child link="scope_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="0.02" upper="0.20" effort="50" velocity="0.05"/>
  </joint>
  <!-- scope_link: origin at the scope tip; the 330 mm shaft extends back along -z. -->
  <link name="scope_link">
    <inertial><origin xyz="0 0 -0.165"/><mass value="0.3"/>
      <inertia ixx="0.00272" ixy="0" ixz="0" iyy="0.00272" iyz="0" izz="3.75e-6"/></inertial>
    <visual><origin xyz="0 0 -0.165"/><geometry><cylinder radius="0.005" length="0.33"/></geometry><material name="steel"/></visual>
    <collision><origin xyz="0 0 -0.165"/><geometry><cylinder radius="0.005" length="0.33"/></geometry></collision>
  </link>

  <joint name="camera_optical_joint" type="fixed">
    <parent link="scope_link"/><child link="camera_optical"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="camera_optical">
    <inertial><mass value="0.001"/><inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial>
  </link>
</robot>
