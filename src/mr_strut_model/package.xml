<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mr_strut_model</name>
  <version>0.1.0</version>
  <description>MR landing-gear strut model (Batterbee et al. 2007), effects, identification, diagnosis, bag I/O, observer and replay nodes, and the mr-strut workbench CLI.</description>
  <maintainer email="maintainers@example.com">MR strut maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- no rosdep key: rosbags, mcap, plotly, backports.zstd (Python < 3.14) come from pip (setup.py install_requires) -->
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
