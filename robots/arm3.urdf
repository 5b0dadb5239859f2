<?xml version="1.0"?>
<!-- A 3-DOF serial arm for fbc's bilateral system (docs/robots.md): a base yaw joint, a shoulder and an elbow
     pitching about parallel axes, and a stylus tip at the end of the forearm. The size and masses are those of a
     desktop haptic device: 0.2-m links of aluminium tube, 0.1-0.3 kg each. The inertials are those of the shapes
     named in each link's comment, about the link's centre of mass; the tip link `stylus` is where the operator or
     the environment acts. -->
<robot name="arm3">
  <!-- fixed to the table -->
  <link name="base"/>

  <!-- the turret: a cylinder r = 0.04 m, h = 0.06 m, 0.3 kg, turning about z -->
  <link name="turret">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="2.1e-4" ixy="0" ixz="0" iyy="2.1e-4" iyz="0" izz="2.4e-4"/>
    </inertial>
  </link>

  <!-- the upper arm: a tube 0.2 m long along x, 0.15 kg -->
  <link name="upper_arm">
    <inertial>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="2.0e-5" ixy="0" ixz="0" iyy="5.1e-4" iyz="0" izz="5.1e-4"/>
    </inertial>
  </link>

  <!-- the forearm: a tube 0.2 m long along x, 0.1 kg -->
  <link name="forearm">
    <inertial>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1.2e-5" ixy="0" ixz="0" iyy="3.4e-4" iyz="0" izz="3.4e-4"/>
    </inertial>
  </link>

  <!-- the stylus tip: a 0.05-kg ball, r = 0.01 m -->
  <link name="stylus">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="2.0e-6" ixy="0" ixz="0" iyy="2.0e-6" iyz="0" izz="2.0e-6"/>
    </inertial>
  </link>

  <joint name="yaw" type="revolute">
    <parent link="base"/>
    <child link="turret"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.6" upper="2.6" effort="2.0" velocity="8.0"/>
  </joint>

  <!-- the shoulder, 0.06 m above the base; positive pitch lowers the arm (about +y with x forward) -->
  <joint name="shoulder" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.2" effort="2.0" velocity="8.0"/>
  </joint>

  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.2" upper="2.6" effort="2.0" velocity="8.0"/>
  </joint>

  <joint name="stylus_mount" type="fixed">
    <parent link="forearm"/>
    <child link="stylus"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
  </joint>
</robot>
