<?xml version="1.0"?>
<!--
  contourd's default arm: a 5-DOF revolute arm like the one in Ahmad (1987): base yaw, shoulder
  pitch, elbow pitch, wrist pitch, wrist roll, and a stiff probe with a 2 mm spherical tip.

  Frames. The root link (base_link) is the arm's base; its pose in the table frame (origin at the
  force table's centre, z up) is in the top-level <contourd> element below. At q = 0 the upper arm
  and forearm point along the base's +x axis, horizontal, and the probe hangs straight down; the
  three pitch joints turn about +y, so the probe is vertical (pointing down) whenever
  shoulder + elbow + wrist pitch = 0. Positive pitch lowers the distal link; the elbow works
  "elbow up" (shoulder negative, elbow positive).

  Geometry (metres): yaw bearing 0.05 above the base, shoulder 0.20 above that (0.25 above the
  table), upper arm 0.30, forearm 0.30, wrist pitch axis to wrist roll 0.05, roll to tip centre
  0.07 (so the wrist pitch axis is 0.12 above the tip). The base stands at x = -0.35 m, y = 0, so
  over the sample parts near the table centre the arm's radial axis is the table's x axis.
  Reach: tip positions |x|, |y| <= 0.150 m at tracing heights 0.005..0.030 m lie at radial
  distances 0.20..0.52 m from the base axis; the shoulder-to-wrist distance is then 0.22..0.54 m
  of the 0.60 m the two links span, so the elbow stays between about 0.93 rad (near corner) and
  2.38 rad (far corner) bent: never straight, never folded shut; yaw stays within +-0.65 rad.
  Every limit below leaves at least 0.4 rad beyond that working range.

  Stiffness. URDF carries no joint stiffness; each joint's <contourd> child gives the torsional
  stiffness between motor (where the encoder is) and link, and its damping. At the table centre
  at tracing height 0.010 m (q = 0 -0.576 1.813 -1.237 0) the tip sits 0.35 m from the yaw axis,
  0.24 m below the shoulder axis, 0.40 m below the elbow axis and 0.12 m below the wrist axis, so
  the x-y compliance C = J K^-1 J^T + I/K_probe is
    tangential (y): 0.35^2/1500 + 1/20000                         = 0.132 mm/N
    radial (x):  0.24^2/550 + 0.40^2/1400 + 0.12^2/300 + 1/20000   = 0.32  mm/N
  (the wrist roll turns about the probe axis and does not move the tip). A 3 N contact therefore
  shrinks an uncompensated outline by 0.4..1.0 mm depending on direction, about 0.68 mm on
  average: a deliberately compliant arm, so compensation (METHOD.md) has something to correct.
  These stiffnesses (300..1500 N m/rad) are those of a light arm with elastic transmissions
  (belts, small harmonic drives with long links), not of an industrial robot. Damping is about
  10 % of critical for each joint's spring against the inertia it carries.

  Masses and inertias: aluminium tube links and small motors, 3.15 kg moving in all; inertias are
  those of cylinders of the stated size about their centres of mass.
  Velocity limits 1.5 rad/s (big joints) and 2 rad/s (wrist) give tip speeds up to about
  0.5 m/s, twice the replay default; efforts cover gravity (about 6 N m at the shoulder) with
  margin.
