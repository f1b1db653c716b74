#!/usr/bin/env python3
"""Real ROS 2 (rclpy) inspects a live GMAH-ROS graph, as `ros2 node list`, `ros2 topic list -t`,
`ros2 topic info -v` and `ros2 param list/get/set/describe` would, reads /rosout, and watches the
graph leave.

Checks: rclpy lists our five nodes; every topic of the graph (and the standard visualization
topics, /rosout, /parameter_events) with its ROS type; per topic the publisher and subscription
counts, the publishing node names and the QoS of SPEC 4.2; every endpoint of ours carries the
RIHS01 type hash rosidl wrote for its type (never INVALID). Parameters: list, get, describe
(descriptions, ranges, read-only flags), a set of a run-time parameter that takes effect, and sets
that are refused with a reason (read-only, out of range, wrong type, unknown). /rosout carries
our nodes' log lines; a successful set is published on /parameter_events. `gmah-topic info -v`
names rclpy's node. After a clean shutdown every endpoint of ours leaves rclpy's graph well
before the 50 s lease would expire it (the time it took is printed).

Run inside a network namespace (scripts/netns-run), with ROS_DOMAIN_ID set.
"""

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import common
import ros2_common as rc
from common import log

from rcl_interfaces.msg import Log, Parameter, ParameterEvent, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import (  # noqa: E402
    DescribeParameters,
    GetParameters,
    GetParameterTypes,
    ListParameters,
    SetParameters,
)
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy  # noqa: E402

LEASE_S = 50.0


def rosidl_hash(ros_type):
    """The RIHS01 hash rosidl wrote for `pkg/msg/Type` (or `pkg/srv/Type`) into its JSON."""
    pkg, kind, name = ros_type.split("/")
    for prefix in os.environ["AMENT_PREFIX_PATH"].split(os.pathsep):
        path = pathlib.Path(prefix, "share", pkg, kind, f"{name}.json")
        if path.exists():
            hashes = json.loads(path.read_text())["type_hashes"]
            return next(h["hash_string"] for h in hashes if h["type_name"] == ros_type)
    raise FileNotFoundError(f"no share/{pkg}/msg/{name}.json under AMENT_PREFIX_PATH")


def call(peer, client, request, timeout=10.0):
    if not client.wait_for_service(timeout_sec=timeout):
        return None
    future = client.call_async(request)
    peer.spin_until(future.done, timeout, f"a response from {client.srv_name}")
    return future.result() if future.done() else None


def pvalue(value):
    v = ParameterValue()
    if isinstance(value, bool):
        v.type, v.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        v.type, v.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        v.type, v.double_value = ParameterType.PARAMETER_DOUBLE, value
    else:
        v.type, v.string_value = ParameterType.PARAMETER_STRING, value
    return v


def plain(v):
    return {
        ParameterType.PARAMETER_NOT_SET: None,
        ParameterType.PARAMETER_BOOL: v.bool_value,
        ParameterType.PARAMETER_INTEGER: v.integer_value,
        ParameterType.PARAMETER_DOUBLE: v.double_value,
        ParameterType.PARAMETER_STRING: v.string_value,
        ParameterType.PARAMETER_STRING_ARRAY: list(v.string_array_value),
    }.get(v.type, f"<type {v.type}>")


