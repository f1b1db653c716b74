//! Fuzz-style tests (proptest) of every file parser in msgs/env_sim/nodes (issue 17): launch
//! YAML and XML, params files, Trash-Grid and DoorKey layouts, action files, MCAP files and the
//! tap's part files. Inputs are valid files with random damage (flipped bytes, extreme lengths
//! written over fields, cuts, edited text) and plain random input. Every parser must return
//! (Ok or an error), never panic or abort, and never ask for a large allocation: a counting
//! allocator records the largest request, and the binaries run under a 1 GiB address-space
//! limit (`prlimit --as`).

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

use gmah_env::doorkey::{DoorKeyConfig, DoorKeyLayout};
use gmah_env::trash_grid::{TrashGridConfig, TrashLayout};
use gmah_nodes::launch::{parse_xml, parse_yaml};
use gmah_nodes::mcap_scan::{read_messages, scan};
use gmah_nodes::params::Params;
use gmah_nodes::tap::{TapReader, TapWriter};
use proptest::prelude::*;

/// Passes every request to the system allocator, remembering the largest one.
struct Counting;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is forwarded unchanged to `System`; the counter has no effect on memory.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        System.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// No parse may ask for more than this at once: the inputs are a few hundred KiB at most.
const LIMIT: usize = 64 << 20;

