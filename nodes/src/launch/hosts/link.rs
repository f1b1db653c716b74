//! The links of a fleet (`--link` and the launch file's `link` fields): what an impairment is
//! and how its text reads ([`parse_link`]: `loss=5%,rate=1mbit,delay=20ms,jitter=5ms`, host
//! globs), and how one is put on a host's veth end ([`impair`]: nftables drops, `tc tbf`, `tc
//! netem` where the kernel has it).

use super::*;
use crate::launch::file::LinkEntry;
use anyhow::bail;
use std::os::fd::OwnedFd;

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
    pub(super) fn merge(&mut self, later: &Impairment) {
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
pub(super) fn impair(plan: &HostPlan, ns: &OwnedFd, port: &str) -> anyhow::Result<()> {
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