def check_graph(peer, fails, extra_readers=None):
    """`extra_readers`: rclpy's own subscriptions per topic, on top of the graph's."""
    want_types = {t: f"gmah_msgs/msg/{ty}" for t, ty in rc.TOPICS.items()}
    want_types.update(rc.VIZ_TOPICS)
    want_types["/rosout"] = "rcl_interfaces/msg/Log"
    want_types["/parameter_events"] = "rcl_interfaces/msg/ParameterEvent"
    listed = {}

    def all_listed():
        listed.clear()
        listed.update({n: t for n, t in peer.node.get_topic_names_and_types()})
        return all(t in listed for t in want_types)

    peer.spin_until(all_listed, 20, "every topic in `topic list`")
    for topic, ty in want_types.items():
        fails.check(listed.get(topic) == [ty], f"`topic list -t`: {topic} [{ty}] (got {listed.get(topic)})")

    # topic info -v: who publishes and subscribes, with which QoS and type hash.
    readers = {"/sim/state": 1, "/sim/episode_stats": 0, "/coordinator/q_tot": 0}
    pubs = {"/sim/state": "sim", "/sim/episode_stats": "sim", "/coordinator/q_tot": "coordinator"}
    for i in range(rc.N_ROBOTS):
        readers[f"/robot_{i}/observation"] = 2
        readers[f"/robot_{i}/action"] = 1
        readers[f"/robot_{i}/subgoal_status"] = 1
        # The robot only: the sim reads the subgoals (for the markers' text) only while
        # /sim/markers has a reader, and nothing here reads it (issue 18).
        readers[f"/robot_{i}/subgoal"] = 1
        pubs[f"/robot_{i}/observation"] = "sim"
        pubs[f"/robot_{i}/action"] = "robot"
        pubs[f"/robot_{i}/subgoal_status"] = "robot"
        pubs[f"/robot_{i}/subgoal"] = "coordinator"
    for topic in rc.VIZ_TOPICS:
        readers[topic] = 0
        pubs[topic] = "sim"
    for topic, n in (extra_readers or {}).items():
        readers[topic] += n

    def counts_settled():
        return all(
            len(peer.node.get_publishers_info_by_topic(t)) >= 1
            and len(peer.node.get_subscriptions_info_by_topic(t)) >= n
            for t, n in readers.items()
        )

    def attributed():
        # rclpy names an endpoint's node once it has our ros_discovery_info for its participant.
        return all(
            info.node_name in {name for _, name in rc.NODES}
            for t in readers
            for info in peer.node.get_publishers_info_by_topic(t)
        )

    started = time.time()
    peer.spin_until(counts_settled, 20, "every endpoint in `topic info`")
    peer.spin_until(attributed, 20, "every publisher attributed to its node")
    log(f"endpoints discovered and attributed to their nodes after {time.time() - started:.2f} s")
    nodes = rc.our_nodes(peer)
    fails.check(nodes == rc.NODES, f"`node list` shows our 5 nodes (missing {sorted(rc.NODES - nodes)})")
    ours = {name for _, name in rc.NODES}
    invalid, endpoints = [], 0
    for topic, ty in want_types.items():
        expected_hash = rosidl_hash(ty)
        p_infos = peer.node.get_publishers_info_by_topic(topic)
        s_infos = peer.node.get_subscriptions_info_by_topic(topic)
        for info in p_infos + s_infos:
            if info.node_name in ours:
                endpoints += 1
                got = rc.hash_text(info)
                if got != expected_hash:
                    invalid.append(f"{topic} {info.endpoint_type.name} of {info.node_namespace}/{info.node_name}: {got}")
        if topic not in readers:
            continue
        p_nodes = sorted({p.node_name for p in p_infos})
        fails.check(
            len(p_infos) == 1 and p_nodes == [pubs[topic]],
            f"`topic info -v {topic}`: 1 publisher, node {pubs[topic]} (got {p_nodes})",
        )
        fails.check(
            len(s_infos) == readers[topic],
            f"`topic info -v {topic}`: {readers[topic]} subscriptions (got {len(s_infos)})",
        )
        if p_infos:
            q = p_infos[0].qos_profile
            best_effort = topic == "/coordinator/q_tot"
            latched = topic == "/sim/episode_stats" or topic in rc.VIZ_TOPICS
            fails.check(
                q.reliability == (ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE)
                and q.durability == (DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE),
                f"{topic} publisher QoS {q.reliability.name}/{q.durability.name}",
            )
    # The parameter services' request readers and reply writers (hidden from `topic list`) carry
    # the service's hash, as rclcpp's do.
    services = ["list_parameters", "get_parameters", "get_parameter_types", "describe_parameters",
                "set_parameters", "set_parameters_atomically"]
    srv_bad, srv_n = [], 0
    for ns, name in sorted(rc.NODES):
        fqn = f"{ns.rstrip('/')}/{name}"
        for svc in services:
            ty = "rcl_interfaces/srv/" + "".join(w.capitalize() for w in svc.split("_"))
            want = rosidl_hash(ty)
            infos = (peer.node.get_subscriptions_info_by_topic(f"rq{fqn}/{svc}Request", no_mangle=True)
                     + peer.node.get_publishers_info_by_topic(f"rr{fqn}/{svc}Reply", no_mangle=True))
            srv_n += len(infos)
            srv_bad += [f"{fqn}/{svc}: {rc.hash_text(i)}" for i in infos if rc.hash_text(i) != want]
    fails.check(srv_n == 2 * len(services) * len(rc.NODES) and not srv_bad,
                f"the {srv_n} parameter-service endpoints of ours carry their service's RIHS01 hash {srv_bad[:3]}")
    log(f"type hashes of {endpoints} endpoints of ours checked; example: /sim/state {rosidl_hash('gmah_msgs/msg/GridState')}")
    # 3 robots x 4 + coordinator 3 + 3 x 3 + sim 3 + 3 + 3 x 3 + each node's /rosout and
    # /parameter_events writers (5 x 2), at least.
    fails.check(endpoints >= 42 and not invalid, f"all {endpoints} endpoints of ours carry rosidl's RIHS01 hash ({invalid[:6]})")


