//! The `.msg` files are the source of truth: parse them and check that every Rust struct has the
//! same fields, in the same order, with the same ROS types (read off the structs' own serde
//! serialisation, so nothing is listed twice by hand), and that CDR lays them out as ROS 2 does.

use std::collections::BTreeMap;
use std::path::Path;

use gmah_msgs::*;
use serde::ser::{self, Serialize};

/// One field of a `.msg` file: (name, type) with the type as written (`uint8[100]`, `float32[]`).
fn parse_msg(text: &str) -> Result<Vec<(String, String)>, String> {
    let mut fields = Vec::new();
    for (lineno, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let mut parts = line.split_whitespace();
        let (Some(ty), Some(name)) = (parts.next(), parts.next()) else {
            return Err(format!("line {}: `{raw}` is not `TYPE NAME`", lineno + 1));
        };
        if name.contains('=') {
            continue; // a constant, e.g. `uint8 NO_SUBGOAL=255`: not part of the layout
        }
        fields.push((name.to_string(), ty.to_string()));
    }
    Ok(fields)
}

/// A serde serializer that records the ROS type of each struct field instead of bytes.
struct Reflect;

#[derive(Debug)]
struct ReflectError(String);
impl std::fmt::Display for ReflectError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for ReflectError {}
impl ser::Error for ReflectError {
    fn custom<T: std::fmt::Display>(msg: T) -> Self {
        ReflectError(msg.to_string())
    }
}

type R<T> = Result<T, ReflectError>;

fn unsupported<T>(what: &str) -> R<T> {
    Err(ReflectError(format!("{what} has no ROS 2 .msg equivalent")))
}

/// Collects a sequence's or tuple's element type.
struct Elements {
    elem: Option<String>,
    count: usize,
    fixed: Option<usize>,
}
impl Elements {
    fn push<T: ?Sized + Serialize>(&mut self, value: &T) -> R<()> {
        let ty = value.serialize(Reflect)?;
        if let Some(prev) = &self.elem {
            if *prev != ty {
                return Err(ReflectError(format!("mixed element types {prev} and {ty}")));
            }
        }
        self.elem = Some(ty);
        self.count += 1;
        Ok(())
    }
    fn finish(self) -> R<String> {
        let elem = self
            .elem
            .ok_or_else(|| ReflectError("empty sequence: give the sample an element".into()))?;
        Ok(match self.fixed {
            Some(n) => format!("{elem}[{n}]"),
            None => format!("{elem}[]"),
        })
    }
}
impl ser::SerializeSeq for Elements {
    type Ok = String;
    type Error = ReflectError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> R<()> {
        self.push(value)
    }
    fn end(self) -> R<String> {
        self.finish()
    }
}
impl ser::SerializeTuple for Elements {
    type Ok = String;
    type Error = ReflectError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> R<()> {
        self.push(value)
    }
    fn end(self) -> R<String> {
        if Some(self.count) != self.fixed {
            return Err(ReflectError(
                "tuple length differs from its declared size".into(),
            ));
        }
        self.finish()
    }
}

/// Collects a struct's fields; the struct itself reads as `{name:type,...}`.
struct Fields(Vec<(String, String)>);
impl ser::SerializeStruct for Fields {
    type Ok = String;
    type Error = ReflectError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, key: &'static str, value: &T) -> R<()> {
        self.0.push((key.to_string(), value.serialize(Reflect)?));
        Ok(())
    }
    fn end(self) -> R<String> {
        Ok(serde_json::to_string(&self.0).expect("pairs of strings serialise"))
    }
}

impl ser::Serializer for Reflect {
    type Ok = String;
    type Error = ReflectError;
    type SerializeSeq = Elements;
    type SerializeTuple = Elements;
    type SerializeTupleStruct = ser::Impossible<String, ReflectError>;
    type SerializeTupleVariant = ser::Impossible<String, ReflectError>;
    type SerializeMap = ser::Impossible<String, ReflectError>;
    type SerializeStruct = Fields;
    type SerializeStructVariant = ser::Impossible<String, ReflectError>;