fn assert_bounded(what: &str) {
    let largest = LARGEST.load(Ordering::Relaxed);
    assert!(
        largest < LIMIT,
        "{what}: an allocation of {largest} bytes (limit {LIMIT})"
    );
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(path: &str) -> String {
    std::fs::read_to_string(repo().join(path)).expect("a committed file")
}

/// Text damage: replace, insert or delete characters at the given positions.
fn damage_text(text: &str, edits: &[(usize, u8, char)]) -> String {
    let mut chars: Vec<char> = text.chars().collect();
    for &(at, kind, c) in edits {
        if chars.is_empty() {
            chars.push(c);
            continue;
        }
        let at = at % chars.len();
        match kind % 3 {
            0 => chars[at] = c,
            1 => chars.insert(at, c),
            _ => {
                chars.remove(at);
            }
        }
    }
    chars.into_iter().collect()
}

/// Characters that matter to YAML, JSON and XML, plus digits, letters and one non-ASCII.
fn syntax_char() -> impl Strategy<Value = char> {
    prop_oneof![
        prop::sample::select(vec![
            ':', '-', '[', ']', '{', '}', '<', '>', '/', '"', '\'', '$', '(', ')', ',', '\n', ' ',
            '#', '&', '*', '!', '|', '=', '9', 'e', '.', 'é',
        ]),
        any::<char>(),
    ]
}

fn edits() -> impl Strategy<Value = Vec<(usize, u8, char)>> {
    prop::collection::vec((any::<usize>(), any::<u8>(), syntax_char()), 1..12)
}

/// Byte damage: XOR bytes, or write an extreme little-endian u32/u64 over a field.
#[derive(Debug, Clone)]
enum Damage {
    Flip(usize, u8),
    U32(usize, u32),
    U64(usize, u64),
}

fn damage() -> impl Strategy<Value = Vec<Damage>> {
    let extreme32 = prop_oneof![
        Just(u32::MAX),
        Just(0x7fff_ffff),
        Just(0x8000_0000),
        any::<u32>()
    ];
    let extreme64 = prop_oneof![Just(u64::MAX), Just(1 << 32), Just(1 << 40), any::<u64>()];
    prop::collection::vec(
        prop_oneof![
            (any::<usize>(), 1..=255u8).prop_map(|(a, x)| Damage::Flip(a, x)),
            (any::<usize>(), extreme32).prop_map(|(a, v)| Damage::U32(a, v)),
            (any::<usize>(), extreme64).prop_map(|(a, v)| Damage::U64(a, v)),
        ],
        1..6,
    )
}

fn apply(bytes: &[u8], damage: &[Damage], cut: Option<usize>) -> Vec<u8> {
    let mut out = bytes.to_vec();
    for d in damage {
        let n = out.len();
        match *d {
            Damage::Flip(at, x) => out[at % n] ^= x,
            Damage::U32(at, v) => {
                let at = at % n.saturating_sub(4).max(1);
                out[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
            Damage::U64(at, v) => {
                let at = at % n.saturating_sub(8).max(1);
                out[at..at + 8].copy_from_slice(&v.to_le_bytes());
            }
        }
    }
    if let Some(cut) = cut {
        out.truncate(cut % (out.len() + 1));
    }
    out
}

/// A small valid MCAP file as `gmah-record` writes them: chunked, uncompressed, one schema,
/// three channels, 60 messages.
fn mcap_file() -> &'static [u8] {
    static FILE: OnceLock<Vec<u8>> = OnceLock::new();
    FILE.get_or_init(|| {
        let mut out = Cursor::new(Vec::new());
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .profile("ros2")
            .chunk_size(Some(2048))
            .create(&mut out)
            .expect("an MCAP writer");
        let schema = w
            .add_schema(
                "gmah_msgs/msg/Action",
                "ros2msg",
                b"uint8 agent_id\nuint8 action\n",
            )
            .expect("schema");
        let channels: Vec<u16> = (0..3)
            .map(|i| {
                let mut meta = std::collections::BTreeMap::new();
                meta.insert(
                    "offered_qos_profiles".to_string(),
                    "- history: 3".to_string(),
                );
                w.add_channel(schema, &format!("/robot_{i}/action"), "cdr", &meta)
                    .expect("channel")
            })
            .collect();
        for k in 0..60u32 {
            let header = mcap::records::MessageHeader {
                channel_id: channels[(k % 3) as usize],
                sequence: k,
                log_time: u64::from(k) * 1_000_000,
                publish_time: u64::from(k) * 1_000_000,
            };
            w.write_to_known_channel(&header, &[0, 1, 0, 0, (k % 3) as u8, (k % 6) as u8])
                .expect("message");
        }
        w.finish().expect("finish");
        drop(w);
        out.into_inner()
    })
}

/// A small valid tap part file.
fn tap_file() -> &'static [u8] {
    static FILE: OnceLock<Vec<u8>> = OnceLock::new();
    FILE.get_or_init(|| {
        let mut out = Vec::new();
        {
            let mut w = TapWriter::new(&mut out).expect("a tap writer");
            for k in 0..40u64 {
                let topic = format!("/robot_{}/action", k % 3);
                w.record_bytes(&topic, "Action", k * 1000, &[0, 1, 0, 0, (k % 6) as u8])
                    .expect("record");
            }
            w.flush().expect("flush");
        }
        out
    })
}

fn read_tap(bytes: &[u8]) -> anyhow::Result<usize> {
    let mut reader = TapReader::new(bytes, "fuzz.tap")?;
    let mut n = 0;
    while reader.next_message()?.is_some() {
        n += 1;
    }
    Ok(n)
}

#[test]
fn the_valid_inputs_parse() {
    let (messages, truncated) = read_messages(mcap_file()).expect("a valid MCAP file");
    assert_eq!((messages.len(), truncated), (60, false));
    assert!(scan(mcap_file()).expect("sound").complete);
    assert_eq!(read_tap(tap_file()).expect("a valid part"), 40);
    let path = Path::new("launch_configs/default.yaml");
    parse_yaml(&read("launch_configs/default.yaml"), path).expect("default.yaml");
    parse_xml(
        &read("launch_configs/default.launch.xml"),
        Path::new("launch_configs/default.launch.xml"),
    )
    .expect("default.launch.xml");
    assert_bounded("the valid inputs");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn mcap_files_with_damage_are_read_or_refused(d in damage(), cut in prop::option::of(any::<usize>())) {
        let bytes = apply(mcap_file(), &d, cut);
        match read_messages(&bytes) {
            Ok((messages, _)) => prop_assert!(messages.len() <= 60 || cut.is_none()),
            Err(e) => {
                let text = format!("{e:#}");
                prop_assert!(!text.is_empty());
            }
        }
        assert_bounded("an MCAP file");
    }

    #[test]
    fn random_bytes_after_the_mcap_magic_are_refused_or_read(tail in prop::collection::vec(any::<u8>(), 0..512)) {
        let mut bytes = gmah_nodes::mcap_scan::MAGIC.to_vec();
        bytes.extend(tail);
        let _ = read_messages(&bytes);
        assert_bounded("random MCAP bytes");
    }

    #[test]
    fn tap_parts_with_damage_are_read_or_refused(d in damage(), cut in prop::option::of(any::<usize>())) {
        let bytes = apply(tap_file(), &d, cut);
        let _ = read_tap(&bytes);
        assert_bounded("a tap part file");
    }

    #[test]
    fn launch_yaml_with_damage_is_read_or_refused(e in edits()) {
        let text = damage_text(&read("launch_configs/default.yaml"), &e);
        if let Ok(file) = parse_yaml(&text, Path::new("launch_configs/fuzz.yaml")) {
            let _ = file.resolve(&Default::default());
        }
        assert_bounded("a launch YAML file");
    }

    #[test]
    fn launch_xml_with_damage_is_read_or_refused(e in edits()) {
        let text = damage_text(&read("launch_configs/default.launch.xml"), &e);
        if let Ok(file) = parse_xml(&text, Path::new("launch_configs/fuzz.launch.xml")) {
            let _ = file.resolve(&Default::default());
        }
        assert_bounded("a launch XML file");
    }

    #[test]
    fn random_text_is_no_launch_file(text in "\\PC{0,300}") {
        let _ = parse_yaml(&text, Path::new("x.yaml"));
        let _ = parse_xml(&text, Path::new("x.launch.xml"));
        assert_bounded("random launch text");
    }

    #[test]
    fn params_files_with_damage_are_read_or_refused(e in edits()) {
        let text = damage_text(&read("launch_configs/params/default.yaml"), &e);
        let mut params = Params::default();
        if params.load_str(&text, Path::new("fuzz.yaml"), "/robot_0/robot").is_ok() {
            let _ = params.get::<f64>("subgoal_timeout_ms");
            let _ = params.get::<Vec<String>>("network_interfaces");
        }
        assert_bounded("a params file");
    }

    #[test]
    fn layouts_with_damage_are_read_or_refused(seed in 0u64..50, e in edits()) {
        let config = TrashGridConfig::default();
        let valid = TrashLayout::generate(seed, &config).expect("a seeded layout").to_json();
        let _ = TrashLayout::from_json(&damage_text(&valid, &e), &config);
        let dk = DoorKeyConfig::default();
        let valid = serde_json::to_string(&DoorKeyLayout::generate(seed, &dk).expect("a seeded layout"))
            .expect("JSON");
        if let Ok(layout) = serde_json::from_str::<DoorKeyLayout>(&damage_text(&valid, &e)) {
            let _ = layout.validate(&dk);
        }
        assert_bounded("a layout");
    }
}

/// The binaries next to this test (`target/release`), built by `cargo build --workspace --bins`.
fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let path = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test runs from target/<profile>/deps")
        .join(name);
    assert!(
        path.is_file(),
        "{} is missing: build the binaries first (`cargo build --release --workspace --bins`)",
        path.display()
    );
    path
}

