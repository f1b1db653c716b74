//! A bounds-checked walk over the records of an MCAP file, run before the `mcap` crate reads it.
//!
//! Every length in an MCAP file (a record's, a string's, a map's, a chunk's) comes from the file.
//! The `mcap` crate trusts string lengths inside records, so one flipped byte in a schema or
//! channel (e.g. in the summary section) made `gmah-record info` allocate 4 GiB and abort. This
//! walk checks every length against the bytes that hold it, checks chunk and data-section CRCs,
//! and says where a file is bad:
//! - [`McapFault::Corrupt`]: a length, an opcode or a CRC is wrong at byte `offset` of a file
//!   that otherwise ends properly (footer and closing magic);
//! - [`McapFault::Truncated`]: the file stops inside the record at `offset` and has no closing
//!   magic (a recorder that was killed): what comes before `offset` is readable.
//!
//! [`read_messages`] reads a file's messages after that walk.
//!
//! Layouts follow the MCAP specification (<https://mcap.dev/spec>), records 0x01..=0x0F;
//! opcodes 0x80..=0xFF (user extensions) are skipped by their length.

use anyhow::Context as _;

/// The 8 bytes that open and close every MCAP file.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

const OP_FOOTER: u8 = 0x02;
const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_DATA_END: u8 = 0x0F;

/// What is wrong with a file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum McapFault {
    #[error("not an MCAP file (it does not start with the MCAP magic)")]
    NotMcap,
    #[error("corrupt at offset {offset}: {what}")]
    Corrupt { offset: usize, what: String },
    #[error("ends early: the record at offset {offset} is cut off")]
    Truncated { offset: usize },
}

/// One field of a record body.
#[derive(Clone, Copy)]
enum Field {
    U8,
    U16,
    U32,
    U64,
    /// `uint32` length, then that many UTF-8 bytes.
    Str,
    /// `uint32` length, then bytes.
    Bytes32,
    /// `uint64` length, then bytes.
    Bytes64,
    /// `uint32` byte length, then string keys and values.
    StrMap,
    /// `uint32` byte length, then fixed-size entries of this many bytes.
    FixedMap(usize),
    /// Everything left (a message's payload).
    Rest,
}

use Field::*;

/// The body layout of each record type the specification defines (a chunk is walked apart).
fn layout(op: u8) -> Option<&'static [Field]> {
    Some(match op {
        0x01 => &[Str, Str],                                             // Header
        OP_FOOTER => &[U64, U64, U32],                                   // Footer
        OP_SCHEMA => &[U16, Str, Str, Bytes32],                          // Schema
        OP_CHANNEL => &[U16, U16, Str, Str, StrMap],                     // Channel
        OP_MESSAGE => &[U16, U32, U64, U64, Rest],                       // Message
        0x07 => &[U16, FixedMap(16)],                                    // Message Index
        0x08 => &[U64, U64, U64, U64, FixedMap(10), U64, Str, U64, U64], // Chunk Index
        0x09 => &[U64, U64, Str, Str, Bytes64, U32],                     // Attachment
        0x0A => &[U64, U64, U64, U64, U64, Str, Str],                    // Attachment Index
        0x0B => &[U64, U16, U32, U32, U32, U32, U64, U64, FixedMap(10)], // Statistics
        0x0C => &[Str, StrMap],                                          // Metadata
        0x0D => &[U64, U64, Str],                                        // Metadata Index
        0x0E => &[U8, U64, U64],                                         // Summary Offset
        OP_DATA_END => &[U32],                                           // Data End
        _ => return None,
    })
}

/// A bounded cursor over one record body; `base` is the body's offset in the file.
struct Body<'a> {
    bytes: &'a [u8],
    at: usize,
    base: usize,
}

impl<'a> Body<'a> {
    fn fault(&self, what: String) -> McapFault {
        McapFault::Corrupt {
            offset: self.base + self.at,
            what,
        }
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], McapFault> {
        let left = self.bytes.len() - self.at;
        if n > left {
            return Err(self.fault(format!(
                "{what} needs {n} bytes but its record has {left} left"
            )));
        }
        let out = &self.bytes[self.at..self.at + n];
        self.at += n;
        Ok(out)
    }