def check_rosout(peer, fails, seen):
    def summaries():
        return [m for m in seen if m.name == "sim" and m.msg.startswith("episode ") and m.level == Log.INFO]

    peer.spin_until(lambda: len(summaries()) >= 2, 20, "two episode summaries of the sim on /rosout")
    names = sorted({m.name for m in seen})
    fails.check(len(summaries()) >= 2, f"/rosout carries the sim's episode summaries at INFO ({len(seen)} lines from {names})")
    if summaries():
        log(f"/rosout: {summaries()[-1].msg[:100]}...")
    fails.check(
        any(m.name == "robot" and "episode" in m.msg for m in seen),
        "/rosout carries the robots' episode lines",
    )


def check_parameters(peer, fails):
    node = peer.node
    sim = "/sim"
    # What `ros2 param set` watchers see: rclcpp nodes publish each change on /parameter_events.
    events = []
    node.create_subscription(ParameterEvent, "/parameter_events", events.append, rc.qos(depth=1000))
    ls = call(peer, node.create_client(ListParameters, f"{sim}/list_parameters"), ListParameters.Request())
    names = list(ls.result.names) if ls else []
    fails.check(
        {"episodes", "seed", "action_timeout_ms", "use_sim_time"} <= set(names),
        f"`param list /sim`: {names}",
    )
    get = call(peer, node.create_client(GetParameters, f"{sim}/get_parameters"),
               GetParameters.Request(names=["episodes", "seed", "action_timeout_ms", "no_such"]))
    got = [plain(v) for v in get.values] if get else None
    fails.check(got is not None and got[0] == 0 and got[1] == 3 and got[3] is None,
                f"`param get`: episodes 0 (until stopped), seed 3, unknown not set (got {got})")
    types = call(peer, node.create_client(GetParameterTypes, f"{sim}/get_parameter_types"),
                 GetParameterTypes.Request(names=["episodes", "action_timeout_ms"]))
    fails.check(types is not None and list(types.types) == [ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_DOUBLE],
                f"`param get` types: integer, double (got {list(types.types) if types else None})")
    desc = call(peer, node.create_client(DescribeParameters, f"{sim}/describe_parameters"),
                DescribeParameters.Request(names=["episodes", "action_timeout_ms"]))
    if fails.check(desc is not None and len(desc.descriptors) == 2, "`param describe` answers"):
        ep, timeout = desc.descriptors
        log(f"describe episodes: {ep.description!r} read_only={ep.read_only}; action_timeout_ms: {timeout.description!r} "
            f"range {[(r.from_value, r.to_value) for r in timeout.floating_point_range]} read_only={timeout.read_only}")
        fails.check(ep.read_only and len(ep.description) > 10 and ep.integer_range,
                    "episodes: described, a range, read-only (read at start-up)")
        fails.check(not timeout.read_only and len(timeout.description) > 10 and timeout.floating_point_range,
                    "action_timeout_ms: described, a range, settable at run time")
    setter = node.create_client(SetParameters, f"{sim}/set_parameters")
    res = call(peer, setter, SetParameters.Request(parameters=[
        Parameter(name="action_timeout_ms", value=pvalue(400.0)),
        Parameter(name="episodes", value=pvalue(5)),
        Parameter(name="action_timeout_ms", value=pvalue(-1.0)),
        Parameter(name="action_timeout_ms", value=pvalue("fast")),
        Parameter(name="no_such", value=pvalue(1)),
    ]))
    results = [(r.successful, r.reason) for r in res.results] if res else []
    log(f"`param set` results: {results}")
    if fails.check(len(results) == 5, "`param set` answers each parameter"):
        fails.check(results[0][0], f"set action_timeout_ms 400 accepted ({results[0][1]!r})")
        fails.check(not results[1][0] and "read-only" in results[1][1], f"set episodes refused as read-only: {results[1][1]!r}")
        fails.check(not results[2][0] and "range" in results[2][1], f"set action_timeout_ms -1 refused: {results[2][1]!r}")
        fails.check(not results[3][0] and "type" in results[3][1], f"set action_timeout_ms 'fast' refused: {results[3][1]!r}")
        fails.check(not results[4][0] and "no parameter" in results[4][1], f"set no_such refused: {results[4][1]!r}")
    def set_event():
        return [e for e in events if e.node == sim
                and any(p.name == "action_timeout_ms" for p in e.changed_parameters)]

    peer.spin_until(lambda: set_event(), 10, "the ParameterEvent of the set")
    changed = [(p.name, plain(p.value)) for e in set_event() for p in e.changed_parameters]
    fails.check(changed == [("action_timeout_ms", 400.0)],
                f"/parameter_events: {sim} reports action_timeout_ms changed to 400 (got {changed})")
    # (new_parameters events announce declarations, as rclcpp's do; only changes count here.)
    refused = [p.name for e in events if e.node == sim for p in e.changed_parameters
               if p.name in ("episodes", "no_such") or (p.name == "action_timeout_ms" and plain(p.value) != 400.0)]
    fails.check(not refused, f"/parameter_events: no event for the refused sets (got {refused})")
    get = call(peer, node.create_client(GetParameters, f"{sim}/get_parameters"),
               GetParameters.Request(names=["action_timeout_ms", "episodes"]))
    got = [plain(v) for v in get.values] if get else None
    fails.check(got == [400.0, 0], f"`param get` after the set: action_timeout_ms 400, episodes unchanged 0 (got {got})")
    # A robot's parameters too.
    get = call(peer, node.create_client(GetParameters, "/robot_1/robot/get_parameters"),
               GetParameters.Request(names=["agent_id"]))
    got = [plain(v) for v in get.values] if get else None
    fails.check(got == [1], f"`param get /robot_1/robot agent_id` = 1 (got {got})")


