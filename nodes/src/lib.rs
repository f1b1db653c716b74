//! `gmah_nodes`: the ROS 2 node graph of GMAH-ROS on ros2-client and tokio (SPEC 4).
//!
//! - [`ros_args`], [`params`]: ROS 2 command lines and params files; [`duration`]: timeouts
//!   from user input, range-checked.
//! - [`transport`]: domain, loopback-only participant, topic names and per-topic QoS.
//! - [`node`]: what every node process shares (logger, spinner, inbox, rosout, shutdown).
//! - [`policy`]: the policies behind traits (`random`), and the subgoal schedule; [`gmah`]:
//!   the trained GMAH pipeline behind the same traits.
//! - [`lockstep`]: the per-step protocol state of the sim, robot and coordinator nodes;
//!   [`decision_stats`]: how long the robots' and the coordinator's decisions take.
//! - [`launch`]: launch files and the process supervisor of `gmah-launch` (the binary only parses
//!   its command line).
//! - [`mcap_scan`]: a bounds-checked walk over an MCAP file before anything reads it.
//! - [`ros_types`]: the standard ROS 2 types we use and every wire type's REP 2011 hash;
//!   [`viz`]: the world as OccupancyGrid / MarkerArray / PoseArray for RViz2 and Foxglove.
//! - [`step_trace`]: per-step marks of every node, for `scripts/bench-lockstep`.
//! - [`tap`]: in-graph recording (each node writes what it publishes; `gmah-launch --record`).
//!
//! Binaries: `sim_node`, `robot_node`, `coordinator_node`, `gmah-launch`.

pub mod decision_stats;
pub mod duration;
pub mod gmah;
pub mod graph;
pub mod launch;
pub mod lockstep;
pub mod mcap_scan;
pub mod node;
pub mod param_server;
pub mod params;
pub mod policy;
pub mod reference;
pub mod ros_args;
pub mod ros_types;
pub mod step_trace;
pub mod tap;
pub mod transport;
pub mod viz;
