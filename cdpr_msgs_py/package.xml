<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cdpr_msgs_py</name>
  <version>0.1.0</version>
  <description>numpy &lt;-&gt; ROS message conversions, topic names, QoS profiles and rosbag2 bag reading / MCAP writing for cdpr_fk.</description>
  <maintainer email="cdpr_fk@example.com">cdpr_fk maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- rviz.py: cable markers, the platform transform -->
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- reads every rosbag2 bag form and writes the MCAP recordings (pip: rosbags) -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <!-- test/test_flake8.py, test/test_pep257.py (the ament_python template's linters) -->
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
