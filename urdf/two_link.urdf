<?xml version="1.0"?>
<!--
  The two-link arm of the RL-PPFTC paper (Table II), moving in the vertical
  x-z plane. Both joints rotate about -y, so a positive angle lifts the link
  and, at the zero configuration, both links lie horizontal along +x:
  gravity (along -z) then gives G1 = (m1 Lc1 + m2 L1) g cos q1 + m2 Lc2 g cos(q1 + q2).

  Table II: m1 = 1.8 kg, m2 = 1.6 kg, J1 = 0.6 kg m^2, J2 = 0.8 kg m^2 (about
  each centre of mass), L1 = 1.7 m, L2 = 1.5 m, Lc1 = 1.2 m, Lc2 = 0.8 m.
  The inertia about the link's own axis (ixx) is a small value that keeps the
  tensor physically valid; it does not enter planar motion.
  Effort and velocity limits are not in the paper: 200 N m and 10 rad/s are
  engineering values (the paper's own runs are unsaturated; scenarios say which).
-->
<robot name="two_link">
  <material name="grey"><color rgba="0.6 0.6 0.65 1"/></material>
  <material name="blue"><color rgba="0.2 0.4 0.8 1"/></material>
  <material name="orange"><color rgba="0.9 0.5 0.1 1"/></material>

  <link name="base_link">
    <visual>
      <geometry><box size="0.2 0.2 0.2"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.14159265" upper="3.14159265" effort="200" velocity="10"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="1.2 0 0" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.6" iyz="0" izz="0.6"/>
    </inertial>
    <visual>
      <origin xyz="0.85 0 0" rpy="0 1.5707963268 0"/>
      <geometry><cylinder radius="0.05" length="1.7"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1.7 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.14159265" upper="3.14159265" effort="200" velocity="10"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.8 0 0" rpy="0 0 0"/>
      <mass value="1.6"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.8" iyz="0" izz="0.8"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 1.5707963268 0"/>
      <geometry><cylinder radius="0.04" length="1.5"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
</robot>
