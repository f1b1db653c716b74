//! Whether anyone reads a topic this node writes, for the samples only viewers and tools read
//! (`/sim/markers`, `/sim/robot_poses`, `/coordinator/q_tot`): a node skips building and writing
//! them while nobody listens (issue 18).
//!
//! Why not `Publisher::get_subscription_count`: ros2-client 0.12 logs an ERROR ("Publisher GUID
//! ... not known to node") on every call until a first reader has matched the writer, because
//! its map has no entry for the writer before that. Asked once a step, that was three error
//! lines a step from the sim and the coordinator, formatted, written to a pipe and copied by
//! the launcher: about a tenth of the lockstep's CPU, and a terminal full of false errors. The
//! count of discovered readers on the topic's name logs nothing but copies the discovery
//! database, so it is asked at most every [`ReaderWatch::RECHECK`].

use std::time::{Duration, Instant};

use super::RosNode;

/// The cached answer to "does a reader of `topic` exist?", refreshed at most every
/// [`ReaderWatch::RECHECK`].
#[derive(Debug)]
pub struct ReaderWatch {
    topic: String,
    checked: Option<Instant>,
    has_readers: bool,
}

impl ReaderWatch {
    /// How old the answer may be: a viewer that appears gets its first sample at most this
    /// much after discovery has seen it (discovery itself takes longer).
    pub const RECHECK: Duration = Duration::from_millis(100);

    /// Watches `topic`, a fully-qualified name as `NodeSetup::topic` resolves it.
    pub fn new(topic: impl Into<String>) -> Self {
        ReaderWatch {
            topic: topic.into(),
            checked: None,
            has_readers: false,
        }
    }

    /// The topic watched.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Whether a reader of the topic has been discovered, as of at most [`Self::RECHECK`] ago.
    pub fn has_readers(&mut self, node: &RosNode) -> bool {
        self.has_readers_at(Instant::now(), |topic| node.topic_subscription_count(topic))
    }

    fn has_readers_at(&mut self, now: Instant, count: impl FnOnce(&str) -> usize) -> bool {
        let stale = self
            .checked
            .is_none_or(|at| now.saturating_duration_since(at) >= Self::RECHECK);
        if stale {
            self.has_readers = count(&self.topic) > 0;
            self.checked = Some(now);
        }
        self.has_readers
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_count_is_asked_first_then_only_once_the_answer_is_stale() {
        let mut watch = ReaderWatch::new("/sim/markers");
        let t0 = Instant::now();
        let mut asked = 0;
        let mut ask = |readers: usize| {
            asked += 1;
            readers
        };
        assert!(!watch.has_readers_at(t0, |_| ask(0)));
        // A reader appears, but the answer is fresh: not asked again.
        assert!(!watch.has_readers_at(t0 + Duration::from_millis(50), |_| ask(1)));
        assert!(watch.has_readers_at(t0 + ReaderWatch::RECHECK, |_| ask(1)));
        assert!(
            watch.has_readers_at(t0 + ReaderWatch::RECHECK + Duration::from_millis(1), |_| {
                ask(0)
            })
        );
        assert!(!watch.has_readers_at(t0 + 2 * ReaderWatch::RECHECK, |_| ask(0)));
        assert_eq!(asked, 3);
        assert_eq!(watch.topic(), "/sim/markers");
    }
}
