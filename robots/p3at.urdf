<?xml version="1.0"?>
<!--
  Pioneer 3-AT with a Hokuyo UTM-30LX and a Stereolabs ZED, as the echelon
  simulator reads it (drivers/sim/src/robot.rs). Pre-expanded: no xacro.

  Frames follow REP-103: x forward, y left, z up. base_link lies on the ground
  under the centre of the axles, as in the vendor's description.

  Sources (the device facts are in docs/protocols.md §1.7, §2.7, §3.5):
    [AMR]   MobileRobots/amr-ros-config description/urdf/pioneer3at.urdf
            (commit 12dc9bce): wheel, axle and hub joints, wheel cylinder, masses,
            top plate, wheel contact parameters.
    [ARIA]  ARIA p3at.p / p3at-sh.p parameters (AriaCoda params/, and
            allenh1/p2os robot_params.cpp p3at_params): RobotLength 626 mm,
            RobotWidth 505 mm (front/rear 313 mm), MaxVelocity 1200 mm/s,
            MaxRVelocity 300 deg/s.
    [NK]    nkoenig/pioneer3at_demo p3at_description/urdf/pioneer3at.urdf.xacro:
            Hokuyo on base_link at xyz="0.13 0 0.32".
    [SCIP]  Hokuyo SCIP 2.0 spec and a UTM-30LX-EW PP reply: ARES 1440, AMIN 0,
            AMAX 1080, AFRT 540 (1081 steps, +-135 deg, 0.25 deg/step),
            DMIN 23 mm, SCAN 2400 rpm (25 ms, 40 Hz); 30 m guaranteed range.
    [GZT]   osrf/gazebo_tutorials ros_gzplugins: ray/camera sensor blocks; range
            noise stddev 0.01 m for the Hokuyo's +-30 mm accuracy (3 sigma).
    [ZED]   Stereolabs support article 360007395634: HD720 FOV 85 x 54 deg,
            baseline 0.12 m, sharp from 0.28 m.
    [T5.2]  The thesis, Table 5.2 (the Pioneer experiment, docs/algorithms.md §5):
            camera 0.5-6 m, Ts = 33.3 ms, range sigma 0.05 m, bearing and
            heading sigma 0.5 deg.
    [GZDD]  gazebosim/gz-sim src/systems/diff_drive/DiffDrive.hh: the
            <plugin> parameters below.
    [SDF17] sdformat.org "Custom elements and attributes" (SDFormat 1.7,
            libsdformat 9): namespaced elements are preserved, not rejected.
