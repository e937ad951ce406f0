<?xml version="1.0"?>
<!-- SPDX-License-Identifier: MIT
  Planar two-link elbow arm (M. W. Spong, S. Hutchinson, M. Vidyasagar, Robot Modeling and Control, Wiley 2006,
  p. 164), equal to
  lagrangian_gp.robots.analytic.TwoLinkArm() defaults:
  m1 = m2 = 1 kg, l1 = l2 = 1 m, lc1 = lc2 = 0.5 m, I1 = I2 = 1/3 kg m^2 about the COM about the
  joint axis.

  The arm moves in the world x-z plane; both joints rotate about +y. Each link hangs along its
  own -z axis, so with gravity (0, 0, -10) m/s^2 the configuration q = 0 is the stable hanging-down
  equilibrium and V(q) = TwoLinkArm's V(q) minus a constant. Gravity is not part of URDF: pass
  gravity=(0, 0, -10) to chain_from_urdf / set model.gravity in pinocchio (its default is -9.81).

  The COM inertia is diag(Ixx, Iyy, Izz) = (1/3, 1/3, 1e-3): Iyy = 1/3 is TwoLinkArm's I_i; Ixx and
  Izz do not enter the planar dynamics (the angular velocity is always along y and the inertia is
  diagonal). Ixx = 1/3, Izz = 1e-3 (a slender rod along z) make the tensor positive definite and
  physically consistent (strict triangle inequalities), which identification with LMI constraints
  needs.

  Not modelled: joint damping (TwoLinkArm's D = I is a parameter of the Python models), geometry.
  Joint limits are placeholders (the reference model has none).
-->
<robot name="two_link">
  <link name="base_link"/>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="1000" lower="-3.141592653589793" upper="3.141592653589793" velocity="100"/>
  </joint>
  <link name="link_1">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 -0.5"/>
      <mass value="1"/>
      <inertia ixx="0.3333333333333333" ixy="0" ixz="0" iyy="0.3333333333333333" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin rpy="0 0 0" xyz="0 0 -1"/>
    <axis xyz="0 1 0"/>
    <limit effort="1000" lower="-3.141592653589793" upper="3.141592653589793" velocity="100"/>
  </joint>
  <link name="link_2">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 -0.5"/>
      <mass value="1"/>
      <inertia ixx="0.3333333333333333" ixy="0" ixz="0" iyy="0.3333333333333333" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="link_2"/>
    <child link="link_tip"/>
    <origin rpy="0 0 0" xyz="0 0 -1"/>
  </joint>
  <link name="link_tip"/>
</robot>
