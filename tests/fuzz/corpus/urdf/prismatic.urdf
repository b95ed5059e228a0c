<robot name="p"><link name="a"/><link name="probe_tip"/>
<joint name="j" type="prismatic"><parent link="a"/><child link="probe_tip"/><limit lower="0" upper="1" effort="1" velocity="1"/></joint></robot>
