<?xml version="1.0"?>
<!-- A five-joint chain of our own with light distal links (masses falling from 3 kg to 40 g, the
     last three joints parallel) and a large inertia ratio: the largest eigenvalue of
     H^-1 diag H is about 70, so decentralised gains that suit the shoulder are far too
     stiff for the tip. Used to validate the closed-loop margins against simulation
     (tests/test_margins.py). -->
<robot name="light_tip_arm">
  <link name="base_link"><inertial><mass value="5.0"/><inertia ixx="0.05" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.05"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="link1"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit lower="-2.0" upper="2.0" effort="60" velocity="2.0"/></joint>
  <link name="link1"><inertial><origin xyz="0.125 0 0"/><mass value="3"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial><visual><origin xyz="0.125 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.030" length="0.25"/></geometry></visual></link>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0.25 0 0"/><axis xyz="0 1 0"/><limit lower="-2.0" upper="2.0" effort="40" velocity="2.0"/></joint>
  <link name="link2"><inertial><origin xyz="0.15 0 0"/><mass value="1.0"/><inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/></inertial><visual><origin xyz="0.15 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.025" length="0.3"/></geometry></visual></link>
  <joint name="j3" type="revolute"><parent link="link2"/><child link="link3"/><origin xyz="0.3 0 0"/><axis xyz="0 1 0"/><limit lower="-2.0" upper="2.0" effort="10" velocity="2.0"/></joint>
  <link name="link3"><inertial><origin xyz="0.125 0 0"/><mass value="0.3"/><inertia ixx="1e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="1e-05"/></inertial><visual><origin xyz="0.125 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.021" length="0.25"/></geometry></visual></link>
  <joint name="j4" type="revolute"><parent link="link3"/><child link="link4"/><origin xyz="0.25 0 0"/><axis xyz="0 1 0"/><limit lower="-2.0" upper="2.0" effort="3" velocity="2.0"/></joint>
  <link name="link4"><inertial><origin xyz="0.015 0 0"/><mass value="0.08"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial><visual><origin xyz="0.015 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.017" length="0.03"/></geometry></visual></link>
  <joint name="j5" type="revolute"><parent link="link4"/><child link="link5"/><origin xyz="0.03 0 0"/><axis xyz="0 1 0"/><limit lower="-2.0" upper="2.0" effort="1" velocity="2.0"/></joint>
  <link name="link5"><inertial><origin xyz="0.05 0 0"/><mass value="0.04"/><inertia ixx="1e-08" ixy="0" ixz="0" iyy="1e-08" iyz="0" izz="1e-08"/></inertial><visual><origin xyz="0.05 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.012" length="0.1"/></geometry></visual></link>
</robot>
