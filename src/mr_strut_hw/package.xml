<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mr_strut_hw</name>
  <version>0.1.0</version>
  <description>Hardware node for the MR strut rig: current amplifier and DAQ (NI-DAQmx), sim twin backend, campaign protocols and the rosbag2 recorder.</description>
  <maintainer email="maintainers@example.com">MR strut maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>mr_strut_model</exec_depend>
  <exec_depend>mr_strut_controller</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- launch/rig.launch.py, for users who have ros2 launch -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- the nidaq backend only: nidaqmx from pip (extra "nidaq"; no rosdep key) -->
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
