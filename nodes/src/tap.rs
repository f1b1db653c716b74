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

use std::collections::HashMap;
use std::fs::File;
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context as _;
use gmah_msgs::RosMessage;
use ros2_client::dds::rustdds::serialization::to_writer_with_rep_id;
use ros2_client::dds::rustdds::RepresentationIdentifier;

/// The environment variable that turns the tap on: the folder the part files go to.
pub const RECORD_DIR_ENV: &str = "GMAH_RECORD_DIR";
/// Extension of the part files.
pub const PART_EXTENSION: &str = "tap";

const MAGIC: &[u8; 8] = b"GMAHTAP1";
const TAG_CHANNEL: u8 = 1;
const TAG_MESSAGE: u8 = 2;
/// Longest time buffered samples wait before they are written out.
const FLUSH_EVERY: Duration = Duration::from_millis(100);

/// Appends the serialized form of `msg` as RustDDS sends it to `out`: the encapsulation header
/// for CDR little endian, the CDR body, and zeros up to a multiple of 4 bytes (RTPS pads the
/// serialized payload; CDR readers ignore the trailing zeros).
pub fn encode_into<M: serde::Serialize>(msg: &M, out: &mut Vec<u8>) {
    let start = out.len();
    out.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
    to_writer_with_rep_id(&mut *out, msg, RepresentationIdentifier::CDR_LE)
        .expect("CDR-serialising plain numbers and sequences into a Vec cannot fail");
    let len = out.len() - start;
    out.resize(start + len.next_multiple_of(4), 0);
}

/// Wall-clock nanoseconds that never go back: one reading of the system clock at start plus a
/// monotonic clock.
#[derive(Debug, Clone, Copy)]
struct TapClock {
    wall_at_start_ns: u64,
    start: Instant,
}

impl TapClock {
    fn new() -> Self {
        TapClock {
            wall_at_start_ns: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64),
            start: Instant::now(),
        }
    }

    fn now_ns(&self) -> u64 {
        self.wall_at_start_ns + self.start.elapsed().as_nanos() as u64
    }
}

/// Writes one part file.
pub struct TapWriter<W: Write> {
    out: W,
    channels: HashMap<String, u16>,
    scratch: Vec<u8>,
    clock: TapClock,
    last_flush: Instant,
    /// Samples written.
    pub messages: u64,
}

impl<W: Write> TapWriter<W> {
    /// Starts a part file on `out` (writes the magic).
    pub fn new(mut out: W) -> io::Result<Self> {
        out.write_all(MAGIC)?;
        Ok(TapWriter {
            out,
            channels: HashMap::new(),
            scratch: Vec::with_capacity(4096),
            clock: TapClock::new(),
            last_flush: Instant::now(),
            messages: 0,
        })
    }

    /// Records `msg` as published on `topic` now.
    pub fn record<M: RosMessage>(&mut self, topic: &str, msg: &M) -> io::Result<()> {
        let mut bytes = std::mem::take(&mut self.scratch);
        bytes.clear();
        encode_into(msg, &mut bytes);
        let result = self.record_bytes(topic, M::NAME, self.clock.now_ns(), &bytes);
        self.scratch = bytes;
        result
    }

    /// Records an already serialized sample (encapsulation header + CDR) of type `type_name`
    /// (e.g. `GridState`) on `topic` at `time_ns`.
    pub fn record_bytes(
        &mut self,
        topic: &str,
        type_name: &str,
        time_ns: u64,
        sample: &[u8],
    ) -> io::Result<()> {
        let id = match self.channels.get(topic) {
            Some(&id) => id,
            None => self.add_channel(topic, type_name)?,
        };
        let len = u32::try_from(sample.len())
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "sample over 4 GiB"))?;
        self.out.write_all(&[TAG_MESSAGE])?;
        self.out.write_all(&id.to_le_bytes())?;
        self.out.write_all(&time_ns.to_le_bytes())?;
        self.out.write_all(&len.to_le_bytes())?;
        self.out.write_all(sample)?;
        self.messages += 1;
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    fn add_channel(&mut self, topic: &str, type_name: &str) -> io::Result<u16> {
        let id = u16::try_from(self.channels.len())
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "over 65536 topics"))?;
        self.out.write_all(&[TAG_CHANNEL])?;
        self.out.write_all(&id.to_le_bytes())?;
        write_str(&mut self.out, topic)?;
        write_str(&mut self.out, type_name)?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes out everything buffered.
    pub fn flush(&mut self) -> io::Result<()> {
        self.last_flush = Instant::now();
        self.out.flush()
    }
}

