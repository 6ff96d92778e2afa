<?xml version="1.0"?>
<!--
  Universal Robots UR10e from its published Denavit-Hartenberg parameters, with primitive
  geometry.  Sources (public):
    * DH parameters and link masses: Universal Robots, "DH parameters for calculations of
      kinematics and dynamics" (universal-robots.com support article), UR10e column:
        d1 = 0.1807, a2 = -0.6127, a3 = -0.57155, d4 = 0.17415, d5 = 0.11985, d6 = 0.11655 m,
        alpha = (pi/2, 0, 0, pi/2, -pi/2, 0),
        masses 7.369, 13.051, 3.989, 2.1, 1.98, 0.615 kg.
    * Joint ranges +-360 deg (elbow restricted to +-180 deg here, as in UR's ROS description),
      speeds 120 deg/s (base, shoulder) and 180 deg/s (others), torques 330/330/150/56/56/56 N m:
      UR10e technical specifications.
  Construction: standard DH, T_{i-1,i} = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).  Joint i+1's
  <origin> is xyz = (a_i, 0, d_i), rpy = (alpha_i, 0, 0) in the frame of link i, and every joint
  turns about its own +z, so forward kinematics equals the DH product exactly (a test checks
  this against an independent numpy DH implementation).  base_link is DH frame 0 (z up);
  tool0 is DH frame 6 (the tool flange, z out of the flange).  Unlike UR's ROS description,
  base_link is not rotated by pi about z: at q = 0 the arm points along -x.
  Geometry: cylinders (visual) and capsules (collision) sized after the UR10e drawings
  (base 190 mm, shoulder/elbow housings ~150 mm, upper-arm tube ~120 mm, wrists ~90 mm);
  the tubes sit at the real joint-axis offsets (upper arm 176 mm, forearm 40 mm), whose sum
  with the wrist link gives d4.  Inertias are those of solid cylinders of the link masses
  (approximate; the station disables gravity on the arm and tracks joints with PD control).
