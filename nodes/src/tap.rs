//! The publication tap: in-graph recording for `gmah-launch --record`. Every node that starts
//! with `GMAH_RECORD_DIR=<dir>` in its environment appends each sample it publishes (through
//! [`crate::node::publish`]) to its own part file `<dir>/<node>-<pid>.tap`; when the run is over,
//! `gmah-record merge <dir> -o FILE.mcap` merges the parts by time into one MCAP file.
//!
//! Why not a recorder process on the wire: on these 2-core machines a sixth DDS participant that
//! receives all 13 samples of every lockstep step spends ~8 µs of CPU per sample inside RustDDS's
//! receive path (perf: packet parsing, reader caches, wake-ups), about a fifth of what the whole
//! graph spends, and slowed the graph by 17.5% (scripts/bench_record.py). The tap adds no network
//! traffic; the publishing thread only clones each sample into a channel, and a writer thread
//! at the SCHED_IDLE policy encodes (1-3 µs per sample) and writes it in idle CPU time. What it records is what the graph's nodes published, each sample's bytes exactly
//! as its publisher puts them on the wire (same serializer, CDR little endian, with the 4-byte
//! encapsulation header); samples from publishers outside the graph are not in it (record those
//! with `gmah-record record`, which listens on the wire like `ros2 bag record`).
//!
//! Time: a sample's time is its publish time (read right after the sample was handed to DDS;
//! the tap's work comes after the send so it stays off the lockstep's critical path), in
//! nanoseconds since the Unix epoch, taken from one
//! wall-clock reading at start plus a monotonic clock, so it never goes back within a part file
//! (which lets the merge stream the parts instead of sorting them in memory).
//!
//! Part file format (little endian): the magic `GMAHTAP1`, then records. A channel record
//! (`1`, u16 id, u16 length + topic, u16 length + type name such as `GridState`) comes before
//! the first message on its topic; a message record is `2`, u16 channel id, u64 time, u32
//! length, then the sample bytes. Files are flushed at most ~100 ms apart and when the node
//! ends, so a node killed with SIGKILL loses at most its last ~100 ms; the reader treats a
//! cut-off last record as the end of the file and reports it ([`TapReader::truncated`]).

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Duration;

use anyhow::Context as _;
use gmah_msgs::RosMessage;

mod part;
use part::TapClock;
pub use part::*;

/// The environment variable that turns the tap on: the folder the part files go to.
pub const RECORD_DIR_ENV: &str = "GMAH_RECORD_DIR";
// ---- the process-wide tap behind `node::publish` ----
//
// The publishing thread only clones the sample, reads the clock and pushes both into a channel
// (no system call: the writer thread is not woken per sample). A writer thread with the
// SCHED_IDLE policy drains the channel every few milliseconds, encodes and writes: it runs when
// a core would otherwise idle, which on 2 cores shared by 5 lockstep processes is most of the
// time, so recording stays off the graph's critical path. Doing the encoding in the publishing
// thread instead cost the graph ~13% of its steps/s (scripts/bench_record.py).

/// A sample waiting for the writer thread.
struct Pending {
    topic: String,
    time_ns: u64,
    sample: Box<dyn Sample>,
}

/// A message the writer thread can encode.
trait Sample: Send {
    fn type_name(&self) -> &'static str;
    fn encode(&self, out: &mut Vec<u8>);
}

impl<M: RosMessage> Sample for M {
    fn type_name(&self) -> &'static str {
        M::NAME
    }
    fn encode(&self, out: &mut Vec<u8>) {
        encode_into(self, out)
    }
}

/// A sample of a standard ROS 2 type (not `gmah_msgs`), tapped under its full type name.
struct Standard<M> {
    ros_type: &'static str,
    msg: M,
}

impl<M: serde::Serialize + Send> Sample for Standard<M> {
    fn type_name(&self) -> &'static str {
        self.ros_type
    }
    fn encode(&self, out: &mut Vec<u8>) {
        encode_into(&self.msg, out)
    }
}

/// How often the writer thread drains the channel.
const DRAIN_EVERY: Duration = Duration::from_millis(5);

struct Tap {
    clock: TapClock,
    sender: std::sync::mpsc::Sender<Pending>,
    writer: std::thread::JoinHandle<anyhow::Result<u64>>,
    path: PathBuf,
}

static ACTIVE: AtomicBool = AtomicBool::new(false);
static TAP: Mutex<Option<Tap>> = Mutex::new(None);
static DROPPED: AtomicU64 = AtomicU64::new(0);

