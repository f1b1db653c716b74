# Parameters of the default GMAH-ROS graph, in ROS 2 params-file form (ros2 run ... --ros-args
# --params-file launch_configs/params/default.yaml). Every node reads the `/**` section.
/**:
  ros__parameters:
    # Robot namespaces are /<robot_prefix><i>.
    robot_prefix: robot_
    # A TrashGridConfig file (YAML/JSON); empty = the defaults of SPEC 2.1 (3 robots, 10 x 10).
    env_config: ""
    # DDS stays on 127.0.0.1 unless interfaces are listed here (multi-host).
    network_interfaces: []

/sim:
  ros__parameters:
    # A robot whose action for a step is not in by then does nothing at that step.
    action_timeout_ms: 250.0
    # Wait this long for every robot and the coordinator to be discovered before starting.
    startup_timeout_s: 20.0
    # Settling time after discovery (the first samples after matching can be lost).
    startup_grace_ms: 300.0
    expect_coordinator: true
    # Time to let the last episode's stats reach their readers before exiting.
    linger_ms: 300.0

/coordinator:
  ros__parameters:
    policy: random
    # C: steps before a subgoal is replaced (the paper: 16).
    subgoal_interval: 16
    # The adaptive trigger (GMAH-adapt); false = GMAH-no.
    adaptive: false

/**/robot:
  ros__parameters:
    policy: random
    # A robot that hears no command for a step within this time keeps its current subgoal.
    subgoal_timeout_ms: 50.0
