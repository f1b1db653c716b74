//! The processes of a launch: what the supervisor knows of each ([`Proc`]), how one is found
//! ([`find_executable`]) and started ([`spawn`]: output forwarded with its label and its last
//! lines kept, death tied to the launcher's), and the respawn backoff.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use gmah_msgs::EpisodeStats;
use nix::sys::signal::Signal;
use tokio::io::{AsyncBufReadExt, AsyncRead, BufReader};
use tokio::sync::mpsc;

use super::file::ResolvedNode;
use super::supervisor::MAX_BACKOFF;
use crate::node::Received;

/// The shortest delay the backoff doubles from (a `respawn_delay` of 0 would not back off).
const MIN_BACKOFF: Duration = Duration::from_millis(250);
/// Lines of a child's output kept to quote when it fails.
const TAIL_LINES: usize = 8;
/// The delay before respawn number `failures` in a row (0: the node ran for a while, so it gets
/// its plain `respawn_delay`).
pub fn respawn_backoff(respawn_delay: f64, failures: u32) -> Duration {
    // `respawn_delay` was range-checked when the file was read; NaN is refused here as well.
    let delay = if respawn_delay.is_nan() {
        0.0
    } else {
        respawn_delay.clamp(0.0, super::parse::MAX_RESPAWN_DELAY_S)
    };
    let base = Duration::from_secs_f64(delay);
    if failures == 0 {
        return base;
    }
    let doubled = base
        .max(MIN_BACKOFF)
        .saturating_mul(1u32 << (failures - 1).min(16));
    doubled.min(MAX_BACKOFF.max(base))
}

/// What the supervisor hears about.
pub(super) enum Event {
    Started {
        idx: usize,
        pid: u32,
    },
    SpawnFailed {
        idx: usize,
        error: String,
    },
    Exited {
        idx: usize,
        pid: u32,
        code: Option<i32>,
        signal: Option<i32>,
    },
    Stats(Received<EpisodeStats>),
}

/// What a process is to the launch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Role {
    /// A node of the launch file.
    Node,
    /// The `--record-wire` recorder: the run's recording dies with it.
    Recorder,
}

/// One launched process.
pub(super) struct Proc {
    pub(super) label: String,
    pub(super) spec: ResolvedNode,
    pub(super) program: PathBuf,
    pub(super) role: Role,
    pub(super) pid: Option<u32>,
    /// The process is running or a respawn is scheduled.
    pub(super) alive: bool,
    /// When the current process was started.
    pub(super) started_at: Option<Instant>,
    /// Exits in a row within [`STARTUP_WINDOW`] of starting.
    pub(super) quick_exits: u32,
    /// The last lines it printed.
    pub(super) tail: Arc<Mutex<VecDeque<String>>>,
    /// `--hosts`: the network namespace of its host, entered before exec.
    pub(super) netns: Option<Arc<std::os::fd::OwnedFd>>,
}

impl Proc {
    /// The last lines the process printed, indented, for an error message.
    pub(super) fn last_output(&self) -> String {
        let tail = self.tail.lock().unwrap_or_else(|e| e.into_inner());
        if tail.is_empty() {
            return " (it printed nothing)".to_string();
        }
        let lines: Vec<String> = tail.iter().map(|l| format!("\n    {l}")).collect();
        format!("; its last output:{}", lines.concat())
    }
}

/// Finds `exec`: a path as given, else next to this executable (where cargo puts every binary of
/// the workspace), else on PATH.
pub(super) fn find_executable(exec: &str) -> Result<PathBuf, String> {
    let is_file = |p: &Path| p.is_file();
    if exec.contains('/') {
        let path = PathBuf::from(exec);
        return if is_file(&path) {
            Ok(path)
        } else {
            Err(format!("executable `{exec}` does not exist"))
        };
    }
    let beside = std::env::current_exe()
        .ok()
        .and_then(|me| me.parent().map(|dir| dir.join(exec)));
    if let Some(path) = beside.as_deref().filter(|p| is_file(p)) {
        return Ok(path.to_path_buf());
    }
    let on_path = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|dir| dir.join(exec))
            .find(|p| is_file(p))
    });
    on_path.ok_or_else(|| {
        format!(
            "executable `{exec}` not found next to gmah-launch ({}) or on PATH",
            beside
                .as_deref()
                .and_then(Path::parent)
                .map_or("?".to_string(), |d| d.display().to_string())
        )
    })
}

/// Copies a child's output line by line with its `[label] ` prefix, keeping the last lines.
fn forward<R: AsyncRead + Unpin + Send + 'static>(
    stream: R,
    label: String,
    to_stderr: bool,
    tail: Arc<Mutex<VecDeque<String>>>,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut reader = BufReader::new(stream);
        let mut line = Vec::new();
        loop {
            line.clear();
            match reader.read_until(b'\n', &mut line).await {
                Ok(0) | Err(_) => break,
                Ok(_) => {
                    let text = String::from_utf8_lossy(&line);
                    let text = text.trim_end_matches(['\n', '\r']);
                    if to_stderr {
                        eprintln!("[{label}] {text}");
                    } else {
                        println!("[{label}] {text}");
                    }
                    let mut tail = tail.lock().unwrap_or_else(|e| e.into_inner());
                    if tail.len() == TAIL_LINES {
                        tail.pop_front();
                    }
                    tail.push_back(text.to_string());
                }
            }
        }
    })
}

