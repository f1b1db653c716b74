"""Shared pieces of the interop checks: start and stop the GMAH-ROS node graph, build Cyclone DDS
types from our .msg files (scripts/gen_idl.py), and Cyclone participants on loopback.

Every check runs inside its own network namespace (the Rust tests in tests/interop_*.rs start it
with scripts/netns-run) on its own ROS_DOMAIN_ID, and stops every process it started, by pid.
"""

import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))

import gen_idl  # noqa: E402

# A test harness that times out sends SIGTERM: exit through the `finally` blocks that stop the
# graph, so no node outlives the check.
signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))

BIN = pathlib.Path(os.environ.get("GMAH_BIN_DIR", ROOT / "target" / "release"))
DOMAIN = int(os.environ.get("ROS_DOMAIN_ID", "0"))

# Cyclone on loopback only, with multicast (the namespace's lo has it switched on), so it finds
# RustDDS participants the way they find each other.
CYCLONE_XML = """<CycloneDDS><Domain Id="any"><General>
<Interfaces><NetworkInterface name="lo" multicast="true"/></Interfaces>
<AllowMulticast>true</AllowMulticast>
</General></Domain></CycloneDDS>"""


def cyclone_env():
    """Sets CYCLONEDDS_URI for this process (and children) before cyclonedds is imported."""
    fd, path = tempfile.mkstemp(prefix="cyclone-", suffix=".xml")
    with os.fdopen(fd, "w") as f:
        f.write(CYCLONE_XML)
    os.environ["CYCLONEDDS_URI"] = "file://" + path
    return path


def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


class Graph:
    """The node processes of one run, started with ROS 2 command-line arguments."""

    def __init__(self, logdir):
        self.logdir = pathlib.Path(logdir)
        self.logdir.mkdir(parents=True, exist_ok=True)
        self.procs = {}
        # Fixed, not inherited: the checks parse the nodes' info lines.
        self.env = dict(os.environ, RUST_LOG="warn,rustdds=off,ros2_client=error,gmah_nodes=info")

    def start(self, name, exe, *ros_args, extra_args=()):
        out = open(self.logdir / f"{name}.log", "w")
        cmd = [str(BIN / exe), *extra_args]
        if ros_args:
            cmd += ["--ros-args", *ros_args]
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=self.env)
        self.procs[name] = (proc, out)
        log(f"started {name} (pid {proc.pid}): {' '.join(cmd)}")
        return proc

    def default(self, episodes, seed=1, coordinator=True, robot_params=None, sim_params=()):
        """sim + coordinator (optional) + robots 0..2, as the default launch file has them."""
        sim = ["-p", f"episodes:={episodes}", "-p", f"seed:={seed}"]
        if not coordinator:
            sim += ["-p", "expect_coordinator:=false"]
        self.start("sim", "sim_node", *sim, *sim_params)
        if coordinator:
            self.start("coordinator", "coordinator_node", "-p", f"seed:={seed}")
        for i in range(3):
            params = ["-r", f"__ns:=/robot_{i}", "-p", f"seed:={seed}"]
            params += (robot_params or {}).get(i, [])
            self.start(f"robot_{i}", "robot_node", *params)

    def alive(self, name):
        return self.procs[name][0].poll() is None

    def wait(self, name, timeout):
        return self.procs[name][0].wait(timeout=timeout)

    def log_text(self, name):
        out = self.procs[name][1]
        if not out.closed:
            out.flush()
        return (self.logdir / f"{name}.log").read_text(errors="replace")

    def stop(self):
        """SIGINT every process still running (clean shutdown), then SIGKILL stragglers, by pid."""
        for name, (proc, _) in self.procs.items():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.time() + 5
        for name, (proc, out) in self.procs.items():
            try:
                proc.wait(timeout=max(0.1, deadline - time.time()))
            except subprocess.TimeoutExpired:
                log(f"{name} (pid {proc.pid}) ignored SIGINT; killing it")
                proc.kill()
                proc.wait()
            out.close()

    def dump_logs(self):
        for name in self.procs:
            text = self.log_text(name)
            lines = text.splitlines()
            print(f"----- {name} ({len(lines)} lines, last 15) -----")
            print("\n".join(lines[-15:]))


def types():
    """{Type: Cyclone IdlStruct} built from msgs/msg/*.msg."""
    return gen_idl.cyclone_types()


def xcdr1_qos(reliable=True, transient_local=False, depth=256):
    """QoS matching our topics, and plain CDR (XCDR1) as ROS 2 uses."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100))
        if reliable
        else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


class Failures:
    """Collects failed checks; `finish` prints them and returns the exit code."""

    def __init__(self):
        self.failed = []
        self.passed = 0

    def check(self, ok, what):
        if ok:
            self.passed += 1
            log(f"ok: {what}")
        else:
            self.failed.append(what)
            log(f"FAILED: {what}")
        return ok

    def finish(self, graph=None):
        """The exit code (1 if a check failed); on failure, also the tails of `graph`'s node logs."""
        if self.failed:
            print(f"{len(self.failed)} of {len(self.failed) + self.passed} checks failed:")
            for f in self.failed:
                print(f"  - {f}")
            if graph is not None:
                graph.dump_logs()
            return 1
        print(f"all {self.passed} checks passed")
        return 0