/// Turns the tap on if `GMAH_RECORD_DIR` is set: opens `<dir>/<node>-<pid>.tap` (`node` is the
/// fully qualified name with `/` as `.`) and starts the writer thread. Returns the part file.
pub fn start_from_env(node_fqn: &str) -> anyhow::Result<Option<PathBuf>> {
    let Some(dir) = std::env::var_os(RECORD_DIR_ENV) else {
        return Ok(None);
    };
    let dir = PathBuf::from(dir);
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("{RECORD_DIR_ENV}: creating {}", dir.display()))?;
    let stem = node_fqn.trim_start_matches('/').replace('/', ".");
    let path = dir.join(format!("{stem}-{}.{PART_EXTENSION}", std::process::id()));
    let file = File::create(&path)
        .with_context(|| format!("{RECORD_DIR_ENV}: creating {}", path.display()))?;
    let mut writer = TapWriter::new(BufWriter::with_capacity(1 << 18, file))
        .with_context(|| format!("writing {}", path.display()))?;
    let (sender, inbox) = std::sync::mpsc::channel::<Pending>();
    let shown = path.display().to_string();
    let writer = std::thread::Builder::new()
        .name("gmah-tap".into())
        .spawn(move || -> anyhow::Result<u64> {
            idle_priority();
            let mut scratch = Vec::with_capacity(4096);
            loop {
                let open = loop {
                    match inbox.try_recv() {
                        Ok(p) => {
                            scratch.clear();
                            p.sample.encode(&mut scratch);
                            writer
                                .record_bytes(&p.topic, p.sample.type_name(), p.time_ns, &scratch)
                                .with_context(|| format!("writing {shown}"))?;
                        }
                        Err(std::sync::mpsc::TryRecvError::Empty) => break true,
                        Err(std::sync::mpsc::TryRecvError::Disconnected) => break false,
                    }
                };
                if !open {
                    writer
                        .flush()
                        .with_context(|| format!("finishing {shown}"))?;
                    return Ok(writer.messages);
                }
                std::thread::sleep(DRAIN_EVERY);
            }
        })
        .context("starting the recording thread")?;
    *TAP.lock().unwrap_or_else(|e| e.into_inner()) = Some(Tap {
        clock: TapClock::new(),
        sender,
        writer,
        path: path.clone(),
    });
    ACTIVE.store(true, Ordering::Release);
    Ok(Some(path))
}

/// Gives the calling thread the SCHED_IDLE policy (it runs only on otherwise idle CPU time);
/// if the kernel refuses, the lowest nice value.
fn idle_priority() {
    use nix::libc;
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain system calls on the calling thread (pid 0) with a valid parameter struct.
    let idle = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } == 0;
    if !idle {
        // SAFETY: as above; on Linux the nice value of PRIO_PROCESS 0 is the calling thread's.
        unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 19) };
    }
}

/// Whether this process records what it publishes.
pub fn is_on() -> bool {
    ACTIVE.load(Ordering::Acquire)
}

/// Hands `msg`, published on `topic` just now, to the writer thread if the tap is on.
pub fn tap<M: RosMessage>(topic: &str, msg: M) {
    if !ACTIVE.load(Ordering::Acquire) {
        return;
    }
    let guard = TAP.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(tap) = guard.as_ref() {
        let pending = Pending {
            topic: topic.to_string(),
            time_ns: tap.clock.now_ns(),
            sample: Box::new(msg),
        };
        if tap.sender.send(pending).is_err() {
            // The writer thread stopped on an error; `finish` reports it.
            DROPPED.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// [`tap`] for a standard ROS 2 type, `ros_type` as `pkg/msg/Type` (the sim's visualization
/// topics): `gmah-record merge` gives it the schema of [`crate::ros_types`].
pub fn tap_standard<M: serde::Serialize + Send + 'static>(
    topic: &str,
    ros_type: &'static str,
    msg: M,
) {
    if !ACTIVE.load(Ordering::Acquire) {
        return;
    }
    let guard = TAP.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(tap) = guard.as_ref() {
        let pending = Pending {
            topic: topic.to_string(),
            time_ns: tap.clock.now_ns(),
            sample: Box::new(Standard { ros_type, msg }),
        };
        if tap.sender.send(pending).is_err() {
            DROPPED.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Stops the tap at the end of `node_main`: the writer thread writes what is queued, flushes
/// and closes the part file. Returns the samples written.
pub fn finish() -> Option<u64> {
    ACTIVE.store(false, Ordering::Release);
    let tap = TAP.lock().unwrap_or_else(|e| e.into_inner()).take()?;
    drop(tap.sender);
    let dropped = DROPPED.load(Ordering::Relaxed);
    match tap.writer.join() {
        Ok(Ok(n)) => {
            log::debug!("recorded {n} samples to {}", tap.path.display());
            Some(n)
        }
        Ok(Err(e)) => {
            log::error!("recording stopped early ({dropped} samples not recorded): {e:#}");
            None
        }
        Err(_) => {
            log::error!("the recording thread of {} panicked", tap.path.display());
            None
        }
    }
}
