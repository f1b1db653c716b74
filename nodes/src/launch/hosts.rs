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

use super::file::{LinkEntry, ResolvedNode};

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

/// The impairment of one link (both directions, each independently).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Impairment {
    /// Percent of UDP packets dropped at random, each way.
    pub loss_pct: Option<f64>,
    /// Bandwidth in bit/s, each way.
    pub rate_bit_s: Option<u64>,
    /// One-way delay in ms (netem).
    pub delay_ms: Option<f64>,
    /// Delay jitter in ms (netem).
    pub jitter_ms: Option<f64>,
}

impl Impairment {
    /// Fields of `later` win.
    fn merge(&mut self, later: &Impairment) {
        self.loss_pct = later.loss_pct.or(self.loss_pct);
        self.rate_bit_s = later.rate_bit_s.or(self.rate_bit_s);
        self.delay_ms = later.delay_ms.or(self.delay_ms);
        self.jitter_ms = later.jitter_ms.or(self.jitter_ms);
    }

    pub fn is_none(&self) -> bool {
        *self == Impairment::default()
    }

    pub fn needs_netem(&self) -> bool {
        self.delay_ms.is_some() || self.jitter_ms.is_some()
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "loss_pct": self.loss_pct.unwrap_or(0.0),
            "rate_bit_s": self.rate_bit_s,
            "delay_ms": self.delay_ms,
            "jitter_ms": self.jitter_ms,
        })
    }
}

/// One `--link GLOB:SETTINGS` (or launch-file `link`).
#[derive(Debug, Clone, PartialEq)]
pub struct LinkSpec {
    pub pattern: String,
    pub impairment: Impairment,
    /// As given, for messages.
    pub text: String,
}

/// Parses `--link 'robot_*:loss=5%,rate=1mbit'`.
pub fn parse_link(text: &str) -> Result<LinkSpec, String> {
    let Some((pattern, settings)) = text.split_once(':') else {
        return Err(format!(
            "--link `{text}`: expected GLOB:SETTINGS, e.g. 'robot_*:loss=5%,rate=1mbit'"
        ));
    };
    link_spec(pattern, settings, text)
}

/// A launch file's `link` entry.
pub fn link_from_file(entry: &LinkEntry) -> Result<LinkSpec, String> {
    let text = format!("{}:{}", entry.pattern, entry.settings);
    link_spec(&entry.pattern, &entry.settings, &text)
}

fn link_spec(pattern: &str, settings: &str, text: &str) -> Result<LinkSpec, String> {
    let err = |msg: String| format!("link `{text}`: {msg}");
    if pattern.is_empty() {
        return Err(err("empty glob before `:`".into()));
    }
    let mut imp = Impairment::default();
    for item in settings.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let Some((key, value)) = item.split_once('=') else {
            return Err(err(format!("`{item}` is not KEY=VALUE")));
        };
        let value = value.trim();
        match key.trim() {
            "loss" => imp.loss_pct = Some(parse_percent(value).map_err(err)?),
            "rate" => imp.rate_bit_s = parse_rate(value).map_err(err)?,
            "delay" => imp.delay_ms = Some(parse_ms(value).map_err(err)?),
            "jitter" => imp.jitter_ms = Some(parse_ms(value).map_err(err)?),
            other => {
                return Err(err(format!(
                    "unknown setting `{other}` (known: loss=P%, rate=N[bit|kbit|mbit|gbit] or unlimited, delay=Nms, jitter=Nms)"
                )))
            }
        }
    }
    if imp.is_none() && !settings.contains("rate=unlimited") {
        return Err(err(
            "no settings (give loss=, rate=, delay= or jitter=)".into()
        ));
    }
    Ok(LinkSpec {
        pattern: pattern.to_string(),
        impairment: imp,
        text: text.to_string(),
    })
}

fn parse_percent(v: &str) -> Result<f64, String> {
    let num = v.strip_suffix('%').unwrap_or(v);
    match num.trim().parse::<f64>() {
        Ok(p) if (0.0..=100.0).contains(&p) => Ok(p),
        _ => Err(format!(
            "loss `{v}` must be a percentage in 0..=100 (e.g. 5%)"
        )),
    }
}

/// `1mbit`, `500kbit`, `2000000bit`, `1gbit` (tc's units: bits per second, decimal prefixes);
/// `unlimited` is no limit.
fn parse_rate(v: &str) -> Result<Option<u64>, String> {
    let lower = v.to_ascii_lowercase();
    if lower == "unlimited" {
        return Ok(None);
    }
    let bad = || format!("rate `{v}` must be N followed by bit, kbit, mbit or gbit (e.g. 1mbit)");
    let (num, mult) = [("gbit", 1e9), ("mbit", 1e6), ("kbit", 1e3), ("bit", 1.0)]
        .iter()
        .find_map(|(unit, m)| lower.strip_suffix(unit).map(|n| (n, *m)))
        .ok_or_else(bad)?;
    let n: f64 = num.trim().parse().map_err(|_| bad())?;
    let bits = n * mult;
    // Below 8 kbit/s tbf cannot pass one full-size frame in a useful time.
    if !(8e3..=1e11).contains(&bits) {
        return Err(format!("rate `{v}` must be between 8kbit and 100gbit"));
    }
    Ok(Some(bits.round() as u64))
}

