//! `gmah-launch --hosts`: a fleet on a real (emulated) network. Each host is a network namespace
//! joined by a veth pair to a bridge in the launcher's own private namespace, with one address per
//! host; every node gets its host's address as its only DDS interface (`network_interfaces`), so
//! discovery is multicast over the bridge, not loopback. Links can be impaired per host
//! (`--link 'robot_*:loss=5%,rate=1mbit'`): random drops by nftables, bandwidth by `tc tbf`,
//! delay and jitter by `tc netem` where the kernel has `sch_netem`.
//!
//! Nothing can outlive the launcher: a host namespace is held by a `sleep` child (not a bind mount
//! under /run/netns), which, like every node, is SIGKILLed by the kernel when the launcher dies
//! (`PR_SET_PDEATHSIG`); the namespace, and the veth pair in it, goes with its last process, and
//! the bridge's namespace with the launcher.

use std::net::Ipv4Addr;
use std::os::fd::{AsRawFd, OwnedFd};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;

use anyhow::{bail, Context as _};

use super::file::ResolvedNode;

mod link;
use link::impair;
pub use link::*;

/// The bridge in the launcher's namespace.
pub const BRIDGE: &str = "gmahbr0";
/// Each host's interface (the host end of its veth pair).
pub const HOST_IF: &str = "eth0";
/// The launcher's address on the bridge (it listens to the episode stats).
pub const LAUNCHER_ADDR: Ipv4Addr = Ipv4Addr::new(10, 77, 0, 254);
/// Host `i` gets 10.77.0.(i+1).
const MAX_HOSTS: usize = 250;

/// The bridge-side end of host `i`'s veth pair (documented: tests take a host's link down by it).
pub fn bridge_port(i: usize) -> String {
    format!("vh{i}")
}

/// The address of host `i`.
pub fn host_address(i: usize) -> Ipv4Addr {
    Ipv4Addr::new(10, 77, 0, (i + 1) as u8)
}

/// One host of the plan.
#[derive(Debug, Clone, PartialEq)]
pub struct HostPlan {
    pub name: String,
    pub address: Ipv4Addr,
    /// Indexes into the launch's node list.
    pub nodes: Vec<usize>,
    pub node_names: Vec<String>,
    pub impairment: Impairment,
    /// The links (by their text) that matched this host.
    pub links: Vec<String>,
}

/// The host a node gets without a `host` field: its namespace's last segment (`robot_0`), else
/// its name (`sim`).
fn default_host(node_name: &str) -> String {
    match node_name.rsplit_once('/') {
        Some((ns, _)) => ns.rsplit('/').next().unwrap_or(ns).to_string(),
        None => node_name.to_string(),
    }
}

/// A glob over node names matches `robot_0/robot` as written and by its namespace `robot_0`.
fn node_matches(glob: &str, node_name: &str) -> bool {
    glob_match(glob, node_name) || glob_match(glob, &default_host(node_name))
}