/// Has the kernel SIGKILL this (forked, not yet exec'd) child when the launcher ends, however it
/// ends: a SIGKILLed launcher cannot stop its children itself, and without this they ran on
/// under pid 1 for good. The signal is tied to the forking *thread*; the launcher's runtime is
/// single-threaded, so that thread is the launcher's main thread. If the launcher died between
/// fork and `prctl`, the child's parent is already someone else: give up at once.
pub(super) fn die_with_parent(parent: i32) -> std::io::Result<()> {
    nix::sys::prctl::set_pdeathsig(Signal::SIGKILL).map_err(std::io::Error::from)?;
    if nix::unistd::getppid().as_raw() != parent {
        return Err(std::io::Error::from_raw_os_error(nix::libc::ESRCH));
    }
    Ok(())
}

pub(super) fn spawn(
    idx: usize,
    proc: &Proc,
    delay: Duration,
    to_stderr: bool,
    events: mpsc::UnboundedSender<Event>,
) {
    let program = proc.program.clone();
    let spec = proc.spec.clone();
    let label = proc.label.clone();
    let tail = proc.tail.clone();
    let netns = proc.netns.clone();
    tokio::spawn(async move {
        if !delay.is_zero() {
            tokio::time::sleep(delay).await;
        }
        let mut cmd = tokio::process::Command::new(&program);
        cmd.args(&spec.argv)
            .envs(spec.env.iter().cloned())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .kill_on_drop(true);
        let parent = std::process::id() as i32;
        // Kept open (the Arc lives in this task) until the child has exec'd.
        let ns_fd = netns
            .as_ref()
            .map(|fd| std::os::fd::AsRawFd::as_raw_fd(&**fd));
        // SAFETY: the closure runs between fork and exec and only makes system calls (setns,
        // prctl, getppid), all async-signal-safe; it allocates nothing.
        unsafe {
            cmd.pre_exec(move || {
                if let Some(fd) = ns_fd {
                    super::hosts::enter_netns(fd)?;
                }
                die_with_parent(parent)
            });
        }
        let mut child = match cmd.spawn() {
            Ok(child) => child,
            Err(e) => {
                let _ = events.send(Event::SpawnFailed {
                    idx,
                    error: format!("{}: {e}", program.display()),
                });
                return;
            }
        };
        let pid = child.id().unwrap_or(0);
        tail.lock().unwrap_or_else(|e| e.into_inner()).clear();
        let mut readers = Vec::new();
        if let Some(out) = child.stdout.take() {
            readers.push(forward(out, label.clone(), to_stderr, tail.clone()));
        }
        if let Some(err) = child.stderr.take() {
            readers.push(forward(err, label.clone(), to_stderr, tail.clone()));
        }
        let _ = events.send(Event::Started { idx, pid });
        let status = child.wait().await;
        // Let the last lines through before reporting the exit (they say why it failed); a
        // grandchild holding the pipes open must not hold up the report.
        for reader in readers {
            let _ = tokio::time::timeout(Duration::from_secs(1), reader).await;
        }
        use std::os::unix::process::ExitStatusExt;
        let (code, signal) = match status {
            Ok(s) => (s.code(), s.signal()),
            Err(_) => (None, None),
        };
        let _ = events.send(Event::Exited {
            idx,
            pid,
            code,
            signal,
        });
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn respawn_backs_off_from_the_delay_up_to_the_cap() {
        let s = |x: f64| Duration::from_secs_f64(x);
        // A node that ran a while gets its plain delay.
        assert_eq!(respawn_backoff(1.0, 0), s(1.0));
        assert_eq!(respawn_backoff(0.0, 0), s(0.0));
        // Failures in a row double it: 1, 2, 4, 8, then 10 s at most.
        let delays: Vec<Duration> = (1..=6).map(|n| respawn_backoff(1.0, n)).collect();
        assert_eq!(
            delays,
            vec![s(1.0), s(2.0), s(4.0), s(8.0), s(10.0), s(10.0)]
        );
        // A delay of 0 still backs off, from 0.25 s.
        assert_eq!(respawn_backoff(0.0, 1), s(0.25));
        assert_eq!(respawn_backoff(0.0, 3), s(1.0));
        // A delay above the cap is kept; absurd inputs saturate instead of overflowing.
        assert_eq!(respawn_backoff(30.0, 4), s(30.0));
        assert_eq!(respawn_backoff(1.0, u32::MAX), s(10.0));
        assert_eq!(respawn_backoff(f64::MAX, 2), s(3600.0));
        assert_eq!(respawn_backoff(f64::NAN, 1), s(0.25));
    }
}
