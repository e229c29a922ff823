<?xml version="1.0"?>
<!--
  lapctl surgical instrument: a 5 mm laparoscopic grasper.

  Frame of instrument_tip (the base link): origin at the tool tip, z along the
  shaft pointing back out of the patient (towards the instrument's trocar).
    jaw     : 20 mm steel cylinder, radius 2.5 mm, the distal end (z in [0, 0.02])
    marker  : circular green disc, diameter 12 mm, 2 mm thick, centred 25 mm
              behind the tip, normal along the shaft. Green stands out from red
              tissue in hue (OpenCV hue ~60 against ~0-10/170-180).
    shaft   : 360 mm black cylinder, radius 2.5 mm (z in [0.02, 0.38])
  The marker link is separate so scenario C can hide it (rgba alpha 0).
  The visuals of jaw and shaft are exact meshes (lapctl/sim/meshes.py writes them):
  PyBullet's TinyRenderer draws a <cylinder> of 2.5 mm radius 6.9 mm wide. The
  shaft's cylinder is cut by angle into 16 sector visuals, in the cylinder's face
  order, so that the scene can leave out the sectors facing away from the camera.
-->
<robot name="lapctl_instrument">
  <material name="steel"><color rgba="0.75 0.77 0.8 1"/></material>
  <material name="black"><color rgba="0.08 0.08 0.09 1"/></material>
  <material name="marker_green"><color rgba="0.05 0.85 0.25 1"/></material>

  <link name="instrument_tip">
    <!-- inertial origin at the link frame: PyBullet places a base by its inertial frame -->
    <inertial><origin xyz="0 0 0"/><mass value="0.01"/>
      <inertia ixx="1.4e-6" ixy="0" ixz="0" iyy="1.4e-6" iyz="0" izz="3.1e-8"/></inertial>
    <visual><origin xyz="0 0 0.01"/><geometry><mesh filename="../meshes/jaw_cylinder.obj"/></geometry><material name="steel"/></visual>
    <collision><origin xyz="0 0 0.01"/><geometry><cylinder radius="0.0025" length="0.02"/></geometry></collision>
  </link>

  <joint name="marker_joint" type="fixed">
    <parent link="instrument_tip"/><child link="marker"/>
    <origin xyz="0 0 0.025" rpy="0 0 0"/>
  </joint>
  <link name="marker">
    <inertial><mass value="0.002"/><inertia ixx="1.8e-8" ixy="0" ixz="0" iyy="1.8e-8" iyz="0" izz="3.6e-8"/></inertial>
    <visual><geometry><mesh filename="../meshes/marker_disc.obj"/></geometry><material name="marker_green"/></visual>
  </link>

  <joint name="shaft_joint" type="fixed">
    <parent link="instrument_tip"/><child link="shaft"/>
    <origin xyz="0 0 0.02" rpy="0 0 0"/>
  </joint>
  <link name="shaft">
    <inertial><origin xyz="0 0 0.18"/><mass value="0.1"/>
      <inertia ixx="0.00108" ixy="0" ixz="0" iyy="0.00108" iyz="0" izz="3.1e-7"/></inertial>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector00.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector01.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector02.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector03.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector04.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector05.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector06.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector07.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector08.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector09.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector10.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector11.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector12.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector13.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector14.obj"/></geometry><material name="black"/></visual>
    <visual><origin xyz="0 0 0.18"/><geometry><mesh filename="../meshes/shaft_cylinder_sector15.obj"/></geometry><material name="black"/></visual>
    <collision><origin xyz="0 0 0.18"/><geometry><cylinder radius="0.0025" length="0.36"/></geometry></collision>
  </link>
</robot>
