<?xml version="1.0"?>
<!--
  The planar two-link manipulator of Grimble & Majecki, "Nonlinear Predictive GMV Control",
  section V, eq. (47):

      m1 = 1 kg, l1 = 1 m, lc1 = 0.5 m, I1 = 0.12 kg m^2
      m2 = 2 kg, l2 = 1.2 m (not given in the paper; only sets the tip frame), lc2 = 0.6 m, I2 = 0.25 kg m^2

  I1, I2 are the inertias about the centres of mass, about the joint (z) axis. Both joint axes are
  along z and the links lie along x, so the arm moves in the horizontal plane and g(q) = 0 under
  Pinocchio's default gravity (0, 0, -9.81).

  The inertia tensors are those of thin rods along x: a small Ixx (1e-3) and Iyy = Izz, so that they
  satisfy the triangle inequality (a physically valid tensor). Ixx and Iyy do not enter the planar
  dynamics.

  Effort limit 1e4 N m (the paper's maximum torque), velocity limit 10 rad/s, position limits +-pi.
-->
<robot name="two_link_planar">

  <material name="grey">
    <color rgba="0.6 0.6 0.6 1.0"/>
  </material>
  <material name="blue">
    <color rgba="0.2 0.4 0.8 1.0"/>
  </material>
  <material name="orange">
    <color rgba="0.9 0.5 0.1 1.0"/>
  </material>
  <material name="red">
    <color rgba="0.8 0.1 0.1 1.0"/>
  </material>

  <!-- Fixed base: the URDF root link is welded to Pinocchio's universe. -->
  <link name="base_link">
    <visual>
      <origin xyz="0 0 -0.06" rpy="0 0 0"/>
      <geometry>
        <box size="0.2 0.2 0.04"/>
      </geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.06" rpy="0 0 0"/>
      <geometry>
        <box size="0.2 0.2 0.04"/>
      </geometry>
    </collision>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="10000" velocity="10"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.12" iyz="0" izz="0.12"/>
    </inertial>
    <!-- joint 1 housing -->
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.06" length="0.08"/>
      </geometry>
      <material name="grey"/>
    </visual>
    <!-- link body, a rod of length l1 = 1 along x -->
    <visual>
      <origin xyz="0.5 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry>
        <cylinder radius="0.03" length="1.0"/>
      </geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin xyz="0.5 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry>
        <cylinder radius="0.03" length="1.0"/>
      </geometry>
    </collision>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="10000" velocity="10"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.6 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.25" iyz="0" izz="0.25"/>
    </inertial>
    <!-- joint 2 housing -->
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.05" length="0.07"/>
      </geometry>
      <material name="grey"/>
    </visual>
    <!-- link body, a rod of length l2 = 1.2 along x -->
    <visual>
      <origin xyz="0.6 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry>
        <cylinder radius="0.025" length="1.2"/>
      </geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0.6 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry>
        <cylinder radius="0.025" length="1.2"/>
      </geometry>
    </collision>
  </link>

  <!-- End effector at the end of link 2 (a Pinocchio frame, not a joint). -->
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="1.2 0 0" rpy="0 0 0"/>
  </joint>

  <link name="tip">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.04"/>
      </geometry>
      <material name="red"/>
    </visual>
  </link>

</robot>
