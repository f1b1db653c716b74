#!/usr/bin/env python3
"""Real ROS 2 (rclpy) already runs when our graph starts: rclpy's graph must still be right,
whichever side started first, and must empty again when the graph stops.

Checks: the same `ros2 node list` / `topic list -t` / `topic info -v` view as ros2_graph.py
(five nodes, every topic with its type, publisher and subscription counts, QoS, RIHS01 hashes);
every endpoint of ours (subscriptions too) is attributed to one of our nodes, none is
`_CREATED_BY_BARE_DDS_APP_` or `_NODE_NAME_UNKNOWN_` (except the `/clock` readers ros2-client's
spinner creates without telling its node, see the README); rclpy, subscribed before the graph
started, receives /sim/state from the first step on, every step in order; after a clean shutdown every endpoint of ours leaves rclpy's graph (the time it took is printed).

Run inside a network namespace (scripts/netns-run), with ROS_DOMAIN_ID set.
"""

import argparse
import sys
import tempfile
import time

import common
import ros2_common as rc
import ros2_graph
from common import log

import gmah_msgs.msg as gm  # noqa: E402

# Well below any lease (Fast DDS would drop a silent participant only after its lease): only a
# processed dispose removes the endpoints this fast. The target is 2 s; the time taken is
# printed.
LEAVE_WAIT_S = 10.0


def unattributed(peer):
    """Endpoints of ours rclpy cannot name a node of ours for (rclpy's own excluded)."""
    found = rc.endpoints(peer)
    own = {bytes(i.endpoint_gid)[:12] for _, i in found if i.node_name == peer.node.get_name()}
    ours = {name for _, name in rc.NODES}
    return sorted(
        f"{topic} {info.endpoint_type.name} {info.node_name}"
        for topic, info in found
        if bytes(info.endpoint_gid)[:12] not in own and info.node_name not in ours and topic != "/clock"
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--logdir", default=None)
    args = ap.parse_args()
    logdir = args.logdir or tempfile.mkdtemp(prefix="ros2-rclpy-first-")
    fails = common.Failures()
    graph = common.Graph(logdir)
    peer = None
    try:
        # rclpy first, settled (its initial announcements are over), then our graph.
        peer = rc.Peer("rclpy_first")
        states = []
        peer.node.create_subscription(gm.GridState, "/sim/state", states.append, rc.qos(depth=5000))
        peer.spin_for(1.0)
        started = time.time()
        graph.default(0, seed=5)
        ros2_graph.check_graph(peer, fails, extra_readers={"/sim/state": 1})
        peer.spin_until(lambda: not unattributed(peer), 20, "every endpoint of ours named")
        log(f"rclpy's graph complete {time.time() - started:.2f} s after our nodes started")
        bad = unattributed(peer)
        fails.check(not bad, f"every endpoint of ours is attributed to one of our nodes ({len(bad)} not: {bad[:6]})")

        peer.spin_until(lambda: len(states) >= 10, 20, "/sim/state samples")
        seen = [(m.episode, m.step) for m in states]
        # Episodes until stopped; within each episode the steps go 0, 1, 2, ...
        in_order = all(b == (a[0], a[1] + 1) or b == (a[0] + 1, 0) for a, b in zip(seen, seen[1:]))
        fails.check(len(seen) >= 10 and seen[0] == (0, 0) and in_order,
                    f"rclpy receives /sim/state from episode 0 step 0, every step in order ({len(seen)} samples, first {seen[:3]})")

        rc.check_clean_leave(graph, peer, fails, LEAVE_WAIT_S)
    finally:
        graph.stop()
        if peer is not None:
            peer.close()
    return fails.finish(graph)


if __name__ == "__main__":
    sys.exit(main())
