//! The liveness watchdog every node runs: it ends a node whose DDS threads died, so the
//! launcher respawns it.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use tokio::task::JoinHandle;

/// Exit code of a node whose DDS threads died (see [`dds_watchdog`]).
pub const EXIT_DDS_DEAD: i32 = 3;

/// Participants this process runs through [`RosNode`] (each has its own DDS threads).
static LIVE_PARTICIPANTS: AtomicUsize = AtomicUsize::new(0);

/// The names RustDDS gives its two threads per participant ("RustDDS discovery thread",
/// "RustDDS Participant N event loop"), as the kernel keeps them: the first 15 bytes.
const DDS_THREADS: [(&str, &str); 2] = [
    ("RustDDS discove", "discovery"),
    ("RustDDS Partici", "event loop"),
];

/// How many threads of this process run each of the DDS loops, from `/proc/self/task/*/comm`.
pub fn dds_thread_counts() -> std::io::Result<[usize; 2]> {
    let mut counts = [0; 2];
    for task in std::fs::read_dir("/proc/self/task")? {
        let Ok(comm) = std::fs::read_to_string(task?.path().join("comm")) else {
            continue; // the thread ended while we listed them
        };
        for (count, (prefix, _)) in counts.iter_mut().zip(DDS_THREADS) {
            if comm.trim_end().starts_with(prefix) {
                *count += 1;
            }
        }
    }
    Ok(counts)
}

/// `Err` naming the missing loop when fewer DDS threads run than `participants` need.
pub fn check_dds_threads(counts: [usize; 2], participants: usize) -> Result<(), String> {
    for (count, (_, what)) in counts.into_iter().zip(DDS_THREADS) {
        if count < participants {
            return Err(format!(
                "the RustDDS {what} thread is gone ({count} running for {participants} participant(s))"
            ));
        }
    }
    Ok(())
}

/// How often the watchdog looks.
const WATCHDOG_EVERY: Duration = Duration::from_secs(1);

/// The liveness watchdog every node runs: RustDDS ends its event-loop and discovery threads on
/// a poll error while the process lives on, deaf and mute, and a launcher cannot see that. So
/// when the threads are gone, the node logs why, closes its recording and exits with
/// [`EXIT_DDS_DEAD`]: a node marked `respawn` comes back, a required node fails the launch.
/// (vendor/rustdds retries the known cause, EINTR; this catches any other.)
async fn dds_watchdog(fqn: String) {
    let mut tick = tokio::time::interval(WATCHDOG_EVERY);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        let participants = LIVE_PARTICIPANTS.load(Ordering::SeqCst);
        let verdict = match dds_thread_counts() {
            Ok(counts) => check_dds_threads(counts, participants),
            // No /proc (not Linux): nothing to watch with.
            Err(_) => return,
        };
        if let Err(why) = verdict {
            log::error!(
                "{fqn}: {why}: this node can no longer send or receive; exiting with code {EXIT_DDS_DEAD} so the launcher can respawn it"
            );
            crate::tap::finish();
            std::process::exit(EXIT_DDS_DEAD);
        }
    }
}

/// One participant counted by the watchdog, for as long as it lives; dropping it (shutdown, or
/// a node dropped on an error path) stops counting it first.
pub(super) struct Watchdog {
    task: JoinHandle<()>,
}

impl Watchdog {
    pub(super) fn start(fqn: String) -> Watchdog {
        LIVE_PARTICIPANTS.fetch_add(1, Ordering::SeqCst);
        Watchdog {
            task: tokio::spawn(dds_watchdog(fqn)),
        }
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        LIVE_PARTICIPANTS.fetch_sub(1, Ordering::SeqCst);
        self.task.abort();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_watchdog_names_the_missing_dds_thread() {
        assert_eq!(check_dds_threads([1, 1], 1), Ok(()));
        assert_eq!(check_dds_threads([2, 3], 2), Ok(()));
        // No participant yet (or all shut down): nothing to watch.
        assert_eq!(check_dds_threads([0, 0], 0), Ok(()));
        let e = check_dds_threads([0, 1], 1).expect_err("discovery gone");
        assert!(e.contains("discovery thread is gone"), "{e}");
        let e = check_dds_threads([2, 1], 2).expect_err("one event loop gone");
        assert!(
            e.contains("event loop thread is gone (1 running for 2"),
            "{e}"
        );
    }

    #[test]
    fn this_process_is_seen_without_dds_threads() {
        // The unit-test process runs no participant: both counts are 0, and reading
        // /proc/self/task works (the watchdog's input in every node).
        let counts = dds_thread_counts().expect("/proc/self/task");
        assert_eq!(counts, [0, 0]);
    }
}
