<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>orthocal_ros</name>
  <version>0.1.0</version>
  <description>Online kinematic calibration of parallel mechanisms (Orthoglide) with optimal pose selection (C3 criterion, DETMAX), simulated camera and encoders, MCAP recording and replay.</description>
  <maintainer email="orthocal@example.com">orthocal developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 packages imported by the nodes and msg_bridge -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>control_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- launch/orthocal.launch.xml (ros2 launch orthocal_ros orthocal.launch.xml) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_xml</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>

  <!-- Python dependencies: rosdep keys of ros/rosdistro rosdep/python.yaml -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <!-- pip keys (no Ubuntu package): rosbags, and mcap-ros2-support, which brings mcap;
       neither mcap nor zstandard (which mcap requires) has a rosdep key of its own -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- pip keys as well (not checked against the rosdep index from here): cvxpy with its
       Clarabel and SCS solvers for design/bound.py, dask's distributed for the study's scheduler option -->
  <exec_depend>python3-cvxpy-pip</exec_depend>
  <exec_depend>python3-distributed-pip</exec_depend>

  <!-- colcon test: pytest over test/ (pytest.ini), the same suite as `make test` -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
