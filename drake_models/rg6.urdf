<?xml version="1.0"?>
<!--
  OnRobot RG6 two-finger gripper, primitive geometry.  Source: OnRobot RG6 data sheet /
  user manual (onrobot.com, public): total stroke 0-160 mm (adjustable), gripping force
  25-120 N, weight 1.25 kg, housing about 71 mm thick; the finger geometry below is an
  approximate envelope of the data-sheet drawing, not a CAD copy.  The real fingers move
  on a parallel four-bar (fingertips travel on an arc); here each finger is a prismatic
  joint, which keeps the pads parallel as the four-bar does and ignores the ~2 cm arc.

  Gripper frame G = base_link: bolted to the UR tool flange (tool0), +z_G is the approach
  direction (out of the flange), +y_G the finger-closing axis (left finger on +y), and
  x_G = y_G x z_G.  The tool centre point (TCP) is the point midway between the finger pads,
  0.215 m along +z_G (the pads span 0.195-0.235 m) (fliptosee.robot.grasps.TCP_OFFSET_G must match).
  Joint q = distance of each finger's inner face from the TCP plane y_G = 0, so the opening
  is 2q in [0, 0.160] m.  right_finger_joint mimics left_finger_joint (Drake turns <mimic>
  into a coupler constraint, enforced only by the SAP solver); only the left finger is
  actuated, giving one actuated degree of freedom with coupled fingers.
-->
<robot name="rg6">
  <material name="rg_white"><color rgba="0.93 0.93 0.92 1"/></material>
  <material name="rg_dark"><color rgba="0.18 0.18 0.20 1"/></material>
  <material name="rg_pad"><color rgba="0.35 0.35 0.38 1"/></material>

  <link name="base_link">
    <inertial><origin xyz="0 0 0.07"/><mass value="1.05"/>
      <inertia ixx="0.0030" iyy="0.0022" izz="0.0016" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.012"/><geometry><cylinder radius="0.04" length="0.024"/></geometry>
      <material name="rg_dark"/></visual>
    <visual><origin xyz="0 0 0.085"/><geometry><box size="0.071 0.11 0.12"/></geometry>
      <material name="rg_white"/></visual>
    <visual><origin xyz="0 0 0.1475"/><geometry><box size="0.05 0.20 0.015"/></geometry>
      <material name="rg_dark"/></visual>
    <collision><origin xyz="0 0 0.085"/><geometry><box size="0.071 0.11 0.12"/></geometry></collision>
    <collision><origin xyz="0 0 0.1475"/><geometry><box size="0.05 0.20 0.015"/></geometry></collision>
  </link>

  <joint name="left_finger_joint" type="prismatic">
    <parent link="base_link"/><child link="left_finger"/>
    <origin xyz="0 0 0.155" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.080" velocity="0.2" effort="60"/>
  </joint>
  <link name="left_finger">
    <inertial><origin xyz="0 0.008 0.04"/><mass value="0.1"/>
      <inertia ixx="7e-5" iyy="7e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0.008 0.04"/><geometry><box size="0.03 0.016 0.08"/></geometry>
      <material name="rg_dark"/></visual>
    <collision name="left_finger_box"><origin xyz="0 0.008 0.04"/><geometry><box size="0.03 0.016 0.08"/></geometry></collision>
  </link>

  <joint name="right_finger_joint" type="prismatic">
    <parent link="base_link"/><child link="right_finger"/>
    <origin xyz="0 0 0.155" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.080" velocity="0.2" effort="60"/>
    <mimic joint="left_finger_joint" multiplier="1" offset="0"/>
  </joint>
  <link name="right_finger">
    <inertial><origin xyz="0 -0.008 0.04"/><mass value="0.1"/>
      <inertia ixx="7e-5" iyy="7e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 -0.008 0.04"/><geometry><box size="0.03 0.016 0.08"/></geometry>
      <material name="rg_dark"/></visual>
    <collision name="right_finger_box"><origin xyz="0 -0.008 0.04"/><geometry><box size="0.03 0.016 0.08"/></geometry></collision>
  </link>

  <transmission type="SimpleTransmission" name="left_finger_trans">
    <actuator name="left_finger_motor"/>
    <joint name="left_finger_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
</robot>