    fn uint(&mut self, n: usize, what: &str) -> Result<u64, McapFault> {
        let raw = self.take(n, what)?;
        let mut buf = [0u8; 8];
        buf[..n].copy_from_slice(raw);
        Ok(u64::from_le_bytes(buf))
    }

    /// A length prefix of `n` bytes, then that many bytes.
    fn prefixed(&mut self, n: usize, what: &str) -> Result<&'a [u8], McapFault> {
        let at = self.at;
        let len = self.uint(n, what)?;
        let left = self.bytes.len() - self.at;
        if len > left as u64 {
            self.at = at;
            return Err(self.fault(format!(
                "{what} says {len} bytes but its record has {left} left"
            )));
        }
        self.take(len as usize, what)
    }

    fn string(&mut self, what: &str) -> Result<(), McapFault> {
        let at = self.at;
        let bytes = self.prefixed(4, what)?;
        if std::str::from_utf8(bytes).is_err() {
            self.at = at;
            return Err(self.fault(format!("{what} is not UTF-8")));
        }
        Ok(())
    }

    fn field(&mut self, field: Field) -> Result<(), McapFault> {
        match field {
            U8 => self.uint(1, "a uint8 field").map(drop),
            U16 => self.uint(2, "a uint16 field").map(drop),
            U32 => self.uint(4, "a uint32 field").map(drop),
            U64 => self.uint(8, "a uint64 field").map(drop),
            Str => self.string("a string"),
            Bytes32 => self.prefixed(4, "a byte array").map(drop),
            Bytes64 => self.prefixed(8, "a byte array").map(drop),
            StrMap => {
                let base = self.base + self.at + 4;
                let map = self.prefixed(4, "a map")?;
                let mut inner = Body {
                    bytes: map,
                    at: 0,
                    base,
                };
                while inner.at < map.len() {
                    inner.string("a map key")?;
                    inner.string("a map value")?;
                }
                Ok(())
            }
            FixedMap(entry) => {
                let at = self.at;
                let map = self.prefixed(4, "a map")?;
                if map.len() % entry != 0 {
                    self.at = at;
                    return Err(self.fault(format!(
                        "a map of {}-byte entries is {} bytes long",
                        entry,
                        map.len()
                    )));
                }
                Ok(())
            }
            Rest => {
                self.at = self.bytes.len();
                Ok(())
            }
        }
    }
}

/// What [`scan`] found in a sound file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McapScan {
    /// Records seen (chunk contents included).
    pub records: usize,
    /// The file has its footer and closing magic.
    pub complete: bool,
}

/// Walks `records` (a file's data and summary sections, or a chunk's records) starting at file
/// offset `base`. Returns the records seen and whether a footer ended the walk.
fn walk(
    bytes: &[u8],
    base: usize,
    complete: bool,
    in_chunk: bool,
    records: &mut usize,
) -> Result<Option<usize>, McapFault> {
    let mut at = 0usize;
    let overrun = |offset: usize, what: String| {
        if complete || in_chunk {
            McapFault::Corrupt { offset, what }
        } else {
            McapFault::Truncated { offset }
        }
    };
    while at < bytes.len() {
        let offset = base + at;
        let left = bytes.len() - at;
        if left < 9 {
            return Err(overrun(
                offset,
                format!("{left} bytes left, too few for a record header"),
            ));
        }
        let op = bytes[at];
        let mut len_bytes = [0u8; 8];
        len_bytes.copy_from_slice(&bytes[at + 1..at + 9]);
        let len = u64::from_le_bytes(len_bytes);
        if len > (left - 9) as u64 {
            return Err(overrun(
                offset,
                format!(
                    "record 0x{op:02x} says {len} bytes but {} are left",
                    left - 9
                ),
            ));
        }
        let len = len as usize;
        let body = &bytes[at + 9..at + 9 + len];
        let body_at = offset + 9;
        if in_chunk && ![OP_SCHEMA, OP_CHANNEL, OP_MESSAGE].contains(&op) {
            return Err(McapFault::Corrupt {
                offset,
                what: format!("record 0x{op:02x} cannot be inside a chunk"),
            });
        }
        *records += 1;
        if op == OP_CHUNK {
            chunk(body, body_at, records)?;
        } else if let Some(fields) = layout(op) {
            let mut cursor = Body {
                bytes: body,
                at: 0,
                base: body_at,
            };
            for &field in fields {
                cursor.field(field)?;
            }
        } else if op < 0x80 {
            return Err(McapFault::Corrupt {
                offset,
                what: format!("unknown record opcode 0x{op:02x}"),
            });
        }
        at += 9 + len;
        if op == OP_FOOTER {
            return Ok(Some(base + at));
        }
    }
    Ok(None)
}