-->
<robot name="contourd_arm5">
  <!-- Base pose in the table frame, probe tip and probe stiffness, and the safe home pose
       (tip 0.10 m above the table centre, probe vertical, roll 0). -->
  <contourd base_xyz_m="-0.35 0 0" base_yaw_rad="0"
            tip_radius_m="0.002" probe_stiffness_n_per_m="20000"
            home_rad="0 -0.859829 1.890668 -1.030839 0"/>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.025"/>
      <mass value="3.0"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.006"/>
    </inertial>
  </link>

  <!-- Base yaw: the stiffest joint (the whole arm's tangential compliance is 0.35^2/K here). -->
  <joint name="base_yaw" type="revolute">
    <parent link="base_link"/>
    <child link="turret"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.3" upper="1.3" effort="30" velocity="1.5"/>
    <contourd stiffness_nm_per_rad="1500" damping_nms_per_rad="4.0"/>
  </joint>

  <!-- Turret: 0.20 m column, radius 0.06 m, 1.2 kg. -->
  <link name="turret">
    <inertial>
      <origin xyz="0 0 0.10"/>
      <mass value="1.2"/>
      <inertia ixx="0.00508" ixy="0" ixz="0" iyy="0.00508" iyz="0" izz="0.00216"/>
    </inertial>
  </link>

  <!-- Shoulder pitch: 0.24 m lever to the tip at tracing height; 550 N m/rad gives 0.105 mm/N
       radially. Working range -0.75..-0.20 rad. -->
  <joint name="shoulder_pitch" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.20" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.6" upper="0.6" effort="30" velocity="1.5"/>
    <contourd stiffness_nm_per_rad="550" damping_nms_per_rad="2.0"/>
  </joint>

  <!-- Upper arm: 0.30 m tube, 0.9 kg. -->
  <link name="upper_arm">
    <inertial>
      <origin xyz="0.15 0 0"/>
      <mass value="0.9"/>
      <inertia ixx="0.000405" ixy="0" ixz="0" iyy="0.00675" iyz="0" izz="0.00675"/>
    </inertial>
  </link>

  <!-- Elbow pitch: about 0.40 m above the tip, the longest lever; 1400 N m/rad gives 0.115 mm/N
       radially. The lower limit 0.3 rad keeps the elbow from ever straightening (and selects the
       elbow-up branch). Working range 0.93..2.38 rad. -->
  <joint name="elbow_pitch" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.3" upper="2.8" effort="15" velocity="1.5"/>
    <contourd stiffness_nm_per_rad="1400" damping_nms_per_rad="1.5"/>
  </joint>

  <!-- Forearm: 0.30 m tube, 0.6 kg. -->
  <link name="forearm">
    <inertial>
      <origin xyz="0.15 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.0001875" ixy="0" ixz="0" iyy="0.0045" iyz="0" izz="0.0045"/>
    </inertial>
  </link>

  <!-- Wrist pitch: 0.12 m above the tip; 300 N m/rad gives 0.048 mm/N radially. Working range
       -1.66..-0.70 rad (it keeps the probe vertical: minus the sum of shoulder and elbow). -->
  <joint name="wrist_pitch" type="revolute">
    <parent link="forearm"/>
    <child link="wrist"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="0.8" effort="5" velocity="2.0"/>
    <contourd stiffness_nm_per_rad="300" damping_nms_per_rad="0.15"/>
  </joint>

  <!-- Wrist: 0.05 m housing, 0.3 kg. -->
  <link name="wrist">
    <inertial>
      <origin xyz="0 0 -0.025"/>
      <mass value="0.3"/>
      <inertia ixx="0.000109" ixy="0" ixz="0" iyy="0.000109" iyz="0" izz="0.0000938"/>
    </inertial>
  </link>

  <!-- Wrist roll: about the probe axis, which passes through the tip centre, so it neither moves
       the tip nor takes load from a lateral contact force; IK keeps it where it is. -->
  <joint name="wrist_roll" type="revolute">
    <parent link="wrist"/>
    <child link="probe_holder"/>
    <origin xyz="0 0 -0.05" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="2" velocity="2.0"/>
    <contourd stiffness_nm_per_rad="300" damping_nms_per_rad="0.05"/>
  </joint>

  <!-- Probe holder and probe: 0.07 m, 0.15 kg. The probe's own lateral stiffness (20 N/mm) is in
       the top-level <contourd> element. -->
  <link name="probe_holder">
    <inertial>
      <origin xyz="0 0 -0.03"/>
      <mass value="0.15"/>
      <inertia ixx="0.0000667" ixy="0" ixz="0" iyy="0.0000667" iyz="0" izz="0.0000108"/>
    </inertial>
  </link>

  <!-- The tool point: centre of the spherical probe tip, 0.07 m below the wrist roll frame. -->
  <joint name="probe_mount" type="fixed">
    <parent link="probe_holder"/>
    <child link="probe_tip"/>
    <origin xyz="0 0 -0.07" rpy="0 0 0"/>
  </joint>

  <link name="probe_tip"/>
</robot>
