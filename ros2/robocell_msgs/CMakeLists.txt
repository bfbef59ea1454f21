cmake_minimum_required(VERSION 3.8)
project(robocell_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(nav_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ViaPoint.msg"
  "msg/Anomaly.msg"
  "srv/PlanRecovery.srv"
  DEPENDENCIES std_msgs geometry_msgs nav_msgs trajectory_msgs
)

ament_package()
