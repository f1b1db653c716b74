<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- gmah_msgs: the interfaces of the GMAH-ROS node graph. Build with colcon in a ROS 2 workspace;
     the Rust crate in this folder (Cargo.toml, src/) mirrors the same .msg files. -->
<package format="3">
  <name>gmah_msgs</name>
  <version>0.1.0</version>
  <description>Messages of GMAH-ROS: grid state, observations, actions, subgoal status and commands, episode statistics and the goal mixer's joint value.</description>
  <maintainer email="gmah-ros@example.org">GMAH-ROS maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
