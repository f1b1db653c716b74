# gmah_msgs: ROS 2 interface package (colcon build --packages-select gmah_msgs).
cmake_minimum_required(VERSION 3.8)
project(gmah_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/GridState.msg"
  "msg/Observation.msg"
  "msg/Action.msg"
  "msg/SubgoalStatus.msg"
  "msg/SubgoalCommand.msg"
  "msg/EpisodeStats.msg"
  "msg/JointGoalValue.msg"
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