fn parse_ms(v: &str) -> Result<f64, String> {
    let lower = v.to_ascii_lowercase();
    let (num, mult) = if let Some(n) = lower.strip_suffix("ms") {
        (n, 1.0)
    } else if let Some(n) = lower.strip_suffix('s') {
        (n, 1000.0)
    } else {
        (lower.as_str(), 1.0)
    };
    match num.trim().parse::<f64>() {
        Ok(x) if (0.0..=60_000.0).contains(&(x * mult)) => Ok(x * mult),
        _ => Err(format!("`{v}` must be a duration like 20ms (0..=60 s)")),
    }
}

/// Shell-style glob: `*` any run of characters (also `/`), `?` one character.
pub fn glob_match(pattern: &str, name: &str) -> bool {
    fn rec(p: &[char], n: &[char]) -> bool {
        match (p.first(), n.first()) {
            (None, None) => true,
            (Some('*'), _) => rec(&p[1..], n) || (!n.is_empty() && rec(p, &n[1..])),
            (Some('?'), Some(_)) => rec(&p[1..], &n[1..]),
            (Some(a), Some(b)) if a == b => rec(&p[1..], &n[1..]),
            _ => false,
        }
    }
    let p: Vec<char> = pattern.chars().collect();
    let n: Vec<char> = name.chars().collect();
    rec(&p, &n)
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

/// `links` of the `--json` summary: each link and the hosts it applies to.
pub fn links_json(links: &[LinkSpec], plans: &[HostPlan]) -> serde_json::Value {
    serde_json::Value::Array(
        links
            .iter()
            .map(|l| {
                let mut v = l.impairment.to_json();
                v["link"] = serde_json::json!(l.text);
                v["hosts"] = serde_json::json!(plans
                    .iter()
                    .filter(|h| h.links.contains(&l.text))
                    .map(|h| h.name.as_str())
                    .collect::<Vec<_>>());
                v
            })
            .collect(),
    )
}

/// tbf's bucket: 10 ms of traffic, but at least 10 full-size frames (a smaller bucket than one
/// frame passes nothing).
fn tbf_args(rate: u64) -> Vec<String> {
    let burst = (rate / 8 / 100).max(15_140);
    vec![
        "tbf".into(),
        "rate".into(),
        format!("{rate}bit"),
        "burst".into(),
        burst.to_string(),
        "latency".into(),
        "400ms".into(),
    ]
}

/// Puts `plan`'s impairment on the link: the same each way (the host's `eth0` for what it sends,
/// the bridge port for what it receives).
fn impair(plan: &HostPlan, ns: &OwnedFd, port: &str) -> anyhow::Result<()> {
    let imp = &plan.impairment;
    if let Some(loss) = imp.loss_pct.filter(|&l| l > 0.0) {
        // In units of 0.01 %: `numgen random mod 10000 < N`.
        let n = (loss * 100.0).round() as u32;
        let script = format!(
            "table inet gmah_link {{\n\
             chain in {{ type filter hook input priority 0; iifname \"{HOST_IF}\" meta l4proto udp numgen random mod 10000 < {n} drop; }}\n\
             chain out {{ type filter hook output priority 0; oifname \"{HOST_IF}\" meta l4proto udp numgen random mod 10000 < {n} drop; }}\n\
             }}\n"
        );
        run_cmd(Some(ns), "nft", &["-f", "-"], Some(&script))
            .context("packet loss needs nftables (`apt-get install nftables`)")?;
    }
    for (dev, in_host) in [(HOST_IF, true), (port, false)] {
        let tc = |args: &[String]| {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            run_cmd(if in_host { Some(ns) } else { None }, "tc", &args, None)
        };
        let base = |rest: &[&str]| -> Vec<String> {
            ["qdisc", "add", "dev", dev]
                .iter()
                .chain(rest)
                .map(|s| s.to_string())
                .collect()
        };
        if imp.needs_netem() {
            let mut args = base(&["root", "handle", "1:", "netem", "delay"]);
            args.push(format!("{}ms", imp.delay_ms.unwrap_or(0.0)));
            if let Some(j) = imp.jitter_ms {
                args.push(format!("{j}ms"));
            }
            if let Err(e) = tc(&args) {
                if e.to_string().contains("qdisc kind is unknown") {
                    bail!(
                        "delay and jitter need the kernel's netem qdisc (sch_netem), which this kernel does not have ({e}); loss and rate work without it"
                    );
                }
                return Err(e);
            }
            if let Some(rate) = imp.rate_bit_s {
                let mut args = base(&["parent", "1:1", "handle", "10:"]);
                args.extend(tbf_args(rate));
                tc(&args)?;
            }
        } else if let Some(rate) = imp.rate_bit_s {
            let mut args = base(&["root"]);
            args.extend(tbf_args(rate));
            tc(&args).context("bandwidth needs tc's tbf qdisc")?;
        }
    }
    Ok(())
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