fn write_str<W: Write>(out: &mut W, s: &str) -> io::Result<()> {
    let len = u16::try_from(s.len())
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "name over 64 KiB"))?;
    out.write_all(&len.to_le_bytes())?;
    out.write_all(s.as_bytes())
}

/// One recorded sample.
#[derive(Debug, Clone, PartialEq)]
pub struct TapMessage {
    /// Index of the topic in [`TapReader::channels`].
    pub channel: u16,
    pub time_ns: u64,
    /// Encapsulation header + CDR body.
    pub data: Vec<u8>,
}

/// The largest sample a part file may hold. The graph's samples are a few KiB; the limit keeps
/// a corrupt length from costing gigabytes.
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;

/// Reads one part file, message by message.
pub struct TapReader<R: Read> {
    input: R,
    /// `(topic, type name)` per channel id.
    pub channels: Vec<(String, String)>,
    /// The file ended inside a record (its writer was killed mid-write); that record is dropped.
    pub truncated: bool,
    offset: u64,
}

impl<R: Read> TapReader<R> {
    /// Checks the magic; `name` is used in errors.
    pub fn new(mut input: R, name: &str) -> anyhow::Result<Self> {
        let mut magic = [0u8; 8];
        input
            .read_exact(&mut magic)
            .with_context(|| format!("{name}: too short for a tap part file"))?;
        if &magic != MAGIC {
            anyhow::bail!("{name}: not a tap part file (magic {magic:02x?}, expected GMAHTAP1)");
        }
        Ok(TapReader {
            input,
            channels: Vec::new(),
            truncated: false,
            offset: 8,
        })
    }

    /// The next message, `None` at the end of the file (or at a cut-off last record).
    pub fn next_message(&mut self) -> anyhow::Result<Option<TapMessage>> {
        loop {
            let mut tag = [0u8; 1];
            match self.input.read(&mut tag) {
                Ok(0) => return Ok(None),
                Ok(_) => {}
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e).context(format!("reading at byte {}", self.offset)),
            }
            let at = self.offset;
            self.offset += 1;
            let parsed = match tag[0] {
                TAG_CHANNEL => self.read_channel().map(|()| None),
                TAG_MESSAGE => self.read_message().map(Some),
                other => anyhow::bail!("unknown record tag {other} at byte {at}"),
            };
            match parsed {
                Ok(Some(m)) => return Ok(Some(m)),
                Ok(None) => continue,
                Err(e) if is_eof(&e) => {
                    self.truncated = true;
                    return Ok(None);
                }
                Err(e) => return Err(e).context(format!("record at byte {at}")),
            }
        }
    }

    fn read_channel(&mut self) -> anyhow::Result<()> {
        let id = u16::from_le_bytes(self.take::<2>()?);
        let topic = self.take_str()?;
        let ty = self.take_str()?;
        if usize::from(id) != self.channels.len() {
            anyhow::bail!(
                "channel id {id} out of order (expected {})",
                self.channels.len()
            );
        }
        self.channels.push((topic, ty));
        Ok(())
    }

    fn read_message(&mut self) -> anyhow::Result<TapMessage> {
        let channel = u16::from_le_bytes(self.take::<2>()?);
        let time_ns = u64::from_le_bytes(self.take::<8>()?);
        let len = u32::from_le_bytes(self.take::<4>()?) as usize;
        if len > MAX_MESSAGE_BYTES {
            anyhow::bail!(
                "message length {len} exceeds the {} MiB limit (a corrupt part file)",
                MAX_MESSAGE_BYTES >> 20
            );
        }
        // Read, don't pre-allocate: a length the file does not hold costs only what it holds.
        let mut data = Vec::new();
        (&mut self.input).take(len as u64).read_to_end(&mut data)?;
        if data.len() < len {
            return Err(io::Error::from(io::ErrorKind::UnexpectedEof).into());
        }
        self.offset += len as u64;
        if usize::from(channel) >= self.channels.len() {
            anyhow::bail!("message on undeclared channel {channel}");
        }
        Ok(TapMessage {
            channel,
            time_ns,
            data,
        })
    }

    fn take<const N: usize>(&mut self) -> io::Result<[u8; N]> {
        let mut b = [0u8; N];
        self.input.read_exact(&mut b)?;
        self.offset += N as u64;
        Ok(b)
    }

    fn take_str(&mut self) -> anyhow::Result<String> {
        let len = u16::from_le_bytes(self.take::<2>()?) as usize;
        let mut b = vec![0u8; len];
        self.input.read_exact(&mut b)?;
        self.offset += len as u64;
        String::from_utf8(b).context("a name that is not UTF-8")
    }
}

fn is_eof(e: &anyhow::Error) -> bool {
    e.downcast_ref::<io::Error>()
        .is_some_and(|e| e.kind() == io::ErrorKind::UnexpectedEof)
}

