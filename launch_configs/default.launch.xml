<?xml version="1.0"?>
<!-- The default GMAH-ROS graph (the XML twin of default.yaml): the simulator, the coordinator and
     3 robots, each its own process.
       ros2 launch default.launch.xml episodes:=10        (with ROS 2 and gmah_nodes installed)
       gmah-launch launch_configs/default.launch.xml -/-episodes 10 -/-netns -->
<launch>
  <arg name="episodes" default="10" description="episodes the sim runs before it exits (0 = until stopped)"/>
  <arg name="seed" default="0" description="episode e uses layout seed + e; the policies' random streams derive from it too"/>
  <arg name="policy" default="gmah" description="policy of the robots and the coordinator: gmah (the trained pipeline in `checkpoint`), or random"/>
  <arg name="checkpoint" default="$(dirname)/../checkpoints/gmah_trash" description="GMAH pipeline folder (low/, high/, mix/) for policy gmah"/>
  <arg name="action_timeout_ms" default="250" description="sim: how long to wait for a step's actions"/>
  <arg name="subgoal_timeout_ms" default="50" description="robots: how long to wait for a step's subgoal command"/>

  <node pkg="gmah_nodes" exec="sim_node" name="sim" namespace="/" on_exit="shutdown" output="screen">
    <param from="$(dirname)/params/default.yaml"/>
    <param name="episodes" value="$(var episodes)"/>
    <param name="seed" value="$(var seed)"/>
    <param name="action_timeout_ms" value="$(var action_timeout_ms)"/>
  </node>

  <node pkg="gmah_nodes" exec="coordinator_node" name="coordinator" namespace="/" output="screen">
    <param from="$(dirname)/params/default.yaml"/>
    <param name="seed" value="$(var seed)"/>
    <param name="policy" value="$(var policy)"/>
    <param name="checkpoint" value="$(var checkpoint)"/>
  </node>

  <node pkg="gmah_nodes" exec="robot_node" name="robot" namespace="/robot_0" respawn="true" respawn_delay="1.0" output="screen">
    <param from="$(dirname)/params/default.yaml"/>
    <param name="agent_id" value="0"/>
    <param name="seed" value="$(var seed)"/>
    <param name="policy" value="$(var policy)"/>
    <param name="checkpoint" value="$(var checkpoint)"/>
    <param name="subgoal_timeout_ms" value="$(var subgoal_timeout_ms)"/>
  </node>

  <node pkg="gmah_nodes" exec="robot_node" name="robot" namespace="/robot_1" respawn="true" respawn_delay="1.0" output="screen">
    <param from="$(dirname)/params/default.yaml"/>
    <param name="agent_id" value="1"/>
    <param name="seed" value="$(var seed)"/>
    <param name="policy" value="$(var policy)"/>
    <param name="checkpoint" value="$(var checkpoint)"/>
    <param name="subgoal_timeout_ms" value="$(var subgoal_timeout_ms)"/>
  </node>

  <node pkg="gmah_nodes" exec="robot_node" name="robot" namespace="/robot_2" respawn="true" respawn_delay="1.0" output="screen">
    <param from="$(dirname)/params/default.yaml"/>
    <param name="agent_id" value="2"/>
    <param name="seed" value="$(var seed)"/>
    <param name="policy" value="$(var policy)"/>
    <param name="checkpoint" value="$(var checkpoint)"/>
    <param name="subgoal_timeout_ms" value="$(var subgoal_timeout_ms)"/>
  </node>
</launch>