/// Which node runs on which host, and each host's link: `groups` (`--host GLOB=HOST`, later
/// wins) over the launch file's `host` fields over one host per node; `links` in order, later
/// settings winning. A link or group matching nothing is an error (a typo would otherwise run an
/// unimpaired fleet).
pub fn plan_hosts(
    nodes: &[ResolvedNode],
    groups: &[String],
    links: &[LinkSpec],
) -> Result<Vec<HostPlan>, String> {
    let mut parsed_groups = Vec::new();
    for g in groups {
        let Some((glob, host)) = g.split_once('=') else {
            return Err(format!(
                "--host `{g}`: expected GLOB=HOST, e.g. 'robot_*=robots'"
            ));
        };
        if host.is_empty()
            || !host
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
        {
            return Err(format!(
                "--host `{g}`: the host name must be letters, digits, `_`, `-` or `.`"
            ));
        }
        if !nodes.iter().any(|n| node_matches(glob, &n.node_name)) {
            return Err(format!(
                "--host `{g}` matches no node (nodes: {})",
                nodes
                    .iter()
                    .map(|n| n.node_name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
        parsed_groups.push((glob, host));
    }
    let mut hosts: Vec<HostPlan> = Vec::new();
    let mut taken_defaults: Vec<String> = Vec::new();
    for (idx, node) in nodes.iter().enumerate() {
        let grouped = parsed_groups
            .iter()
            .rev()
            .find(|(glob, _)| node_matches(glob, &node.node_name))
            .map(|(_, h)| h.to_string());
        let name = match grouped.or_else(|| node.host.clone()) {
            Some(h) => h,
            None => {
                // One host per node: two nodes with the same default get `-2`, `-3`...
                let base = default_host(&node.node_name);
                let mut name = base.clone();
                let mut k = 2;
                while taken_defaults.contains(&name) || hosts.iter().any(|h| h.name == name) {
                    name = format!("{base}-{k}");
                    k += 1;
                }
                taken_defaults.push(name.clone());
                name
            }
        };
        match hosts.iter_mut().find(|h| h.name == name) {
            Some(h) => {
                h.nodes.push(idx);
                h.node_names.push(node.node_name.clone());
            }
            None => {
                if hosts.len() == MAX_HOSTS {
                    return Err(format!("more than {MAX_HOSTS} hosts"));
                }
                hosts.push(HostPlan {
                    address: host_address(hosts.len()),
                    name,
                    nodes: vec![idx],
                    node_names: vec![node.node_name.clone()],
                    impairment: Impairment::default(),
                    links: Vec::new(),
                });
            }
        }
    }
    for link in links {
        let mut any = false;
        for h in hosts.iter_mut() {
            let hit = glob_match(&link.pattern, &h.name)
                || h.node_names.iter().any(|n| node_matches(&link.pattern, n));
            if hit {
                any = true;
                h.impairment.merge(&link.impairment);
                h.links.push(link.text.clone());
            }
        }
        if !any {
            return Err(format!(
                "link `{}` matches no host or node (hosts: {})",
                link.text,
                hosts
                    .iter()
                    .map(|h| h.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
    }
    Ok(hosts)
}

/// A host that exists: its namespace, held by `holder`.
struct LiveHost {
    plan: HostPlan,
    holder: Child,
    ns: Arc<OwnedFd>,
    /// `net:[inode]` of its namespace, so a test can check it is gone.
    ns_id: String,
}

/// The fleet's network: made by [`Fleet::build`], removed when dropped.
pub struct Fleet {
    hosts: Vec<LiveHost>,
}

/// Runs `program args` (inside the namespace `ns`, if given), feeding it `stdin`; its stderr
/// is the error.
fn run_cmd(
    ns: Option<&OwnedFd>,
    program: &str,
    args: &[&str],
    stdin: Option<&str>,
) -> anyhow::Result<()> {
    use std::io::Write;
    use std::os::unix::process::CommandExt;
    let mut cmd = Command::new(program);
    cmd.args(args)
        .stdin(if stdin.is_some() {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if let Some(fd) = ns {
        let raw = fd.as_raw_fd();
        // SAFETY: between fork and exec the closure makes one system call (setns).
        unsafe {
            cmd.pre_exec(move || enter_netns(raw));
        }
    }
    let shown = format!("{program} {}", args.join(" "));
    let mut child = cmd.spawn().with_context(|| {
        format!("cannot run `{shown}` (is {program} installed? --hosts needs iproute2, and nftables for loss)")
    })?;
    if let (Some(text), Some(mut input)) = (stdin, child.stdin.take()) {
        input
            .write_all(text.as_bytes())
            .with_context(|| format!("writing to `{shown}`"))?;
    }
    let out = child
        .wait_with_output()
        .with_context(|| format!("waiting for `{shown}`"))?;
    if !out.status.success() {
        bail!(
            "`{shown}` failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

/// Moves the calling (forked, not yet exec'd) process into the network namespace `fd`.
pub fn enter_netns(fd: i32) -> std::io::Result<()> {
    // SAFETY: setns only reads its arguments.
    if unsafe { nix::libc::setns(fd, nix::libc::CLONE_NEWNET) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// Starts the holder of a new network namespace: `sleep` in a namespace of its own, killed by the
/// kernel when the launcher dies.
fn spawn_holder() -> anyhow::Result<Child> {
    use std::os::unix::process::CommandExt;
    let parent = std::process::id() as i32;
    let mut cmd = Command::new("sleep");
    cmd.arg("infinity")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    // SAFETY: between fork and exec: unshare, prctl and getppid, all async-signal-safe.
    unsafe {
        cmd.pre_exec(move || {
            if nix::libc::unshare(nix::libc::CLONE_NEWNET) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            super::process::die_with_parent(parent)
        });
    }
    cmd.spawn()
        .context("cannot start a host namespace (unshare CLONE_NEWNET)")
}

impl Fleet {
    /// Makes the bridge, one namespace per host joined to it, and each host's link impairment.
    /// Must run in the launcher's private namespace (`gmah-launch --hosts` re-executes itself
    /// there). On error everything made so far is removed (the hosts' holders are killed).
    pub fn build(plans: &[HostPlan]) -> anyhow::Result<Fleet> {
        let ip = |args: &[&str]| run_cmd(None, "ip", args, None);
        ip(&["link", "add", BRIDGE, "type", "bridge"]).context("creating the hosts' bridge")?;
        // Without snooping the bridge floods multicast to every port: discovery needs no querier.
        ip(&[
            "link",
            "set",
            BRIDGE,
            "type",
            "bridge",
            "mcast_snooping",
            "0",
        ])?;
        ip(&["addr", "add", &format!("{LAUNCHER_ADDR}/24"), "dev", BRIDGE])?;
        ip(&["link", "set", BRIDGE, "up"])?;
        ip(&["route", "replace", "224.0.0.0/4", "dev", BRIDGE])?;
        let mut fleet = Fleet { hosts: Vec::new() };
        for (i, plan) in plans.iter().enumerate() {
            let holder = spawn_holder()?;
            let pid = holder.id();
            let ns_path = format!("/proc/{pid}/ns/net");
            let opened = std::fs::File::open(&ns_path).map(OwnedFd::from);
            let ns_id = std::fs::read_link(&ns_path).map(|p| p.display().to_string());
            let (ns, ns_id) = match (opened, ns_id) {
                (Ok(ns), Ok(id)) => (Arc::new(ns), id),
                (Err(e), _) | (_, Err(e)) => {
                    let mut holder = holder;
                    let _ = holder.kill();
                    let _ = holder.wait();
                    return Err(e).with_context(|| format!("opening {ns_path}"));
                }
            };
            fleet.hosts.push(LiveHost {
                plan: plan.clone(),
                holder,
                ns: ns.clone(),
                ns_id,
            });
            let port = bridge_port(i);
            let pid_s = pid.to_string();
            ip(&[
                "link", "add", &port, "type", "veth", "peer", "name", HOST_IF, "netns", &pid_s,
            ])
            .with_context(|| format!("host {}: creating its veth pair", plan.name))?;
            ip(&["link", "set", &port, "alias", &plan.name])?;
            ip(&["link", "set", &port, "master", BRIDGE, "up"])?;
            let inside = |args: &[&str]| run_cmd(Some(&ns), "ip", args, None);
            inside(&["link", "set", "lo", "up"])?;
            inside(&[
                "addr",
                "add",
                &format!("{}/24", plan.address),
                "dev",
                HOST_IF,
            ])?;
            inside(&["link", "set", HOST_IF, "up"])?;
            inside(&["route", "add", "224.0.0.0/4", "dev", HOST_IF])
                .with_context(|| format!("host {}: its multicast route", plan.name))?;
            impair(plan, &ns, &port)
                .with_context(|| format!("host {}: link {}", plan.name, plan.links.join(" + ")))?;
        }
        Ok(fleet)
    }

    /// The namespace of host `i` (to start a node in).
    pub fn netns(&self, i: usize) -> Arc<OwnedFd> {
        self.hosts[i].ns.clone()
    }

    /// One line per host for the launcher's log (tests read the holder pid and namespace).
    pub fn describe(&self) -> Vec<String> {
        self.hosts
            .iter()
            .enumerate()
            .map(|(i, h)| {
                format!(
                    "host {} ({}, bridge port {}, namespace {}, holder pid {}): {}{}",
                    h.plan.name,
                    h.plan.address,
                    bridge_port(i),
                    h.ns_id,
                    h.holder.id(),
                    h.plan.node_names.join(", "),
                    if h.plan.impairment.is_none() {
                        String::new()
                    } else {
                        format!("; link {}", h.plan.links.join(" + "))
                    }
                )
            })
            .collect()
    }

    /// `hosts` of the `--json` summary.
    pub fn hosts_json(&self) -> serde_json::Value {
        serde_json::Value::Array(
            self.hosts
                .iter()
                .enumerate()
                .map(|(i, h)| {
                    serde_json::json!({
                        "name": h.plan.name,
                        "address": h.plan.address.to_string(),
                        "bridge_port": bridge_port(i),
                        "netns": h.ns_id,
                        "holder_pid": h.holder.id(),
                        "nodes": h.plan.node_names,
                        "link": h.plan.impairment.to_json(),
                    })
                })
                .collect(),
        )
    }
}

impl Drop for Fleet {
    /// Kills the holders; each namespace goes when its last process (the nodes were stopped
    /// before) has gone.
    fn drop(&mut self) {
        for h in &mut self.hosts {
            let _ = h.holder.kill();
            let _ = h.holder.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node(name: &str, host: Option<&str>) -> ResolvedNode {
        ResolvedNode {
            exec: "x".into(),
            argv: Vec::new(),
            respawn: false,
            respawn_delay: 0.0,
            required: false,
            env: Vec::new(),
            node_name: name.into(),
            host: host.map(str::to_string),
        }
    }

    #[test]
    fn globs() {
        assert!(glob_match("robot_*", "robot_0"));
        assert!(glob_match("robot_*", "robot_12/robot"));
        assert!(glob_match("r?bot_1", "robot_1"));
        assert!(glob_match("*", ""));
        assert!(!glob_match("robot_*", "sim"));
        assert!(!glob_match("robot_?", "robot_10"));
    }

    #[test]
    fn link_settings() {
        let l = parse_link("robot_*:loss=5%,rate=1mbit").expect("valid");
        assert_eq!(l.pattern, "robot_*");
        assert_eq!(l.impairment.loss_pct, Some(5.0));
        assert_eq!(l.impairment.rate_bit_s, Some(1_000_000));
        let l = parse_link("sim:delay=20ms,jitter=5ms,rate=500kbit,loss=0.5").expect("valid");
        assert_eq!(l.impairment.delay_ms, Some(20.0));
        assert_eq!(l.impairment.jitter_ms, Some(5.0));
        assert_eq!(l.impairment.rate_bit_s, Some(500_000));
        assert_eq!(l.impairment.loss_pct, Some(0.5));
        assert!(l.impairment.needs_netem());
        assert_eq!(
            parse_link("a:rate=unlimited")
                .expect("ok")
                .impairment
                .rate_bit_s,
            None
        );
        for bad in [
            "robot_*",
            ":loss=5%",
            "r:loss=101%",
            "r:loss=-1",
            "r:loss=x",
            "r:rate=1mb",
            "r:rate=1bit",
            "r:delay=fast",
            "r:speed=3",
            "r:",
            "r:loss",
        ] {
            let e = parse_link(bad).expect_err(bad);
            assert!(e.contains("link") || e.contains("--link"), "{bad}: {e}");
        }
    }

    #[test]
    fn hosts_per_node_by_field_and_by_group() {
        let nodes = vec![
            node("sim", None),
            node("coordinator", None),
            node("robot_0/robot", None),
            node("robot_1/robot", None),
        ];
        let plans = plan_hosts(&nodes, &[], &[]).expect("plan");
        let names: Vec<&str> = plans.iter().map(|h| h.name.as_str()).collect();
        assert_eq!(names, ["sim", "coordinator", "robot_0", "robot_1"]);
        assert_eq!(plans[2].address, Ipv4Addr::new(10, 77, 0, 3));

        let grouped = plan_hosts(
            &nodes,
            &[
                "robot_*=robots".into(),
                "sim=base".into(),
                "coordinator=base".into(),
            ],
            &[
                parse_link("robot_1:loss=10%").expect("link"),
                parse_link("robots:rate=1mbit").expect("link"),
            ],
        )
        .expect("plan");
        assert_eq!(grouped.len(), 2);
        assert_eq!(grouped[0].name, "base");
        assert_eq!(grouped[0].nodes, vec![0, 1]);
        assert_eq!(grouped[1].nodes, vec![2, 3]);
        // A glob over a node's name reaches its host; settings merge.
        assert_eq!(grouped[1].impairment.loss_pct, Some(10.0));
        assert_eq!(grouped[1].impairment.rate_bit_s, Some(1_000_000));
        assert!(grouped[0].impairment.is_none());

        let fields = vec![
            node("sim", Some("base")),
            node("coordinator", Some("base")),
            node("robot_0/robot", None),
        ];
        let plans = plan_hosts(&fields, &[], &[]).expect("plan");
        assert_eq!(plans.len(), 2);

        let e = plan_hosts(&nodes, &[], &[parse_link("robt_*:loss=5%").expect("link")])
            .expect_err("typo");
        assert!(e.contains("matches no host"), "{e}");
        let e = plan_hosts(&nodes, &["nobody=h".into()], &[]).expect_err("typo");
        assert!(e.contains("matches no node"), "{e}");
        assert!(plan_hosts(&nodes, &["sim".into()], &[]).is_err());
        assert!(plan_hosts(&nodes, &["sim=a b".into()], &[]).is_err());
    }

    #[test]
    fn same_default_host_names_are_made_unique() {
        let nodes = vec![node("sim", None), node("sim", None)];
        let plans = plan_hosts(&nodes, &[], &[]).expect("plan");
        assert_eq!(plans[1].name, "sim-2");
    }
}