-->
<robot name="ur10e">
  <material name="ur_grey"><color rgba="0.80 0.82 0.85 1"/></material>
  <material name="ur_blue"><color rgba="0.09 0.45 0.76 1"/></material>
  <material name="ur_dark"><color rgba="0.20 0.22 0.25 1"/></material>

  <link name="base_link">
    <inertial><origin xyz="0 0 0.04"/><mass value="4.0"/>
      <inertia ixx="0.0111" iyy="0.0111" izz="0.0181" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.04"/><geometry><cylinder radius="0.095" length="0.08"/></geometry>
      <material name="ur_dark"/></visual>
    <collision><origin xyz="0 0 0.04"/><geometry><cylinder radius="0.095" length="0.08"/></geometry></collision>
  </link>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/><child link="shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307" upper="6.283185307" velocity="2.0944" effort="330"/>
  </joint>
  <link name="shoulder_link">
    <inertial><origin xyz="0 0 0.12"/><mass value="7.369"/>
      <inertia ixx="0.0307" iyy="0.0307" izz="0.0207" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.125"/><geometry><cylinder radius="0.075" length="0.09"/></geometry>
      <material name="ur_grey"/></visual>
    <visual><origin xyz="0 -0.07 0.1807" rpy="1.5708 0 0"/><geometry><cylinder radius="0.075" length="0.20"/></geometry>
      <material name="ur_blue"/></visual>
    <collision><origin xyz="0 0 0.13"/><geometry><capsule radius="0.075" length="0.06"/></geometry></collision>
  </link>

  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/><child link="upper_arm_link"/>
    <origin xyz="0 0 0.1807" rpy="1.570796327 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307" upper="6.283185307" velocity="2.0944" effort="330"/>
  </joint>
  <link name="upper_arm_link">
    <inertial><origin xyz="-0.30635 0 0.176"/><mass value="13.051"/>
      <inertia ixx="0.0235" iyy="0.4200" izz="0.4200" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="-0.30635 0 0.176" rpy="0 1.5708 0"/><geometry><cylinder radius="0.06" length="0.46"/></geometry>
      <material name="ur_grey"/></visual>
    <visual><origin xyz="-0.6127 0 0.12"/><geometry><cylinder radius="0.065" length="0.16"/></geometry>
      <material name="ur_blue"/></visual>
    <visual><origin xyz="0 0 0.13"/><geometry><cylinder radius="0.075" length="0.10"/></geometry>
      <material name="ur_grey"/></visual>
    <collision><origin xyz="-0.30635 0 0.176" rpy="0 1.5708 0"/><geometry><capsule radius="0.06" length="0.44"/></geometry></collision>
  </link>

  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/><child link="forearm_link"/>
    <origin xyz="-0.6127 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.141592654" upper="3.141592654" velocity="3.1416" effort="150"/>
  </joint>
  <link name="forearm_link">
    <inertial><origin xyz="-0.2858 0 0.04"/><mass value="3.989"/>
      <inertia ixx="0.0050" iyy="0.1100" izz="0.1100" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="-0.2858 0 0.04" rpy="0 1.5708 0"/><geometry><cylinder radius="0.045" length="0.46"/></geometry>
      <material name="ur_grey"/></visual>
    <visual><origin xyz="-0.57155 0 0.09"/><geometry><cylinder radius="0.048" length="0.11"/></geometry>
      <material name="ur_grey"/></visual>
    <collision><origin xyz="-0.2858 0 0.04" rpy="0 1.5708 0"/><geometry><capsule radius="0.045" length="0.44"/></geometry></collision>
  </link>

  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/><child link="wrist_1_link"/>
    <origin xyz="-0.57155 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307" upper="6.283185307" velocity="3.1416" effort="56"/>
  </joint>
  <link name="wrist_1_link">
    <inertial><origin xyz="0 0 0.17415"/><mass value="2.1"/>
      <inertia ixx="0.0030" iyy="0.0030" izz="0.0024" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 -0.01 0.17415" rpy="1.5708 0 0"/><geometry><cylinder radius="0.045" length="0.12"/></geometry>
      <material name="ur_blue"/></visual>
    <collision><origin xyz="0 -0.01 0.17415" rpy="1.5708 0 0"/><geometry><capsule radius="0.045" length="0.04"/></geometry></collision>
  </link>

  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/><child link="wrist_2_link"/>
    <origin xyz="0 0 0.17415" rpy="1.570796327 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307" upper="6.283185307" velocity="3.1416" effort="56"/>
  </joint>
  <link name="wrist_2_link">
    <inertial><origin xyz="0 0 0.11985"/><mass value="1.98"/>
      <inertia ixx="0.0028" iyy="0.0028" izz="0.0020" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0.01 0.11985" rpy="1.5708 0 0"/><geometry><cylinder radius="0.045" length="0.11"/></geometry>
      <material name="ur_blue"/></visual>
    <collision><origin xyz="0 0.01 0.11985" rpy="1.5708 0 0"/><geometry><capsule radius="0.045" length="0.03"/></geometry></collision>
  </link>

  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/><child link="wrist_3_link"/>
    <origin xyz="0 0 0.11985" rpy="-1.570796327 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307" upper="6.283185307" velocity="3.1416" effort="56"/>
  </joint>
  <link name="wrist_3_link">
    <inertial><origin xyz="0 0 0.09"/><mass value="0.615"/>
      <inertia ixx="0.0005" iyy="0.0005" izz="0.0006" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.0905"/><geometry><cylinder radius="0.045" length="0.052"/></geometry>
      <material name="ur_grey"/></visual>
    <collision><origin xyz="0 0 0.0905"/><geometry><cylinder radius="0.045" length="0.052"/></geometry></collision>
  </link>

  <joint name="flange_joint" type="fixed">
    <parent link="wrist_3_link"/><child link="tool0"/>
    <origin xyz="0 0 0.11655" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>
  <transmission type="SimpleTransmission" name="shoulder_pan_joint_trans">
    <actuator name="shoulder_pan_joint_motor"/><joint name="shoulder_pan_joint"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="shoulder_lift_joint_trans">
    <actuator name="shoulder_lift_joint_motor"/><joint name="shoulder_lift_joint"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="elbow_joint_trans">
    <actuator name="elbow_joint_motor"/><joint name="elbow_joint"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_1_joint_trans">
    <actuator name="wrist_1_joint_motor"/><joint name="wrist_1_joint"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_2_joint_trans">
    <actuator name="wrist_2_joint_motor"/><joint name="wrist_2_joint"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_3_joint_trans">
    <actuator name="wrist_3_joint_motor"/><joint name="wrist_3_joint"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
</robot>
