"""Shared pieces of the real-ROS 2 checks (rclpy on rmw_fastrtps_cpp from the PyPI wheels, with
gmah_msgs built from msgs/ by scripts/ros2-venv): an rclpy node on the check's domain, spinning
until a condition holds, and the expected graph.

The Rust tests in tests/interop_ros2.rs start each check inside its own network namespace with
ROS_DOMAIN_ID, AMENT_PREFIX_PATH and RMW_IMPLEMENTATION set.
"""

import time

import common  # noqa: F401  (its SIGTERM handler: a timed-out check still stops its graph)
from common import log

import rclpy  # noqa: E402
from rclpy.qos import (  # noqa: E402
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

N_ROBOTS = 3

# ROS name -> gmah_msgs type, the graph of SPEC 4.2.
TOPICS = {
    "/sim/state": "GridState",
    "/sim/episode_stats": "EpisodeStats",
    "/coordinator/q_tot": "JointGoalValue",
}
for _i in range(N_ROBOTS):
    TOPICS[f"/robot_{_i}/observation"] = "Observation"
    TOPICS[f"/robot_{_i}/action"] = "Action"
    TOPICS[f"/robot_{_i}/subgoal_status"] = "SubgoalStatus"
    TOPICS[f"/robot_{_i}/subgoal"] = "SubgoalCommand"

# The standard visualization topics the sim publishes (ROS name -> ROS type).
VIZ_TOPICS = {
    "/sim/map": "nav_msgs/msg/OccupancyGrid",
    "/sim/markers": "visualization_msgs/msg/MarkerArray",
    "/sim/robot_poses": "geometry_msgs/msg/PoseArray",
}

# (namespace, name) of every node of the default graph.
NODES = {("/", "sim"), ("/", "coordinator")} | {(f"/robot_{i}", "robot") for i in range(N_ROBOTS)}


def qos(reliable=True, transient_local=False, depth=256):
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE,
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
    )


class Peer:
    """One rclpy context and node on the check's domain (ROS_DOMAIN_ID from the environment)."""

    def __init__(self, name):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_for(self, seconds):
        end = time.time() + seconds
        while time.time() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.time())))

    def spin_until(self, condition, timeout, what):
        """Spins until `condition()` is true; returns whether it became true within `timeout`."""
        end = time.time() + timeout
        while time.time() < end:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        ok = condition()
        if not ok:
            log(f"gave up waiting for {what} after {timeout:.0f} s")
        return ok

    def close(self):
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
        rclpy.shutdown(context=self.context)


def our_nodes(peer):
    return {(ns, name) for name, ns in peer.node.get_node_names_and_namespaces()} & NODES


def hash_text(info):
    """`RIHS01_<hex>` of an endpoint (what `ros2 topic info -v` prints), or `INVALID`."""
    return str(info.topic_type_hash)


def endpoints(peer):
    """Every endpoint rclpy's graph holds on a topic: (topic, info)."""
    out = []
    for topic, _ in peer.node.get_topic_names_and_types():
        for info in peer.node.get_publishers_info_by_topic(topic) + peer.node.get_subscriptions_info_by_topic(topic):
            out.append((topic, info))
    return out


def our_endpoints(peer):
    """How many endpoints of participants other than rclpy's own the graph holds: ours, whatever
    rclpy names their node (`_NODE_NAME_UNKNOWN_` once our nodes said they left)."""
    found = endpoints(peer)
    own = {bytes(i.endpoint_gid)[:12] for _, i in found if i.node_name == peer.node.get_name()}
    return sum(1 for _, i in found if bytes(i.endpoint_gid)[:12] not in own)


def check_clean_leave(graph, peer, fails, wait_s, note=""):
    """Stops `graph` with SIGINT and checks that every endpoint and node of ours leaves rclpy's
    graph within `wait_s` seconds (`note` is appended to the log line)."""
    before = our_endpoints(peer)
    stopped = time.time()
    graph.stop()
    log(f"graph stopped (SIGINT); {before} endpoints of ours in rclpy's graph")
    gone = peer.spin_until(lambda: our_endpoints(peer) == 0, wait_s, "our endpoints to leave")
    took = time.time() - stopped
    log(f"our endpoints left rclpy's graph {took:.2f} s after SIGINT{note}")
    fails.check(gone and before > 0, f"after a clean shutdown every endpoint of ours left rclpy's graph ({took:.2f} s)")
    fails.check(not our_nodes(peer), "`node list` no longer shows our nodes")