    fn serialize_bool(self, _: bool) -> R<String> {
        Ok("bool".into())
    }
    fn serialize_i8(self, _: i8) -> R<String> {
        Ok("int8".into())
    }
    fn serialize_i16(self, _: i16) -> R<String> {
        Ok("int16".into())
    }
    fn serialize_i32(self, _: i32) -> R<String> {
        Ok("int32".into())
    }
    fn serialize_i64(self, _: i64) -> R<String> {
        Ok("int64".into())
    }
    fn serialize_u8(self, _: u8) -> R<String> {
        Ok("uint8".into())
    }
    fn serialize_u16(self, _: u16) -> R<String> {
        Ok("uint16".into())
    }
    fn serialize_u32(self, _: u32) -> R<String> {
        Ok("uint32".into())
    }
    fn serialize_u64(self, _: u64) -> R<String> {
        Ok("uint64".into())
    }
    fn serialize_f32(self, _: f32) -> R<String> {
        Ok("float32".into())
    }
    fn serialize_f64(self, _: f64) -> R<String> {
        Ok("float64".into())
    }
    fn serialize_char(self, _: char) -> R<String> {
        unsupported("char")
    }
    fn serialize_str(self, _: &str) -> R<String> {
        Ok("string".into())
    }
    fn serialize_bytes(self, _: &[u8]) -> R<String> {
        Ok("uint8[]".into())
    }
    fn serialize_none(self) -> R<String> {
        unsupported("Option")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> R<String> {
        unsupported("Option")
    }
    fn serialize_unit(self) -> R<String> {
        unsupported("()")
    }
    fn serialize_unit_struct(self, _: &'static str) -> R<String> {
        unsupported("a unit struct")
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, _: &'static str) -> R<String> {
        unsupported("an enum")
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        value: &T,
    ) -> R<String> {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> R<String> {
        unsupported("an enum")
    }
    fn serialize_seq(self, _: Option<usize>) -> R<Elements> {
        Ok(Elements {
            elem: None,
            count: 0,
            fixed: None,
        })
    }
    fn serialize_tuple(self, len: usize) -> R<Elements> {
        Ok(Elements {
            elem: None,
            count: 0,
            fixed: Some(len),
        })
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> R<Self::SerializeTupleStruct> {
        unsupported("a tuple struct")
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> R<Self::SerializeTupleVariant> {
        unsupported("an enum")
    }
    fn serialize_map(self, _: Option<usize>) -> R<Self::SerializeMap> {
        unsupported("a map")
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> R<Fields> {
        Ok(Fields(Vec::new()))
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> R<Self::SerializeStructVariant> {
        unsupported("an enum")
    }
}

fn struct_fields<M: RosMessage>(sample: &M) -> Vec<(String, String)> {
    let json = sample
        .serialize(Reflect)
        .unwrap_or_else(|e| panic!("{}: {e}", M::NAME));
    serde_json::from_str(&json).expect("Fields::end writes JSON pairs")
}

/// Samples with one element in every sequence, so element types can be read off.
fn samples() -> BTreeMap<&'static str, Vec<(String, String)>> {
    let mut out = BTreeMap::new();
    out.insert(
        GridState::NAME,
        struct_fields(&GridState {
            agent_rows: vec![0],
            agent_cols: vec![0],
            agent_dirs: vec![0],
            agent_loads: vec![0],
            ..Default::default()
        }),
    );
    out.insert(
        Observation::NAME,
        struct_fields(&Observation {
            obs: vec![0.0],
            ..Default::default()
        }),
    );
    out.insert(Action::NAME, struct_fields(&Action::default()));
    out.insert(
        SubgoalStatus::NAME,
        struct_fields(&SubgoalStatus::default()),
    );
    out.insert(
        SubgoalCommand::NAME,
        struct_fields(&SubgoalCommand::default()),
    );
    out.insert(
        EpisodeStats::NAME,
        struct_fields(&EpisodeStats {
            agent_returns: vec![0.0],
            action_timeouts: vec![0],
            step_latency_us: vec![0.0],
            ..Default::default()
        }),
    );
    out.insert(
        JointGoalValue::NAME,
        struct_fields(&JointGoalValue {
            subgoals: vec![0],
            agent_q: vec![0.0],
            ..Default::default()
        }),
    );
    out
}

#[test]
fn structs_match_msg_files() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("msg");
    let samples = samples();
    let mut files: Vec<String> = std::fs::read_dir(&dir)
        .expect("msg/ exists")
        .map(|e| {
            e.expect("readable dir entry")
                .file_name()
                .into_string()
                .expect("utf-8 name")
        })
        .filter(|n| n.ends_with(".msg"))
        .collect();
    files.sort();
    assert_eq!(
        files.len(),
        samples.len(),
        "one struct per .msg file: {files:?}"
    );
    for file in &files {
        let name = file.trim_end_matches(".msg");
        let text = std::fs::read_to_string(dir.join(file)).expect("readable .msg");
        let expected = parse_msg(&text).unwrap_or_else(|e| panic!("{file}: {e}"));
        let got = samples
            .get(name)
            .unwrap_or_else(|| panic!("no Rust struct for {file}"));
        assert_eq!(got, &expected, "{name}: struct fields differ from {file}");
        // The embedded definition is the file itself.
        let embedded = DEFINITIONS
            .iter()
            .find(|(n, _)| *n == name)
            .unwrap_or_else(|| panic!("{name} missing from DEFINITIONS"));
        assert_eq!(embedded.1, text);
    }
}

#[test]
fn cmake_lists_every_msg_file() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cmake = std::fs::read_to_string(root.join("CMakeLists.txt")).expect("CMakeLists.txt");
    assert!(cmake.contains("rosidl_generate_interfaces"));
    for (name, _) in DEFINITIONS {
        assert!(
            cmake.contains(&format!("\"msg/{name}.msg\"")),
            "{name} not in CMakeLists.txt"
        );
    }
    let package = std::fs::read_to_string(root.join("package.xml")).expect("package.xml");
    assert!(package.contains("<name>gmah_msgs</name>"));
    assert!(package.contains("rosidl_interface_packages"));
}

#[test]
fn parser_rejects_garbage_and_skips_constants() {
    assert!(parse_msg("uint8").is_err());
    let fields = parse_msg("uint8 A=1 # constant\nuint32 x # comment\n\nfloat32[] y\n")
        .expect("valid msg text");
    assert_eq!(
        fields,
        vec![
            ("x".to_string(), "uint32".to_string()),
            ("y".to_string(), "float32[]".to_string())
        ]
    );
}

// CDR (little-endian, as RustDDS writes it) byte layouts computed by hand from the XCDR1 rules:
// primitives aligned to their size, sequences a u32 length then elements, arrays no length.
#[test]
fn cdr_layout_matches_ros2() {
    type LE = byteorder::LittleEndian;
    let action = Action {
        episode: 1,
        step: 2,
        agent_id: 3,
        action: 4,
    };
    let bytes = cdr_encoding::to_vec::<_, LE>(&action).expect("serialise Action");
    assert_eq!(bytes, [1, 0, 0, 0, 2, 0, 0, 0, 3, 4]);

    let mut cells = [0u8; N_CELLS];
    cells[99] = 4;
    let state = GridState {
        episode: 7,
        step: 9,
        cells: Cells(cells),
        agent_rows: vec![1, 2, 3],
        agent_cols: vec![4, 5, 6],
        agent_dirs: vec![1, 1, 1],
        agent_loads: vec![0, 1, 2],
        trash_left: 10,
    };
    let bytes = cdr_encoding::to_vec::<_, LE>(&state).expect("serialise GridState");
    // 8 stamp + 100 cells (no length) -> 108; then 4 x (u32 length + 3 bytes, padded to 4): the
    // last sequence ends at 139, trash_left at 139 -> 140 bytes.
    assert_eq!(bytes.len(), 140);
    assert_eq!(
        bytes[107], 4,
        "the last cell, right before the first sequence length"
    );
    assert_eq!(&bytes[108..115], &[3, 0, 0, 0, 1, 2, 3]);
    assert_eq!(bytes[139], 10);
    let (back, _) = cdr_encoding::from_bytes::<GridState, LE>(&bytes).expect("deserialise");
    assert_eq!(back, state);

    let obs = Observation {
        episode: 1,
        step: 2,
        agent_id: 0,
        obs: vec![1.5; 58],
        reward: -0.01,
        achieved: 0b101,
        ..Default::default()
    };
    let bytes = cdr_encoding::to_vec::<_, LE>(&obs).expect("serialise Observation");
    let (back, _) = cdr_encoding::from_bytes::<Observation, LE>(&bytes).expect("deserialise");
    assert_eq!(back, obs);
    // A truncated payload is an error, never a panic.
    assert!(cdr_encoding::from_bytes::<Observation, LE>(&bytes[..20]).is_err());
}
