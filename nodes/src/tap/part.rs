//! The part-file format of the tap (see [`super`] for the layout): encoding a sample as RustDDS
//! sends it, [`TapWriter`] appending channel and message records with a monotonic clock, and
//! [`TapReader`] reading them back (a cut-off last record ends the file), plus listing a folder's
//! part files.

use super::*;
use gmah_msgs::RosMessage;
use ros2_client::dds::rustdds::serialization::to_writer_with_rep_id;
use ros2_client::dds::rustdds::RepresentationIdentifier;
use std::collections::HashMap;
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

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
pub(super) struct TapClock {
    wall_at_start_ns: u64,
    start: Instant,
}

impl TapClock {
    pub(super) fn new() -> Self {
        TapClock {
            wall_at_start_ns: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64),
            start: Instant::now(),
        }
    }

    pub(super) fn now_ns(&self) -> u64 {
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