/// Runs a binary under a 1 GiB address-space limit; a panic (101) or a signal (an abort on a
/// failed allocation) fails the case.
fn run_limited(exe: &Path, args: &[&str]) -> Result<i32, TestCaseError> {
    let out = Command::new("prlimit")
        .arg(format!("--as={}", 1u64 << 30))
        .arg("--")
        .arg(exe)
        .args(args)
        .output()
        .map_err(|e| TestCaseError::fail(format!("prlimit runs: {e}")))?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    match out.status.code() {
        Some(code) if code != 101 && !stderr.contains("panicked") => Ok(code),
        _ => Err(TestCaseError::fail(format!(
            "{} {args:?}: {} {stderr}",
            exe.display(),
            out.status
        ))),
    }
}

fn scratch() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gmah-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Action files (parsed in the gmah-env binary) with damage, replayed and rendered.
    #[test]
    fn action_files_with_damage_are_replayed_or_refused(e in edits(), id in any::<u32>()) {
        let valid = serde_json::to_string(&vec![[1u8, 2, 0]; 20]).expect("JSON");
        let path = scratch().join(format!("actions-{id}.json"));
        std::fs::write(&path, damage_text(&valid, &e)).expect("write");
        let p = path.to_str().expect("utf-8");
        let code = run_limited(&bin("gmah-env"), &["trash", "replay", "--seed", "1", "--actions", p])?;
        prop_assert!(code == 0 || code == 1, "exit {code}");
        let dk = serde_json::to_string(&vec![2u8; 20]).expect("JSON");
        std::fs::write(&path, damage_text(&dk, &e)).expect("write");
        let code = run_limited(&bin("gmah-env"), &["doorkey", "replay", "--seed", "1", "--actions", p])?;
        prop_assert!(code == 0 || code == 1, "exit {code}");
        let _ = std::fs::remove_file(&path);
    }

    /// `gmah-record info` on damaged MCAP files: read or refused with exit 1, never more.
    #[test]
    fn gmah_record_info_reads_or_refuses_damaged_files(d in damage(), cut in prop::option::of(any::<usize>()), id in any::<u32>()) {
        let path = scratch().join(format!("bag-{id}.mcap"));
        std::fs::write(&path, apply(mcap_file(), &d, cut)).expect("write");
        let code = run_limited(&bin("gmah-record"), &["info", path.to_str().expect("utf-8"), "--json"])?;
        prop_assert!(code == 0 || code == 1, "exit {code}");
        let _ = std::fs::remove_file(&path);
    }
}
