# The default GMAH-ROS graph: the simulator, the coordinator and 3 robots, each its own process,
# running the committed GMAH checkpoints (checkpoints/gmah_trash; `policy:=random` for the baseline).
#   gmah-launch launch_configs/default.yaml --episodes 10 --seed 0      (run inside a netns here:
#   add --netns)
# ROS 2 YAML launch format; default.launch.xml is the same graph in XML.
launch:
- arg: {name: episodes, default: "10", description: "episodes the sim runs before it exits (0 = until stopped)"}
- arg: {name: seed, default: "0", description: "episode e uses layout seed + e; the policies' random streams derive from it too"}
- arg: {name: policy, default: gmah, description: "policy of the robots and the coordinator: gmah (the trained pipeline in `checkpoint`), or random"}
- arg: {name: checkpoint, default: $(dirname)/../checkpoints/gmah_trash, description: "GMAH pipeline folder (low/, high/, mix/) for policy gmah"}
- arg: {name: action_timeout_ms, default: "250", description: "sim: how long to wait for a step's actions"}
- arg: {name: subgoal_timeout_ms, default: "50", description: "robots: how long to wait for a step's subgoal command"}

- node:
    pkg: gmah_nodes
    exec: sim_node
    name: sim
    namespace: /
    on_exit: shutdown
    output: screen
    param:
    - from: $(dirname)/params/default.yaml
    - {name: episodes, value: $(var episodes)}
    - {name: seed, value: $(var seed)}
    - {name: action_timeout_ms, value: $(var action_timeout_ms)}

- node:
    pkg: gmah_nodes
    exec: coordinator_node
    name: coordinator
    namespace: /
    output: screen
    param:
    - from: $(dirname)/params/default.yaml
    - {name: seed, value: $(var seed)}
    - {name: policy, value: $(var policy)}
    - {name: checkpoint, value: $(var checkpoint)}

- node:
    pkg: gmah_nodes
    exec: robot_node
    name: robot
    namespace: /robot_0
    respawn: "true"
    respawn_delay: 1.0
    output: screen
    param:
    - from: $(dirname)/params/default.yaml
    - {name: agent_id, value: 0}
    - {name: seed, value: $(var seed)}
    - {name: policy, value: $(var policy)}
    - {name: checkpoint, value: $(var checkpoint)}
    - {name: subgoal_timeout_ms, value: $(var subgoal_timeout_ms)}

- node:
    pkg: gmah_nodes
    exec: robot_node
    name: robot
    namespace: /robot_1
    respawn: "true"
    respawn_delay: 1.0
    output: screen
    param:
    - from: $(dirname)/params/default.yaml
    - {name: agent_id, value: 1}
    - {name: seed, value: $(var seed)}
    - {name: policy, value: $(var policy)}
    - {name: checkpoint, value: $(var checkpoint)}
    - {name: subgoal_timeout_ms, value: $(var subgoal_timeout_ms)}

- node:
    pkg: gmah_nodes
    exec: robot_node
    name: robot
    namespace: /robot_2
    respawn: "true"
    respawn_delay: 1.0
    output: screen
    param:
    - from: $(dirname)/params/default.yaml
    - {name: agent_id, value: 2}
    - {name: seed, value: $(var seed)}
    - {name: policy, value: $(var policy)}
    - {name: checkpoint, value: $(var checkpoint)}
    - {name: subgoal_timeout_ms, value: $(var subgoal_timeout_ms)}