-->
<robot name="p3at" xmlns:echelon="urn:echelon:urdf:1">

  <material name="pioneer_red"><color rgba="0.72 0.05 0.05 1"/></material>
  <material name="wheel_black"><color rgba="0.12 0.12 0.12 1"/></material>
  <material name="sensor_grey"><color rgba="0.35 0.35 0.38 1"/></material>

  <!-- ================================================================ body -->
  <link name="base_link">
    <!-- 21.5 kg = 18.6 kg robot + 3 batteries x 2.4 kg - 4 wheels x 1.4 kg
         - top plate 0.1 kg; inertia as [AMR] (its inertial origin has y = -0.1,
         which we do not copy: the body is symmetric). -->
    <inertial>
      <origin xyz="0 0 0.177" rpy="0 0 0"/>
      <mass value="21.5"/>
      <inertia ixx="0.3338" ixy="0" ixz="0" iyy="0.4783" iyz="0" izz="0.3338"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.16" rpy="0 0 0"/>
      <geometry><box size="0.626 0.505 0.22"/></geometry>
      <material name="pioneer_red"/>
    </visual>
    <!-- The footprint: the overall 626 x 505 mm of [ARIA] (wheels included,
         front/rear 313 mm, so centred on the axles in x), from 5 cm above the
         ground up to the top plate (0.27 m). The simulator reads length (x),
         width (y) and the centre's x from this box. -->
    <collision>
      <origin xyz="0 0 0.16" rpy="0 0 0"/>
      <geometry><box size="0.626 0.505 0.22"/></geometry>
    </collision>
  </link>

  <!-- Top plate: the sensor mounting surface, 0.274 m above the ground [AMR]. -->
  <link name="top_plate"/>
  <joint name="top_plate_joint" type="fixed">
    <origin xyz="0.003 0 0.274" rpy="0 0 0"/>
    <parent link="base_link"/>
    <child link="top_plate"/>
  </joint>

  <!-- ============================================================== wheels
       Wheel centres [AMR]: axles at x = 0.135 (front) / -0.134 (back),
       y = +-0.156, z = 0.111; the hub adds 0.041 in y, so y = +-0.197 and the
       geometric track is 0.394 m (skid steer: the effective track is larger,
       calibrate it on the robot). Cylinder r = 0.111 m, width 0.075 m, 1.2 kg
       [AMR]; inertia is that of a solid cylinder of those numbers.
       Wheel speed limit: v_max / r = 1.2 m/s / 0.111 m = 10.811 rad/s
       ([ARIA] MaxVelocity), so <limit velocity> x radius = v_max. -->
  <link name="p3at_front_left_wheel">
    <inertial>
      <mass value="1.2"/>
      <inertia ixx="0.0042588" ixy="0" ixz="0" iyy="0.0073926" iyz="0" izz="0.0042588"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
      <geometry><cylinder radius="0.111" length="0.075"/></geometry>
      <material name="wheel_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
      <geometry><cylinder radius="0.111" length="0.075"/></geometry>
    </collision>
  </link>
  <joint name="front_left_wheel_joint" type="continuous">
    <origin xyz="0.135 0.197 0.111" rpy="0 0 0"/>
    <parent link="base_link"/>
    <child link="p3at_front_left_wheel"/>
    <axis xyz="0 1 0"/>
    <limit effort="100" velocity="10.811"/>
  </joint>

  <link name="p3at_front_right_wheel">
    <inertial>
      <mass value="1.2"/>
      <inertia ixx="0.0042588" ixy="0" ixz="0" iyy="0.0073926" iyz="0" izz="0.0042588"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
      <geometry><cylinder radius="0.111" length="0.075"/></geometry>
      <material name="wheel_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
      <geometry><cylinder radius="0.111" length="0.075"/></geometry>
    </collision>
  </link>
  <joint name="front_right_wheel_joint" type="continuous">
    <origin xyz="0.135 -0.197 0.111" rpy="0 0 0"/>
    <parent link="base_link"/>
    <child link="p3at_front_right_wheel"/>
    <axis xyz="0 1 0"/>
    <limit effort="100" velocity="10.811"/>
  </joint>

  <link name="p3at_back_left_wheel">
    <inertial>
      <mass value="1.2"/>
      <inertia ixx="0.0042588" ixy="0" ixz="0" iyy="0.0073926" iyz="0" izz="0.0042588"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
      <geometry><cylinder radius="0.111" length="0.075"/></geometry>
      <material name="wheel_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
      <geometry><cylinder radius="0.111" length="0.075"/></geometry>
    </collision>
  </link>
  <joint name="back_left_wheel_joint" type="continuous">
    <origin xyz="-0.134 0.197 0.111" rpy="0 0 0"/>
    <parent link="base_link"/>
    <child link="p3at_back_left_wheel"/>
    <axis xyz="0 1 0"/>
    <limit effort="100" velocity="10.811"/>
  </joint>

  <link name="p3at_back_right_wheel">
    <inertial>
      <mass value="1.2"/>
      <inertia ixx="0.0042588" ixy="0" ixz="0" iyy="0.0073926" iyz="0" izz="0.0042588"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
      <geometry><cylinder radius="0.111" length="0.075"/></geometry>
      <material name="wheel_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
      <geometry><cylinder radius="0.111" length="0.075"/></geometry>
    </collision>
  </link>
  <joint name="back_right_wheel_joint" type="continuous">
    <origin xyz="-0.134 -0.197 0.111" rpy="0 0 0"/>
    <parent link="base_link"/>
    <child link="p3at_back_right_wheel"/>
    <axis xyz="0 1 0"/>
    <limit effort="100" velocity="10.811"/>
  </joint>

  <!-- Wheel contact as in [AMR] (Gazebo only; the echelon simulator ignores it). -->
  <gazebo reference="p3at_front_left_wheel">
    <kp>1000000.0</kp><kd>100.0</kd><mu1>10.0</mu1><mu2>1.0</mu2><fdir1>0 1 0</fdir1>
  </gazebo>
  <gazebo reference="p3at_front_right_wheel">
    <kp>1000000.0</kp><kd>100.0</kd><mu1>10.0</mu1><mu2>1.0</mu2><fdir1>0 1 0</fdir1>
  </gazebo>
  <gazebo reference="p3at_back_left_wheel">
    <kp>1000000.0</kp><kd>100.0</kd><mu1>10.0</mu1><mu2>1.0</mu2><fdir1>0 1 0</fdir1>
  </gazebo>
  <gazebo reference="p3at_back_right_wheel">
    <kp>1000000.0</kp><kd>100.0</kd><mu1>10.0</mu1><mu2>1.0</mu2><fdir1>0 1 0</fdir1>
  </gazebo>

  <!-- ========================================================= drive, limits
       The body-velocity limits live here, in gz-sim's DiffDrive system [GZDD],
       so the same file drives the robot in Gazebo with the same limits.
       The echelon loader reads: left_joint / right_joint (which wheels are
       driven, which side), wheel_separation and wheel_radius (must agree with
       the wheel joints and cylinders above to 1 mm), and the limits:
         v_max = 1.2 m/s     [ARIA] MaxVelocity 1200 mm/s (= wheel limit x r)
         v_min = -1.2 m/s    VEL takes a signed speed; ARIA's parameter file
                             has no separate reverse limit (inference)
         w_max = 5.235988 rad/s  [ARIA] MaxRVelocity 300 deg/s; below the
                             wheels' own 2 x 1.2 / 0.394 = 6.09 rad/s.
       These are what the firmware allows, not what a controller should ask
       for: controllers keep their own, smaller limits. -->
  <gazebo>
    <plugin filename="gz-sim-diff-drive-system" name="gz::sim::systems::DiffDrive">
      <left_joint>front_left_wheel_joint</left_joint>
      <left_joint>back_left_wheel_joint</left_joint>
      <right_joint>front_right_wheel_joint</right_joint>
      <right_joint>back_right_wheel_joint</right_joint>
      <wheel_separation>0.394</wheel_separation>
      <wheel_radius>0.111</wheel_radius>
      <min_linear_velocity>-1.2</min_linear_velocity>
      <max_linear_velocity>1.2</max_linear_velocity>
      <min_angular_velocity>-5.235988</min_angular_velocity>
      <max_angular_velocity>5.235988</max_angular_velocity>
    </plugin>
  </gazebo>

  <!-- =============================================================== laser
       Hokuyo UTM-30LX on the top plate: x = 0.13, z = 0.32 in base_link as
       [NK] (0.003 + 0.127, 0.274 + 0.046). The box is the scanner's
       60 x 60 x 87 mm housing (approximate), standing on the plate. -->
  <link name="laser">
    <inertial>
      <mass value="0.37"/>
      <inertia ixx="0.00034" ixy="0" ixz="0" iyy="0.00034" iyz="0" izz="0.00022"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.0025" rpy="0 0 0"/>
      <geometry><box size="0.06 0.06 0.087"/></geometry>
      <material name="sensor_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.0025" rpy="0 0 0"/>
      <geometry><box size="0.06 0.06 0.087"/></geometry>
    </collision>
  </link>
  <joint name="laser_joint" type="fixed">
    <origin xyz="0.127 0 0.046" rpy="0 0 0"/>
    <parent link="top_plate"/>
    <child link="laser"/>
  </joint>

  <!-- Beams [SCIP]: steps 0..1080 = 1081 beams from -135 to +135 deg
       (2.35619449 rad), counter-clockwise about the laser's +z, 0 = +x;
       0.25 deg apart. Range 0.023 m (DMIN) to 30 m (guaranteed; DMAX is 60 m).
       40 Hz (2400 rpm). Noise [GZT]: gaussian, stddev 0.01 m. -->
  <gazebo reference="laser">
    <sensor type="ray" name="hokuyo">
      <pose>0 0 0 0 0 0</pose>
      <always_on>true</always_on>
      <visualize>false</visualize>
      <update_rate>40</update_rate>
      <ray>
        <scan>
          <horizontal>
            <samples>1081</samples>
            <resolution>1</resolution>
            <min_angle>-2.35619449</min_angle>
            <max_angle>2.35619449</max_angle>
          </horizontal>
        </scan>
        <range>
          <min>0.023</min>
          <max>30.0</max>
          <resolution>0.001</resolution>
        </range>
        <noise>
          <type>gaussian</type>
          <mean>0.0</mean>
          <stddev>0.01</stddev>
        </noise>
      </ray>
    </sensor>
  </gazebo>

  <!-- ============================================================== camera
       ZED stereo camera, link at the centre between the two lenses (x along
       the optical axes), on a mast 8 cm behind the laser: straight behind the
       laser lies in its 90 deg blind sector, so the mast hides no beam.
       Base frame: x = 0.003 + 0.047 = 0.05, z = 0.274 + 0.176 = 0.45, above
       the laser's top (0.3635). Box: the 175 x 30 x 33 mm housing (approximate). -->
  <link name="camera">
    <inertial>
      <mass value="0.16"/>
      <inertia ixx="0.00042" ixy="0" ixz="0" iyy="0.000027" iyz="0" izz="0.00042"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.033 0.175 0.03"/></geometry>
      <material name="sensor_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.033 0.175 0.03"/></geometry>
    </collision>
  </link>
  <joint name="camera_joint" type="fixed">
    <origin xyz="0.047 0 0.176" rpy="0 0 0"/>
    <parent link="top_plate"/>
    <child link="camera"/>
  </joint>

  <!-- The camera block is ordinary Gazebo [GZT]: HD720 (1280 x 720) with the
       85 deg (1.48353 rad) horizontal FOV of [ZED], 30 Hz (Ts = 33.3 ms of
       [T5.2]), clip from the 0.28 m focus limit to 20 m.
       <echelon:detection> describes what the leader detector delivers, which
       Gazebo has no element for [SDF17]: range limits and noise of range,
       bearing and relative heading, as in [T5.2] (0.5 deg = 0.0087266 rad). The
       detection's field of view is the camera's <horizontal_fov>. -->
  <gazebo reference="camera">
    <sensor type="camera" name="zed">
      <pose>0 0 0 0 0 0</pose>
      <always_on>true</always_on>
      <update_rate>30</update_rate>
      <camera name="zed_left">
        <horizontal_fov>1.48353</horizontal_fov>
        <image>
          <width>1280</width>
          <height>720</height>
          <format>R8G8B8</format>
        </image>
        <clip>
          <near>0.28</near>
          <far>20</far>
        </clip>
      </camera>
      <echelon:detection>
        <echelon:range_min>0.5</echelon:range_min>
        <echelon:range_max>6.0</echelon:range_max>
        <echelon:range_stddev>0.05</echelon:range_stddev>
        <echelon:bearing_stddev>0.0087266</echelon:bearing_stddev>
        <echelon:heading_stddev>0.0087266</echelon:heading_stddev>
      </echelon:detection>
    </sensor>
  </gazebo>

</robot>
