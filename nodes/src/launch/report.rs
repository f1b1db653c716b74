//! What `gmah-launch` prints: its own `[INFO] [launch]` lines, one line per episode heard on
//! `/sim/episode_stats` and a final summary, as text or as JSON lines (`--json`).

use std::collections::BTreeMap;

use gmah_msgs::EpisodeStats;

use crate::node::median_p99;

/// A launcher message: on stdout, or on stderr when stdout carries JSON.
pub fn info(json: bool, msg: &str) {
    if json {
        eprintln!("[INFO] [launch]: {msg}");
    } else {
        println!("[INFO] [launch]: {msg}");
    }
}

pub fn episode_json(s: &EpisodeStats) -> serde_json::Value {
    let mut lat = s.step_latency_us.clone();
    let (median, p99) = median_p99(&mut lat);
    serde_json::json!({
        "episode": s.episode,
        "seed": s.seed,
        "steps": s.steps,
        "team_return": s.team_return,
        "agent_returns": s.agent_returns,
        "trash_delivered": s.trash_delivered,
        "trash_total": s.trash_total,
        "full_clear": s.full_clear,
        "terminated": s.terminated,
        "truncated": s.truncated,
        "collisions": s.collisions,
        "action_hash": format!("{:016x}", s.action_hash),
        "action_timeouts": s.action_timeouts.iter().sum::<u32>(),
        "action_timeouts_per_robot": s.action_timeouts,
        "rejected_messages": s.rejected_messages,
        "steps_per_s": f64::from(s.steps) / s.wall_time_s.max(1e-9),
        "step_latency_median_us": median,
        "step_latency_p99_us": p99,
    })
}

/// The summary of a run; `expected` (`--episodes`) counts the episodes that never finished as
/// failed.
pub fn summary_json(all: &BTreeMap<u32, EpisodeStats>, expected: Option<u32>) -> serde_json::Value {
    let n = all.len().max(1) as f64;
    let steps: u64 = all.values().map(|s| u64::from(s.steps)).sum();
    let wall: f64 = all.values().map(|s| s.wall_time_s).sum();
    let full = all.values().filter(|s| s.full_clear).count();
    let mut lat: Vec<f32> = all
        .values()
        .flat_map(|s| s.step_latency_us.iter().copied())
        .collect();
    let (median, p99) = median_p99(&mut lat);
    serde_json::json!({
        "summary": true,
        "episodes": all.len(),
        "team_return": all.values().map(|s| f64::from(s.team_return)).sum::<f64>() / n,
        "trash_delivered": all.values().map(|s| f64::from(s.trash_delivered)).sum::<f64>() / n,
        "full_clears": full,
        "full_clear_rate": full as f64 / n,
        "steps": steps,
        "steps_per_s": if wall > 0.0 { steps as f64 / wall } else { 0.0 },
        "step_latency_median_us": median,
        "step_latency_p99_us": p99,
        "action_timeouts": all.values().map(|s| s.action_timeouts.iter().map(|&t| u64::from(t)).sum::<u64>()).sum::<u64>(),
        "rejected_messages": all.values().map(|s| u64::from(s.rejected_messages)).sum::<u64>(),
        "failed_episodes": expected.filter(|&n| n > 0).map_or(0, |n| (n as usize).saturating_sub(all.len())),
        "episode_failures": all.values().map(|s| serde_json::json!({
            "episode": s.episode,
            "action_timeouts": s.action_timeouts.iter().map(|&t| u64::from(t)).sum::<u64>(),
            "rejected_messages": s.rejected_messages,
        })).collect::<Vec<_>>(),
    })
}

pub fn print_episode(json: bool, s: &EpisodeStats) {
    if json {
        println!("{}", episode_json(s));
        return;
    }
    let v = episode_json(s);
    println!(
        "[INFO] [launch]: episode {}: steps {}, team return {:.3}, trash delivered {}/{}{}, collisions {}, action timeouts {}, rejected {}, {:.0} steps/s, step latency median {:.0} us p99 {:.0} us",
        s.episode,
        s.steps,
        s.team_return,
        s.trash_delivered,
        s.trash_total,
        if s.full_clear { " (full clear)" } else { "" },
        s.collisions,
        v["action_timeouts"],
        s.rejected_messages,
        v["steps_per_s"].as_f64().unwrap_or(0.0),
        v["step_latency_median_us"].as_f64().unwrap_or(0.0),
        v["step_latency_p99_us"].as_f64().unwrap_or(0.0),
    );
}

/// Prints the summary; `extra` (`hosts`, `links` with `--hosts`) is added to the JSON.
pub fn print_summary(
    json: bool,
    all: &BTreeMap<u32, EpisodeStats>,
    expected: Option<u32>,
    extra: serde_json::Map<String, serde_json::Value>,
) {
    let mut v = summary_json(all, expected);
    let hosts = extra.get("hosts").and_then(|h| h.as_array()).map(Vec::len);
    if let Some(obj) = v.as_object_mut() {
        obj.extend(extra);
    }
    if json {
        println!("{v}");
        return;
    }
    let f = |k: &str| v[k].as_f64().unwrap_or(0.0);
    println!(
        "[INFO] [launch]: summary: {} episodes ({} failed){}, team return {:.3} (mean), trash delivered {:.2} (mean), full clears {} ({:.0}%), steps {}, {:.0} steps/s, step latency median {:.0} us p99 {:.0} us, action timeouts {}, rejected {}",
        v["episodes"],
        v["failed_episodes"],
        hosts.map_or(String::new(), |n| format!(" on {n} hosts")),
        f("team_return"),
        f("trash_delivered"),
        v["full_clears"],
        100.0 * f("full_clear_rate"),
        v["steps"],
        f("steps_per_s"),
        f("step_latency_median_us"),
        f("step_latency_p99_us"),
        v["action_timeouts"],
        v["rejected_messages"],
    );
}
