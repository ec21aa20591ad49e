<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mkm_ros</name>
  <version>0.1.0</version>
  <description>Crash-test bench: a lumped-mass Multiple Kelvin Model of a vehicle crumple zone, fitted to measured crash data with particle swarm optimisation, simulated, logged to MCAP and diagnosed over ROS 2.</description>
  <maintainer email="maintainers@mkm-ros.org">mkm_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <!-- rosdep keys of rosdistro's rosdep/python.yaml -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- pip-only, no rosdep key exists: mcap, zstandard (MCAP recording), dask, distributed
       (mkm study / campaign), rosbags (MCAP decoding), pysindy (the diagnosis' discovery).
       They are pinned in requirements.txt:
       `pip install -r requirements.txt` (scripts/setup.sh does it in .venv). -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