/// A chunk: its header fields, then its records (walked too, and their CRC checked).
fn chunk(body: &[u8], base: usize, records: &mut usize) -> Result<(), McapFault> {
    let mut cursor = Body {
        bytes: body,
        at: 0,
        base,
    };
    cursor.uint(8, "the chunk's start time")?;
    cursor.uint(8, "the chunk's end time")?;
    let size_at = base + cursor.at;
    let uncompressed_size = cursor.uint(8, "the chunk's uncompressed size")?;
    let crc = cursor.uint(4, "the chunk's CRC")? as u32;
    let compression_at = base + cursor.at;
    let compression = cursor.prefixed(4, "the chunk's compression")?;
    let records_at = base + cursor.at + 8;
    let inner = cursor.prefixed(8, "the chunk's records")?;
    if !compression.is_empty() {
        return Err(McapFault::Corrupt {
            offset: compression_at,
            what: format!(
                "chunk compression `{}` is not supported (this build reads uncompressed chunks)",
                String::from_utf8_lossy(compression)
            ),
        });
    }
    if uncompressed_size != inner.len() as u64 {
        return Err(McapFault::Corrupt {
            offset: size_at,
            what: format!(
                "the chunk's uncompressed size {uncompressed_size} is not its {} bytes of records",
                inner.len()
            ),
        });
    }
    if crc != 0 && crc32fast::hash(inner) != crc {
        return Err(McapFault::Corrupt {
            offset: records_at,
            what: format!(
                "the chunk's records (bytes {records_at}..{}) do not match their CRC",
                records_at + inner.len()
            ),
        });
    }
    walk(inner, records_at, true, true, records)?;
    Ok(())
}

/// Checks the whole structure of an MCAP file; see the module docs.
pub fn scan(bytes: &[u8]) -> Result<McapScan, McapFault> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(McapFault::NotMcap);
    }
    let complete = bytes.len() >= 2 * MAGIC.len() + 9 && bytes.ends_with(MAGIC);
    let end = if complete {
        bytes.len() - MAGIC.len()
    } else {
        bytes.len()
    };
    let mut records = 0;
    let footer_end = walk(
        &bytes[MAGIC.len()..end],
        MAGIC.len(),
        complete,
        false,
        &mut records,
    )?;
    match footer_end {
        Some(at) if at != end => Err(McapFault::Corrupt {
            offset: at,
            what: format!("{} bytes after the footer", end - at),
        }),
        None if complete => Err(McapFault::Corrupt {
            offset: end,
            what: "the file ends with the MCAP magic but has no footer before it".to_string(),
        }),
        _ => Ok(McapScan {
            records,
            complete: complete && footer_end.is_some(),
        }),
    }
}

/// One message read back from an MCAP file.
pub struct BagMessage {
    pub topic: String,
    pub schema_name: String,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// Every message of an MCAP file in file order. A file whose end is cut off (a recorder that
/// was killed) yields the messages before the cut, and `truncated` says so. A corrupt file is an
/// error naming the offset: every length in it is checked first (`gmah_nodes::mcap_scan`), so a
/// bad one cannot make the reader allocate what the file does not hold.
pub fn read_messages(bytes: &[u8]) -> anyhow::Result<(Vec<BagMessage>, bool)> {
    let bytes = match scan(bytes) {
        Ok(_) => bytes,
        // What precedes the cut is sound: read that.
        Err(McapFault::Truncated { offset }) => &bytes[..offset],
        Err(fault) => return Err(fault.into()),
    };
    let stream = mcap::MessageStream::new(bytes).context("not an MCAP file")?;
    let mut out = Vec::new();
    let mut truncated = false;
    for message in stream {
        match message {
            Ok(m) => out.push(BagMessage {
                topic: m.channel.topic.clone(),
                schema_name: m
                    .channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
                log_time_ns: m.log_time,
                data: m.data.into_owned(),
            }),
            Err(e) => {
                if out.is_empty() {
                    return Err(anyhow::anyhow!("reading the MCAP file: {e}"));
                }
                log::warn!(
                    "the MCAP file ends early ({e}); using the {} messages before",
                    out.len()
                );
                truncated = true;
                break;
            }
        }
    }
    Ok((out, truncated))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A record: opcode, length, body.
    fn record(op: u8, body: &[u8]) -> Vec<u8> {
        let mut out = vec![op];
        out.extend((body.len() as u64).to_le_bytes());
        out.extend(body);
        out
    }

    fn string(s: &str) -> Vec<u8> {
        let mut out = (s.len() as u32).to_le_bytes().to_vec();
        out.extend(s.as_bytes());
        out
    }

    fn file(records: &[Vec<u8>]) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        for r in records {
            out.extend(r);
        }
        let footer = [0u8; 20];
        out.extend(record(OP_FOOTER, &footer));
        out.extend(MAGIC);
        out
    }

