<?xml version="1.0"?>
<!--
  KUKA LBR iiwa 14 R820 kinematic model for RL-MACRO (authored for this project from the public
  R820 dimensions: base-to-shoulder 0.360 m, shoulder-to-elbow 0.420 m, elbow-to-wrist 0.400 m,
  wrist-to-flange 0.126 m; joint limits +-170/120/170/120/170/120/175 deg; velocity limits
  85/85/100/75/130/135/135 deg/s). All joint frames have zero rotation; the axes alternate z / y.
  The zero configuration points the arm straight up. tool0 is the cutter tip of the spindle
  (dynamometer + Nakanishi NR3060 + 4 mm ball-end cutter, 0.220 m along the flange z axis).
  Limits: radians and rad/s. Effort values are the R820 datasheet maximum joint torques (N m).
-->
<robot name="iiwa14">
  <link name="base_link"/>
  <link name="link_1"/>
  <link name="link_2"/>
  <link name="link_3"/>
  <link name="link_4"/>
  <link name="link_5"/>
  <link name="link_6"/>
  <link name="link_7"/>
  <link name="flange"/>
  <link name="tool0"/>

  <joint name="joint_a1" type="revolute">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96706" upper="2.96706" effort="320" velocity="1.48353"/>
  </joint>
  <joint name="joint_a2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0 0 0.2025" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.09440" upper="2.09440" effort="320" velocity="1.48353"/>
  </joint>
  <joint name="joint_a3" type="revolute">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0 0 0.2045" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96706" upper="2.96706" effort="176" velocity="1.74533"/>
  </joint>
  <joint name="joint_a4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.09440" upper="2.09440" effort="176" velocity="1.30900"/>
  </joint>
  <joint name="joint_a5" type="revolute">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0 0 0.1845" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96706" upper="2.96706" effort="110" velocity="2.26893"/>
  </joint>
  <joint name="joint_a6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.09440" upper="2.09440" effort="40" velocity="2.35619"/>
  </joint>
  <joint name="joint_a7" type="revolute">
    <parent link="link_6"/><child link="link_7"/>
    <origin xyz="0 0 0.0810" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05433" upper="3.05433" effort="40" velocity="2.35619"/>
  </joint>
  <joint name="joint_flange" type="fixed">
    <parent link="link_7"/><child link="flange"/>
    <origin xyz="0 0 0.0450" rpy="0 0 0"/>
  </joint>
  <joint name="joint_tool0" type="fixed">
    <parent link="flange"/><child link="tool0"/>
    <origin xyz="0 0 0.2200" rpy="0 0 0"/>
  </joint>
</robot>
