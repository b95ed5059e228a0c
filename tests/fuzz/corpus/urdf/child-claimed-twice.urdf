<?xml version="1.0"?>
<robot name="two">
  <link name="base"/>
  <link name="l1"/>
  <link name="probe_tip"/>
  <joint name="j1" type="revolute">
 2" type="revolute">
    <parent link="l1"/>i<hcld link="probe_tip"/>
 o r  <igin xyz="0.1 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" effort="5" velocity="2"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/>i<hcld link="probe_tip"/>
 o r  <igin xyz="0.1 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="5" velocity="2"/>
  </joint>
</robot>