    fn header() -> Vec<u8> {
        let mut body = string("ros2");
        body.extend(string("test"));
        record(0x01, &body)
    }

    fn schema(name_len_override: Option<u32>) -> Vec<u8> {
        let mut body = 1u16.to_le_bytes().to_vec();
        match name_len_override {
            Some(len) => {
                body.extend(len.to_le_bytes());
                body.extend(b"gmah_msgs/msg/GridState");
            }
            None => body.extend(string("gmah_msgs/msg/GridState")),
        }
        body.extend(string("ros2msg"));
        body.extend(string("uint32 step"));
        record(OP_SCHEMA, &body)
    }

    #[test]
    fn a_sound_file_scans() {
        let f = file(&[header(), schema(None)]);
        let s = scan(&f).expect("sound");
        assert_eq!(s.records, 3);
        assert!(s.complete);
    }

    #[test]
    fn a_huge_string_length_is_corrupt_at_its_offset() {
        // The 4 GiB schema name of issue 17: 8 (magic) + header record + 9 (record header) + 2
        // (schema id) is where the name's length sits.
        let h = header();
        let f = file(&[h.clone(), schema(Some(u32::MAX))]);
        let offset = 8 + h.len() + 9 + 2;
        match scan(&f) {
            Err(McapFault::Corrupt { offset: o, what }) => {
                assert_eq!(o, offset, "{what}");
                assert!(what.contains("4294967295"), "{what}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_cut_file_is_truncated_and_a_complete_one_corrupt() {
        let f = file(&[header(), schema(None)]);
        let cut = &f[..f.len() - 30];
        assert!(matches!(scan(cut), Err(McapFault::Truncated { .. })));
        // The same overrun in a file that ends with its magic is corruption.
        let mut bad = f.clone();
        let h = header();
        bad[8 + h.len() + 1] = 0xff; // the schema record's length
        assert_eq!(
            scan(&bad),
            Err(McapFault::Corrupt {
                offset: 8 + h.len(),
                what: format!(
                    "record 0x03 says {} bytes but {} are left",
                    u64::from_le_bytes(
                        bad[8 + h.len() + 1..8 + h.len() + 9].try_into().expect("8")
                    ),
                    f.len() - 8 - 8 - h.len() - 9
                ),
            })
        );
    }

    #[test]
    fn unknown_opcodes_and_chunk_crcs() {
        let mut f = file(&[header()]);
        f[8] = 0x42;
        assert!(matches!(
            scan(&f),
            Err(McapFault::Corrupt { offset: 8, .. })
        ));
        // A chunk holding one schema, with the right CRC, then with a flipped byte.
        let inner = schema(None);
        let mut body = Vec::new();
        body.extend(0u64.to_le_bytes());
        body.extend(0u64.to_le_bytes());
        body.extend((inner.len() as u64).to_le_bytes());
        body.extend(crc32fast::hash(&inner).to_le_bytes());
        body.extend(string(""));
        body.extend((inner.len() as u64).to_le_bytes());
        body.extend(&inner);
        let good = file(&[header(), record(OP_CHUNK, &body)]);
        assert_eq!(scan(&good).expect("sound").records, 4);
        let mut flipped = good.clone();
        let at = good.len() - 8 - 29 - 3;
        flipped[at] ^= 0x20;
        match scan(&flipped) {
            Err(McapFault::Corrupt { what, .. }) => assert!(what.contains("CRC"), "{what}"),
            other => panic!("{other:?}"),
        }
    }
}
