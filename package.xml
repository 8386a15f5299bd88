<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>jointed_motion_ros</name>
  <version>0.1.0</version>
  <description>
    Recovers the 3D joints and rigid part lengths of a moving jointed object
    (person, animal, arm) from 2D keypoints and the depth of one reference joint,
    after J. A. Webb, "Static Analysis of Moving Jointed Objects" (AAAI-80),
    with a robust estimator for real detector noise.
  </description>
  <maintainer email="maintainers@jointed-motion.org">jointed_motion_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every import of jointed_motion_ros/ and launch/ is declared here (test_dependencies.py
       checks it): ROS packages by name, third-party modules by their rosdep key. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- jointed_motion_replay and tools/bagfile.py; rosdep's pip key (no distribution package) -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- the demo's plots (tools/demo.py) -->
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>rosgraph_msgs</test_depend>
  <test_depend>python3-catkin-pkg-modules</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
