//! `gmah-launch --netns`: the launcher is a DDS participant (it listens to the episode stats), so
//! it must share the nodes' network; on these machines loopback has no multicast, so it re-runs
//! itself in a private network namespace with multicast on loopback (SPEC 4.4), which also keeps
//! test runs from seeing each other.

/// Set in the re-executed launcher so it does not re-execute again.
pub const NETNS_ENV: &str = "GMAH_LAUNCH_IN_NETNS";

/// True when this process was started by [`reexec_in_netns`].
pub fn inside() -> bool {
    std::env::var_os(NETNS_ENV).is_some()
}

/// Replaces this process with `unshare -n sh -c '<loopback multicast set-up>; exec gmah-launch
/// ARGS'` (`-rn`, a user namespace, when not root). Returns only on failure.
pub fn reexec_in_netns() -> anyhow::Error {
    use std::os::unix::process::CommandExt;
    let exe = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => return anyhow::anyhow!("cannot find my own executable: {e}"),
    };
    let flags = if nix::unistd::geteuid().is_root() {
        "-n"
    } else {
        "-rn"
    };
    let script = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo && exec \"$@\"";
    let err = std::process::Command::new("unshare")
        .args([flags, "sh", "-c", script, "sh"])
        .arg(exe)
        .args(std::env::args_os().skip(1))
        .env(NETNS_ENV, "1")
        .exec();
    anyhow::anyhow!("cannot run `unshare {flags}` for --netns: {err}")
}