def check_gmah_topic(peer, fails):
    """Our gmah-topic, joining late, sees the rclpy participant at its default spin time."""
    import subprocess

    import gmah_msgs.msg as gm

    peer.node.create_publisher(gm.SubgoalStatus, "/rclpy_inspector/status", rc.qos(depth=10))
    peer.spin_for(0.5)
    env = dict(os.environ, RUST_LOG="error,rustdds=off")
    p = subprocess.run([str(common.BIN / "gmah-topic"), "list", "-t"], capture_output=True, text=True, env=env, timeout=60)
    fails.check(p.returncode == 0 and "/rclpy_inspector/status [gmah_msgs/msg/SubgoalStatus]" in p.stdout,
                f"`gmah-topic list -t` (default spin) lists rclpy's publisher ({p.stdout.count(chr(10))} lines, {p.stderr.strip()[-200:]})")
    p = subprocess.run([str(common.BIN / "gmah-topic"), "info", "-v", "/rclpy_inspector/status"], capture_output=True,
                       text=True, env=env, timeout=60)
    # Named from rclpy's ros_discovery_info (rmw_dds_common ParticipantEntitiesInfo).
    fails.check(p.returncode == 0 and "Publisher count: 1" in p.stdout and "Topic type: gmah_msgs/msg/SubgoalStatus" in p.stdout
                and "Node name: rclpy_inspector" in p.stdout and "Node namespace: /" in p.stdout,
                f"`gmah-topic info -v` (default spin) shows rclpy's publisher and its node ({p.stdout.strip()[:300]!r} {p.stderr.strip()[-200:]})")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--logdir", default=None)
    args = ap.parse_args()
    logdir = args.logdir or tempfile.mkdtemp(prefix="ros2-graph-")
    fails = common.Failures()
    graph = common.Graph(logdir)
    peer = None
    try:
        # Episodes until stopped: the check stops the graph itself, to watch it leave.
        graph.default(0, seed=3)
        # rclpy joins the running graph, as a user's `ros2 ...` would (ros2_rclpy_first.py
        # starts rclpy first).
        time.sleep(2.0)
        peer = rc.Peer("rclpy_inspector")
        seen = []
        peer.node.create_subscription(Log, "/rosout", seen.append, rc.qos(transient_local=True, depth=1000))
        check_graph(peer, fails)
        check_rosout(peer, fails, seen)
        check_parameters(peer, fails)
        check_gmah_topic(peer, fails)
        rc.check_clean_leave(graph, peer, fails, LEASE_S / 2, f" (the lease is {LEASE_S:.0f} s)")
    finally:
        graph.stop()
        if peer is not None:
            peer.close()
    return fails.finish(graph)


if __name__ == "__main__":
    sys.exit(main())
