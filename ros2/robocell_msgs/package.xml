<?xml version="1.0"?>
<package format="3">
  <name>robocell_msgs</name>
  <version>0.2.0</version>
  <description>Messages and services of robocell's ROS 2 bridge: recovery requests, anomalies.</description>
  <maintainer email="robocell@example.invalid">robocell</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>trajectory_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
