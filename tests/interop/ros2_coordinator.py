#!/usr/bin/env python3
"""A coordinator of your own in real ROS 2: an rclpy node replaces our coordinator_node. It reads
each robot's /robot_<i>/subgoal_status (and /sim/state, /robot_<i>/observation, as the sim waits
for a coordinator's readers) and answers each status with a gmah_msgs/SubgoalCommand that
follows a schedule of its own. Our robots must obey it.

Checks: for every commanded step that has a next step, the robot's status at step t+1 reports the
subgoal rclpy commanded at step t; no robot ever missed its action (no action timeouts); the sim
finishes its episodes.

Run inside a network namespace (scripts/netns-run), with ROS_DOMAIN_ID set.
"""

import argparse
import sys
import tempfile
import time

import common
import ros2_common as rc
from common import log

import gmah_msgs.msg as gm  # noqa: E402

INTERVAL = gm.SubgoalCommand.REASON_INTERVAL


def commanded(agent, episode, step):
    return (step // 5 + agent + episode) % 4


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--logdir", default=None)
    args = ap.parse_args()
    logdir = args.logdir or tempfile.mkdtemp(prefix="ros2-coord-")
    fails = common.Failures()
    graph = common.Graph(logdir)
    commands, statuses, stats = {}, {}, []
    peer = None
    try:
        # The sim waits (up to its start-up timeout) for a coordinator's readers: rclpy's.
        graph.start("sim", "sim_node", "-p", f"episodes:={args.episodes}", "-p", "seed:=5",
                    "-p", "action_timeout_ms:=3000", "-p", "wait_for_stats_subscriber:=true")
        for i in range(rc.N_ROBOTS):
            graph.start(f"robot_{i}", "robot_node", "-r", f"__ns:=/robot_{i}", "-p", "seed:=5",
                        "-p", "subgoal_timeout_ms:=2000")
        time.sleep(1.0)
        peer = rc.Peer("my_coordinator")
        node = peer.node
        q = rc.qos(depth=64)
        pubs = [node.create_publisher(gm.SubgoalCommand, f"/robot_{i}/subgoal", q) for i in range(rc.N_ROBOTS)]

        def on_status(msg):
            statuses[(msg.agent_id, msg.episode, msg.step)] = msg
            sub = commanded(msg.agent_id, msg.episode, msg.step)
            pubs[msg.agent_id].publish(gm.SubgoalCommand(
                episode=msg.episode, step=msg.step, agent_id=msg.agent_id, subgoal=sub, reason=INTERVAL))
            commands[(msg.agent_id, msg.episode, msg.step)] = sub

        for i in range(rc.N_ROBOTS):
            node.create_subscription(gm.SubgoalStatus, f"/robot_{i}/subgoal_status", on_status, q)
            node.create_subscription(gm.Observation, f"/robot_{i}/observation", lambda m: None, q)
        node.create_subscription(gm.GridState, "/sim/state", lambda m: None, q)
        node.create_subscription(gm.EpisodeStats, "/sim/episode_stats", stats.append, rc.qos(transient_local=True, depth=64))
        done = peer.spin_until(lambda: not graph.alive("sim"), 120, "the sim to finish")
        peer.spin_for(0.5)
        sim_code = graph.wait("sim", timeout=10) if done else None
    finally:
        graph.stop()
        if peer is not None:
            peer.close()
    log(f"rclpy sent {len(commands)} commands for {len(statuses)} statuses")
    fails.check(sim_code == 0, "the sim finished its episodes and exited 0")
    fails.check(len(stats) == args.episodes, f"{args.episodes} episodes completed (stats for {len(stats)})")
    fails.check(all(sum(s.action_timeouts) == 0 for s in stats),
                f"every robot acted at every step (action timeouts {[list(s.action_timeouts) for s in stats]})")
    checked = obeyed = 0
    wrong = []
    for (agent, ep, step), sub in commands.items():
        nxt = statuses.get((agent, ep, step + 1))
        if nxt is None:
            continue  # the episode's last step
        checked += 1
        if nxt.subgoal == sub:
            obeyed += 1
        elif len(wrong) < 5:
            wrong.append(f"robot {agent} episode {ep} step {step}: commanded {sub}, next status {nxt.subgoal}")
    expected = rc.N_ROBOTS * sum(s.steps - 1 for s in stats)
    fails.check(checked == expected, f"a status followed {checked} of the {expected} commanded steps that have a next step")
    fails.check(checked > 0 and obeyed == checked, f"the robots obeyed {obeyed} of {checked} of rclpy's commands {wrong}")
    return fails.finish(graph)


if __name__ == "__main__":
    sys.exit(main())