/// The part files in `dir`, sorted by name.
pub fn part_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut parts: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading the part folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == PART_EXTENSION))
        .collect();
    parts.sort();
    Ok(parts)
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use gmah_msgs::{Action, GridState};

    fn sample_state() -> GridState {
        GridState {
            step: 7,
            agent_rows: vec![0, 1, 2],
            ..Default::default()
        }
    }

    #[test]
    fn written_parts_read_back_in_order() {
        let mut w = TapWriter::new(Vec::new()).unwrap();
        w.record("/sim/state", &sample_state()).unwrap();
        w.record(
            "/robot_0/action",
            &Action {
                action: 2,
                ..Default::default()
            },
        )
        .unwrap();
        w.record("/sim/state", &sample_state()).unwrap();
        assert_eq!(w.messages, 3);
        let bytes = w.out.clone();
        let mut r = TapReader::new(&bytes[..], "test").unwrap();
        let mut got = Vec::new();
        while let Some(m) = r.next_message().unwrap() {
            got.push(m);
        }
        assert!(!r.truncated);
        assert_eq!(
            r.channels,
            vec![
                ("/sim/state".to_string(), "GridState".to_string()),
                ("/robot_0/action".to_string(), "Action".to_string()),
            ]
        );
        assert_eq!(
            got.iter().map(|m| m.channel).collect::<Vec<_>>(),
            vec![0, 1, 0]
        );
        assert!(got.windows(2).all(|p| p[0].time_ns <= p[1].time_ns));
        let mut expected = Vec::new();
        encode_into(&sample_state(), &mut expected);
        assert_eq!(got[0].data, expected);
        assert_eq!(&got[0].data[..4], &[0, 1, 0, 0]);
    }

    #[test]
    fn the_sample_bytes_are_what_a_ros2_client_publisher_sends() {
        // ros2-client's publishers are `DataWriterCdr`s: this adapter, whose encoding goes into
        // the encapsulation header.
        use ros2_client::dds::rustdds::no_key::SerializerAdapter as _;
        use ros2_client::dds::rustdds::CDRSerializerAdapter;
        type Wire = CDRSerializerAdapter<GridState>;
        let mut ours = Vec::new();
        encode_into(&sample_state(), &mut ours);
        let body = Wire::to_bytes(&sample_state()).expect("serialise");
        assert_eq!(&ours[..2], &Wire::output_encoding().to_bytes());
        assert_eq!(&ours[4..4 + body.len()], &body[..]);
        assert!(ours[4 + body.len()..].iter().all(|&b| b == 0));
        assert_eq!(ours.len() % 4, 0);
        // An odd-sized sample (Action: 10 bytes of CDR) gets 2 bytes of padding.
        let mut action = Vec::new();
        encode_into(&Action::default(), &mut action);
        assert_eq!(action.len(), 16);
    }

    #[test]
    fn a_cut_off_last_record_ends_the_file_and_is_reported() {
        let mut w = TapWriter::new(Vec::new()).unwrap();
        w.record("/sim/state", &sample_state()).unwrap();
        w.record("/sim/state", &sample_state()).unwrap();
        let bytes = w.out.clone();
        for cut in [bytes.len() - 1, bytes.len() - 10] {
            let mut r = TapReader::new(&bytes[..cut], "test").unwrap();
            assert!(r.next_message().unwrap().is_some());
            assert!(r.next_message().unwrap().is_none());
            assert!(r.truncated, "cut at {cut}");
        }
    }

    #[test]
    fn corrupt_parts_are_refused_with_the_place() {
        let err = TapReader::new(&b"NOTATAPFILE"[..], "x.tap")
            .err()
            .expect("bad magic refused");
        assert!(format!("{err:#}").contains("x.tap: not a tap part file"));
        let mut bytes = MAGIC.to_vec();
        bytes.push(9);
        let mut r = TapReader::new(&bytes[..], "x.tap").unwrap();
        let err = r.next_message().unwrap_err();
        assert!(
            format!("{err:#}").contains("unknown record tag 9 at byte 8"),
            "{err:#}"
        );
        // A message on a channel that was never declared.
        let mut bytes = MAGIC.to_vec();
        bytes.extend_from_slice(&[TAG_MESSAGE, 3, 0]);
        bytes.extend_from_slice(&0u64.to_le_bytes());
        bytes.extend_from_slice(&0u32.to_le_bytes());
        let mut r = TapReader::new(&bytes[..], "x.tap").unwrap();
        let err = r.next_message().unwrap_err();
        assert!(
            format!("{err:#}").contains("undeclared channel 3"),
            "{err:#}"
        );
    }
}
