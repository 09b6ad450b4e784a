<?xml version="1.0"?>
<!--
  KUKA LWR 4 (LWR4+) with the seed's tool (a rigid rod carrying a marker).

  The project's own model, written from /work/shared/robots/kuka_lwr4.md.
  It is the one source of truth for this robot: robot_impedance.robots reads this
  file, and both the Pinocchio model (controller) and the MuJoCo model (simulated
  arm) are built from the same processed text. Every number and every deviation
  from the data sheet is explained in docs/MODELS.md.

  Frames: each link frame sits on the previous one, translated along its z axis by
  the joint offset, with no rotation at q = 0 (base at the world origin, z up).
  Units: m, rad, kg, kg m^2 (about the COM, axes parallel to the link frame),
  Nm, rad/s.

  Collision: URDF has no capsule, so each moving link's capsule is written as a
  <cylinder> named "<link>_capsule" (segment = cylinder axis, same radius);
  robots.build_mjspec turns those into MuJoCo capsules. The base keeps a plain
  cylinder.
-->
<robot name="lwr4">

  <!-- ============================ base (link 0) ============================ -->
  <!-- Inertia divided by 10 (rms mass radius 0.19 m -> 0.059 m, see MODELS.md);
       the base is fixed, so this changes no dynamics. -->
  <link name="lwr4_link0">
    <inertial>
      <origin xyz="-0.000638 0.000005 0.048229" rpy="0 0 0"/>
      <mass value="1.2103"/>
      <inertia ixx="0.0026256" ixy="-5.3e-8" ixz="3.78e-6" iyy="0.0028072" iyz="-2.6e-8" izz="0.0030700"/>
    </inertial>
    <collision name="lwr4_link0_base">
      <origin xyz="0 0 0.051" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.102"/></geometry>
    </collision>
  </link>

  <!-- ================================ A1 ================================ -->
  <joint name="lwr4_a1" type="revolute">
    <parent link="lwr4_link0"/>
    <child link="lwr4_link1"/>
    <origin xyz="0 0 0.1020" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="176" velocity="1.9198621771937625"/>
    <!-- robot_impedance: reflected drive inertia [kg m^2] (docs/MODELS.md) -->
    <drive armature="0.05"/>
  </joint>
  <!-- Whole tensor divided by 10 (decimal slip): it then mirrors link 3, which has
       the same shape and mass (iyz changes sign with the COM's y). -->
  <link name="lwr4_link1">
    <inertial>
      <origin xyz="0.0 0.023327 0.118146" rpy="0 0 0"/>
      <mass value="2.3034"/>
      <inertia ixx="0.0156081" ixy="6.0e-9" ixz="-1.6e-8" iyy="0.0153468" iyz="0.0031917" izz="0.0044074"/>
    </inertial>
    <collision name="lwr4_link1_capsule">
      <origin xyz="0 0 0.10425" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2085"/></geometry>
    </collision>
  </link>

  <!-- ================================ A2 ================================ -->
  <joint name="lwr4_a2" type="revolute">
    <parent link="lwr4_link1"/>
    <child link="lwr4_link2"/>
    <origin xyz="0 0 0.2085" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="176" velocity="1.9198621771937625"/>
    <!-- robot_impedance: reflected drive inertia [kg m^2] (docs/MODELS.md) -->
    <drive armature="0.05"/>
  </joint>
  <link name="lwr4_link2">
    <inertial>
      <origin xyz="0.000001 -0.032746 0.073656" rpy="0 0 0"/>
      <mass value="2.3034"/>
      <inertia ixx="0.014235" ixy="-3.7e-8" ixz="1.7e-7" iyy="0.014132" iyz="0.002281" izz="0.004248"/>
    </inertial>
    <collision name="lwr4_link2_capsule">
      <origin xyz="0 0 0.09575" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.1915"/></geometry>
    </collision>
  </link>

  <!-- ================================ A3 ================================ -->
  <joint name="lwr4_a3" type="revolute">
    <parent link="lwr4_link2"/>
    <child link="lwr4_link3"/>
    <origin xyz="0 0 0.1915" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="100" velocity="2.234021442552742"/>
    <!-- robot_impedance: reflected drive inertia [kg m^2] (docs/MODELS.md) -->
    <drive armature="0.03"/>
  </joint>
  <link name="lwr4_link3">
    <inertial>
      <origin xyz="-0.000001 -0.023330 0.118150" rpy="0 0 0"/>
      <mass value="2.3034"/>
      <inertia ixx="0.015610" ixy="4.8e-8" ixz="1.2e-7" iyy="0.015348" iyz="-0.003192" izz="0.004407"/>
    </inertial>
    <collision name="lwr4_link3_capsule">
      <origin xyz="0 0 0.10425" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2085"/></geometry>
    </collision>
  </link>

  <!-- ================================ A4 ================================ -->
  <joint name="lwr4_a4" type="revolute">
    <parent link="lwr4_link3"/>
    <child link="lwr4_link4"/>
    <origin xyz="0 0 0.2085" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="100" velocity="2.234021442552742"/>
    <!-- robot_impedance: reflected drive inertia [kg m^2] (docs/MODELS.md) -->
    <drive armature="0.03"/>
  </joint>
  <link name="lwr4_link4">
    <inertial>
      <origin xyz="0.0 0.032744 0.073659" rpy="0 0 0"/>
      <mass value="2.3034"/>
      <inertia ixx="0.014234" ixy="-5.9e-8" ixz="-1.6e-7" iyy="0.014132" iyz="-0.002281" izz="0.004248"/>
    </inertial>
    <collision name="lwr4_link4_capsule">
      <origin xyz="0 0 0.09575" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.1915"/></geometry>
    </collision>
  </link>

  <!-- ================================ A5 ================================ -->
  <joint name="lwr4_a5" type="revolute">
    <parent link="lwr4_link4"/>
    <child link="lwr4_link5"/>
    <origin xyz="0 0 0.1915" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="100" velocity="3.5604716740684323"/>
    <!-- robot_impedance: reflected drive inertia [kg m^2] (docs/MODELS.md) -->
    <drive armature="0.02"/>
  </joint>
  <link name="lwr4_link5">
    <inertial>
      <origin xyz="-0.000001 0.020775 0.086205" rpy="0 0 0"/>
      <mass value="1.6006"/>
      <inertia ixx="0.008808" ixy="1.2e-7" ixz="-5.7e-8" iyy="0.008135" iyz="0.002614" izz="0.003597"/>
    </inertial>
    <collision name="lwr4_link5_capsule">
      <origin xyz="0 0 0.09925" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.1985"/></geometry>
    </collision>
  </link>

  <!-- ================================ A6 ================================ -->
  <joint name="lwr4_a6" type="revolute">
    <parent link="lwr4_link5"/>
    <child link="lwr4_link6"/>
    <origin xyz="0 0 0.1985" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="38" velocity="3.2114058236695664"/>
    <!-- robot_impedance: reflected drive inertia [kg m^2] (docs/MODELS.md) -->
    <drive armature="0.01"/>
  </joint>
  <!-- Whole tensor divided by 10: as given (0.030 kg m^2 for 1.49 kg) its rms mass
       radius would be 0.18 m for a wrist that fits in a 0.1 m sphere. -->
  <link name="lwr4_link6">
    <inertial>
      <origin xyz="0.0 -0.004518 -0.002953" rpy="0 0 0"/>
      <mass value="1.4930"/>
      <inertia ixx="0.0029854" ixy="-4.0e-10" ixz="-1.7e-10" iyy="0.0029983" iyz="-2.5e-6" izz="0.0032363"/>
    </inertial>
    <collision name="lwr4_link6_capsule">
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.02"/></geometry>
    </collision>
  </link>

  <!-- ================================ A7 ================================ -->
  <!-- The link-7 frame origin is the flange (A6 axis to flange 0.078 m). -->
  <joint name="lwr4_a7" type="revolute">
    <parent link="lwr4_link6"/>
    <child link="lwr4_link7"/>
    <origin xyz="0 0 0.0780" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="38" velocity="3.2114058236695664"/>
    <!-- robot_impedance: reflected drive inertia [kg m^2] (docs/MODELS.md) -->
    <drive armature="0.01"/>
  </joint>
  <!-- Source tensor divided by 1000: it then matches a 0.11 kg aluminium disc of
       radius 0.036 m and thickness 0.02 m (3.7e-5, 3.7e-5, 7.0e-5). -->
  <link name="lwr4_link7">
    <inertial>
      <origin xyz="0 0 -0.015815" rpy="0 0 0"/>
      <mass value="0.1087"/>
      <inertia ixx="4.18e-5" ixy="0" ixz="0" iyy="4.18e-5" iyz="0" izz="7.01e-5"/>
    </inertial>
    <collision name="lwr4_link7_capsule">
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.01"/></geometry>
    </collision>
  </link>

  <!-- ========================== tool (rod + marker) ========================== -->
  <!-- The "tool" link frame is the tool point: 0.1393 m beyond the flange along the
       A7 axis, same orientation as the flange. Mass 0.25 kg, modelled as a solid
       cylinder of radius 0.015 m spanning flange..tool point (COM at mid-length). -->
  <joint name="lwr4_tool_joint" type="fixed">
    <parent link="lwr4_link7"/>
    <child link="tool"/>
    <origin xyz="0 0 0.1393" rpy="0 0 0"/>
  </joint>
  <link name="tool">
    <inertial>
      <origin xyz="0 0 -0.06965" rpy="0 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="4.1833e-4" ixy="0" ixz="0" iyy="4.1833e-4" iyz="0" izz="2.8125e-5"/>
    </inertial>
    <collision name="tool_capsule">
      <origin xyz="0 0 -0.07465" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.1293"/></geometry>
    </collision>
    <collision name="tool_marker">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.01"/></geometry>
    </collision>
  </link>

</robot>
