<?xml version="1.0"?>
<!-- KUKA LBR iiwa 7 R800, 7 DOF, as a plain URDF serial chain (no meshes).
     Link frames, joint origins and CAD-derived inertials: lbr-stack/lbr_fri_ros2_stack,
     lbr_description/urdf/iiwa7/iiwa7_description.urdf.xacro (commit 05e9026f), expanded by hand.
     Position limits ±170/±120/±170/±120/±170/±120/±175 deg, speeds 98/98/100/130/140/180/180 deg/s
     and torques 176/176/110/110/110/40/40 N·m: KUKA LBR iiwa 7 R800 data sheet (the xacro gives a
     blanket 200 N·m, which is not the arm's rating). d = 340/400/400/126 mm along the chain.
     No friction is given by either source; the arm plant adds its own. -->
<robot name="lbr-iiwa7-r800">
  <link name="link_0">
    <inertial>
      <origin xyz="-0.01283618494463161 4.904567390585061e-08 0.07010682239932087" rpy="0 0 0"/>
      <mass value="4.861279"/>
      <inertia ixx="0.017901" ixy="0.0" ixz="0.000771" iyy="0.022356" iyz="-0.0" izz="0.021346"/>
    </inertial>
  </link>
  <link name="link_1">
    <inertial>
      <origin xyz="4.9980243666546455e-08 -0.0347335291089292 0.12351608478142942" rpy="0 0 0"/>
      <mass value="3.400745"/>
      <inertia ixx="0.021502" ixy="-0.0" ixz="0.0" iyy="0.020512" iyz="0.003828" izz="0.007587"/>
    </inertial>
  </link>
  <link name="link_2">
    <inertial>
      <origin xyz="4.0558428502019873e-08 0.04491581578298656 0.06732515284873997" rpy="0 0 0"/>
      <mass value="3.430184"/>
      <inertia ixx="0.021455" ixy="-0.0" ixz="0.0" iyy="0.020444" iyz="0.00357" izz="0.007671"/>
    </inertial>
  </link>
  <link name="link_3">
    <inertial>
      <origin xyz="-5.881068064938613e-09 0.02956361869175564 0.1365034185434154" rpy="0 0 0"/>
      <mass value="3.995443"/>
      <inertia ixx="0.031559" ixy="-0.0" ixz="0.0" iyy="0.02996" iyz="-0.006133" izz="0.009574"/>
    </inertial>
  </link>
  <link name="link_4">
    <inertial>
      <origin xyz="-4.1344813497116265e-08 -0.044916218629510306 0.06732501840381" rpy="0 0 0"/>
      <mass value="3.430182"/>
      <inertia ixx="0.021454" ixy="0.0" ixz="-0.0" iyy="0.020443" iyz="-0.00357" izz="0.00767"/>
    </inertial>
  </link>
  <link name="link_5">
    <inertial>
      <origin xyz="2.416002990197734e-08 -0.021386601078580914 0.085468591256322" rpy="0 0 0"/>
      <mass value="2.131557"/>
      <inertia ixx="0.012684" ixy="-0.0" ixz="-0.0" iyy="0.010952" iyz="0.003889" izz="0.005624"/>
    </inertial>
  </link>
  <link name="link_6">
    <inertial>
      <origin xyz="-9.07120004240837e-08 0.0709871260349443 0.002115721730276743" rpy="0 0 0"/>
      <mass value="2.311862"/>
      <inertia ixx="0.006412" ixy="-0.0" ixz="-0.0" iyy="0.006166" iyz="0.000314" izz="0.004459"/>
    </inertial>
  </link>
  <link name="link_7">
    <inertial>
      <origin xyz="4.535378460217862e-06 -1.7615872956281168e-08 0.009883270430701696" rpy="0 0 0"/>
      <mass value="0.338747"/>
      <inertia ixx="0.00025" ixy="-0.0" ixz="-0.0" iyy="0.000245" iyz="0.0" izz="0.000406"/>
    </inertial>
  </link>
  <joint name="joint_a1" type="revolute">
    <parent link="link_0"/>
    <child link="link_1"/>
    <origin xyz="0.0 0.0 0.1475" rpy="0 0 0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="1.710422666954443" effort="176"/>
  </joint>
  <joint name="joint_a2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.0 -0.0105 0.193" rpy="0 0 0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="1.710422666954443" effort="176"/>
  </joint>
  <joint name="joint_a3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0.0 0.0105 0.1745" rpy="0 0 0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="1.7453292519943295" effort="110"/>
  </joint>
  <joint name="joint_a4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0.0 0.0105 0.2255" rpy="0 0 0"/>
    <axis xyz="0.0 -1.0 0.0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="2.2689280275926285" effort="110"/>
  </joint>
  <joint name="joint_a5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0.0 -0.0105 0.1745" rpy="0 0 0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="2.443460952792061" effort="110"/>
  </joint>
  <joint name="joint_a6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0.0 -0.0707 0.2255" rpy="0 0 0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="3.141592653589793" effort="40"/>
  </joint>
  <joint name="joint_a7" type="revolute">
    <parent link="link_6"/>
    <child link="link_7"/>
    <origin xyz="0.0 0.0705 0.0909" rpy="0 0 0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-3.0543261909900767" upper="3.0543261909900767" velocity="3.141592653589793" effort="40"/>
  </joint>
  <!-- The flange (media flange A), 35 mm beyond link_7: the tool frame of this model. -->
  <link name="link_ee"/>
  <joint name="joint_ee" type="fixed">
    <parent link="link_7"/>
    <child link="link_ee"/>
    <origin xyz="0 0 0.035" rpy="0 0 0"/>
  </joint>
</robot>
