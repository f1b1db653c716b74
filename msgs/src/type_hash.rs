//! REP 2011 type hashes (`RIHS01_<sha256 hex>`) computed from `.msg` text, as rosidl computes
//! them at build time: the type description (fields with type ids and capacities, plus every
//! type referenced transitively, sorted by name) as rosidl's JSON (`json.dumps` with `", "` /
//! `": "` separators, default values left out), then SHA-256. ROS 2 peers (rmw_fastrtps since
//! Iron) read the hash from each endpoint's USER_DATA (`typehash=RIHS01_...;`) and show
//! `INVALID` without it.
//!
//! Constants and default values are not part of the hash (REP 2011); comments never are.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use sha2::{Digest as _, Sha256};

/// Why a type could not be hashed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TypeHashError {
    #[error("{type_name}: line {line}: {reason}")]
    Syntax {
        type_name: String,
        line: usize,
        reason: String,
    },
    #[error("{type_name} refers to {missing}, whose .msg definition was not given")]
    Missing { type_name: String, missing: String },
    #[error(
        "`{0}` is not a message or service type name (expected `pkg/msg/Type` or `pkg/srv/Type`)"
    )]
    BadName(String),
}

/// rosidl's `FieldType` ids (type_description_interfaces/msg/FieldType.msg).
mod type_id {
    pub const NESTED_TYPE: u8 = 1;
    pub const ARRAY_OFFSET: u8 = 48;
    pub const BOUNDED_SEQUENCE_OFFSET: u8 = 96;
    pub const UNBOUNDED_SEQUENCE_OFFSET: u8 = 144;
    pub const STRING: u8 = 17;
    pub const WSTRING: u8 = 18;
    pub const BOUNDED_STRING: u8 = 21;
    pub const BOUNDED_WSTRING: u8 = 22;

    pub fn primitive(name: &str) -> Option<u8> {
        Some(match name {
            "int8" => 2,
            "uint8" => 3,
            "int16" => 4,
            "uint16" => 5,
            "int32" => 6,
            "uint32" => 7,
            "int64" => 8,
            "uint64" => 9,
            "float32" => 10,
            "float64" => 11,
            // A .msg `char` is an alias of uint8 for rosidl (IDL's `char` would be 13).
            "char" => 3,
            "bool" => 15,
            "byte" => 16,
            _ => return None,
        })
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct FieldType {
    type_id: u8,
    capacity: u64,
    string_capacity: u64,
    nested_type_name: String,
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct Field {
    name: String,
    ty: FieldType,
}

/// `pkg/msg/Type` from `pkg/Type`, `Type` (same package) or `Header` (std_msgs' special case);
/// a full `pkg/srv/Type_Request` (the parts of a service) stays as it is.
fn qualify(reference: &str, package: &str) -> String {
    if reference.matches('/').count() == 2 {
        return reference.to_string();
    }
    match reference.split_once('/') {
        Some((pkg, ty)) => format!("{pkg}/msg/{ty}"),
        None if reference == "Header" => "std_msgs/msg/Header".to_string(),
        None => format!("{package}/msg/{reference}"),
    }
}

fn package_of(type_name: &str) -> Result<&str, TypeHashError> {
    let mut parts = type_name.split('/');
    match (parts.next(), parts.next(), parts.next(), parts.next()) {
        (Some(pkg), Some("msg" | "srv"), Some(ty), None) if !pkg.is_empty() && !ty.is_empty() => {
            Ok(pkg)
        }
        _ => Err(TypeHashError::BadName(type_name.to_string())),
    }
}

/// The fields of one `.msg` text (constants and comments dropped).
fn parse_fields(type_name: &str, text: &str) -> Result<Vec<Field>, TypeHashError> {
    let package = package_of(type_name)?;
    let syntax = |line: usize, reason: String| TypeHashError::Syntax {
        type_name: type_name.to_string(),
        line,
        reason,
    };
    let mut fields = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let (ty, rest) = line
            .split_once(char::is_whitespace)
            .ok_or_else(|| syntax(i + 1, format!("`{raw}` is not `TYPE NAME`")))?;
        let rest = rest.trim();
        if rest.contains('=') {
            continue; // a constant: not part of the type description
        }
        let name = rest.split_whitespace().next().unwrap_or(rest).to_string(); // default value dropped
        if name.is_empty() {
            return Err(syntax(i + 1, format!("`{raw}` has no field name")));
        }
        let ty = parse_type(ty, package).map_err(|reason| syntax(i + 1, reason))?;
        fields.push(Field { name, ty });
    }
    if fields.is_empty() {
        // rosidl gives an empty message one placeholder member (its C/C++ structs need one).
        fields.push(Field {
            name: "structure_needs_at_least_one_member".to_string(),
            ty: FieldType {
                type_id: 3,
                capacity: 0,
                string_capacity: 0,
                nested_type_name: String::new(),
            },
        });
    }
    Ok(fields)
}

/// `uint8`, `uint8[100]`, `float32[]`, `int32[<=5]`, `string<=10`, `geometry_msgs/Pose[]`.
fn parse_type(text: &str, package: &str) -> Result<FieldType, String> {
    let number = |s: &str| {
        s.parse::<u64>()
            .map_err(|_| format!("`{s}` in `{text}` is not a size"))
    };
    let (base, offset, capacity) = match text.split_once('[') {
        None => (text, 0, 0),
        Some((base, bracket)) => {
            let inner = bracket
                .strip_suffix(']')
                .ok_or_else(|| format!("`{text}`: unclosed `[`"))?;
            if inner.is_empty() {
                (base, type_id::UNBOUNDED_SEQUENCE_OFFSET, 0)
            } else if let Some(bound) = inner.strip_prefix("<=") {
                (base, type_id::BOUNDED_SEQUENCE_OFFSET, number(bound)?)
            } else {
                (base, type_id::ARRAY_OFFSET, number(inner)?)
            }
        }
    };
    let (base_id, string_capacity, nested) = if let Some(id) = type_id::primitive(base) {
        (id, 0, String::new())
    } else if base == "string" {
        (type_id::STRING, 0, String::new())
    } else if base == "wstring" {
        (type_id::WSTRING, 0, String::new())
    } else if let Some(bound) = base.strip_prefix("string<=") {
        (type_id::BOUNDED_STRING, number(bound)?, String::new())
    } else if let Some(bound) = base.strip_prefix("wstring<=") {
        (type_id::BOUNDED_WSTRING, number(bound)?, String::new())
    } else if base
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/')
        && base.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
    {
        (type_id::NESTED_TYPE, 0, qualify(base, package))
    } else {
        return Err(format!("`{base}` is not a field type"));
    };
    Ok(FieldType {
        type_id: base_id + offset,
        capacity,
        string_capacity,
        nested_type_name: nested,
    })
}

fn write_description(out: &mut String, type_name: &str, fields: &[Field]) {
    // Python's json.dumps(separators=(", ", ": ")) of rosidl's dict, key order as rosidl has it.
    let _ = write!(out, "{{\"type_name\": \"{type_name}\", \"fields\": [");
    for (i, f) in fields.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        let _ = write!(
            out,
            "{{\"name\": \"{}\", \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": {}, \"nested_type_name\": \"{}\"}}}}",
            f.name, f.ty.type_id, f.ty.capacity, f.ty.string_capacity, f.ty.nested_type_name
        );
    }
    out.push_str("]}");
}

/// The RIHS01 hash of `type_name` (`pkg/msg/Type`), whose `.msg` text and that of every type it
/// refers to (transitively) `definition` gives by full name.
pub fn rihs01<'a>(
    type_name: &str,
    definition: impl Fn(&str) -> Option<&'a str>,
) -> Result<String, TypeHashError> {
    let text = definition(type_name).ok_or_else(|| TypeHashError::Missing {
        type_name: type_name.to_string(),
        missing: type_name.to_string(),
    })?;
    let main = parse_fields(type_name, text)?;
    // Every referenced type once, sorted by name (rosidl sorts the referenced descriptions).
    let mut referenced: BTreeMap<String, Vec<Field>> = BTreeMap::new();
    let mut todo: Vec<(String, String)> = main
        .iter()
        .filter(|f| !f.ty.nested_type_name.is_empty())
        .map(|f| (type_name.to_string(), f.ty.nested_type_name.clone()))
        .collect();
    while let Some((from, name)) = todo.pop() {
        if referenced.contains_key(&name) {
            continue;
        }
        let text = definition(&name).ok_or_else(|| TypeHashError::Missing {
            type_name: from.clone(),
            missing: name.clone(),
        })?;
        let fields = parse_fields(&name, text)?;
        todo.extend(
            fields
                .iter()
                .filter(|f| !f.ty.nested_type_name.is_empty())
                .map(|f| (name.clone(), f.ty.nested_type_name.clone())),
        );
        referenced.insert(name, fields);
    }
    let mut json = String::from("{\"type_description\": ");
    write_description(&mut json, type_name, &main);
    json.push_str(", \"referenced_type_descriptions\": [");
    for (i, (name, fields)) in referenced.iter().enumerate() {
        if i > 0 {
            json.push_str(", ");
        }
        write_description(&mut json, name, fields);
    }
    json.push_str("]}");
    let digest = Sha256::digest(json.as_bytes());
    let mut hash = String::from("RIHS01_");
    for byte in digest {
        let _ = write!(hash, "{byte:02x}");
    }
    Ok(hash)
}

/// The RIHS01 hash of one message of this package (`gmah_msgs` types refer to no other type).
pub fn gmah_type_hash(name: &str) -> Result<String, TypeHashError> {
    let full = format!("{}/msg/{name}", crate::PACKAGE);
    rihs01(&full, |wanted| {
        crate::DEFINITIONS
            .iter()
            .find(|(n, _)| format!("{}/msg/{n}", crate::PACKAGE) == wanted)
            .map(|(_, text)| *text)
    })
}

/// The `.msg`-like definitions rosidl gives a service `pkg/srv/X` with text `srv` (request,
/// `---`, response): `X` itself (request, response and event message), `X_Request`,
/// `X_Response` and `X_Event` (REP 2011 hashes a service as this type).
pub fn service_parts(service: &str, srv: &str) -> Vec<(String, String)> {
    let (request, response) = match srv.lines().position(|l| l.trim() == "---") {
        Some(i) => {
            let lines: Vec<&str> = srv.lines().collect();
            (lines[..i].join("\n"), lines[i + 1..].join("\n"))
        }
        None => (srv.to_string(), String::new()),
    };
    vec![
        (
            service.to_string(),
            format!(
                "{service}_Request request_message\n{service}_Response response_message\n{service}_Event event_message\n"
            ),
        ),
        (format!("{service}_Request"), request),
        (format!("{service}_Response"), response),
        (
            format!("{service}_Event"),
            format!(
                "service_msgs/ServiceEventInfo info\n{service}_Request[<=1] request\n{service}_Response[<=1] response\n"
            ),
        ),
    ]
}

/// The USER_DATA value ROS 2 endpoints carry (rmw_dds_common's encoding).
pub fn user_data(hash: &str) -> String {
    format!("typehash={hash};")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_types_get_rosidl_ids() {
        let t = |s| parse_type(s, "p").expect("valid type");
        assert_eq!(
            (t("uint8[100]").type_id, t("uint8[100]").capacity),
            (51, 100)
        );
        assert_eq!(t("float32[]").type_id, 154);
        assert_eq!(t("uint32[]").type_id, 151);
        assert_eq!(
            (t("int32[<=5]").type_id, t("int32[<=5]").capacity),
            (102, 5)
        );
        let s = t("string<=10[3]");
        assert_eq!((s.type_id, s.capacity, s.string_capacity), (69, 3, 10));
        assert_eq!(t("Header").nested_type_name, "std_msgs/msg/Header");
        assert_eq!(t("Other").nested_type_name, "p/msg/Other");
        assert_eq!(t("geometry_msgs/Pose[]").type_id, 145);
        assert!(parse_type("uint8[x]", "p").is_err());
        assert!(parse_type("9bad", "p").is_err());
    }

    #[test]
    fn constants_comments_and_defaults_are_not_fields() {
        let f = parse_fields(
            "p/msg/T",
            "# c\nuint8 A=1\nuint8 B = 2\nfloat64 w 1.0 # default\nuint8 x\n",
        )
        .expect("valid");
        let names: Vec<_> = f.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["w", "x"]);
    }

    #[test]
    fn missing_references_and_bad_names_are_errors() {
        let defs = |n: &str| (n == "p/msg/A").then_some("p/B b\n");
        assert_eq!(
            rihs01("p/msg/A", defs),
            Err(TypeHashError::Missing {
                type_name: "p/msg/A".into(),
                missing: "p/msg/B".into()
            })
        );
        assert!(matches!(
            rihs01("p/A", |_| Some("uint8 x")),
            Err(TypeHashError::BadName(_))
        ));
    }

    /// rosidl's hash of `SubgoalCommand`, read from the `share/gmah_msgs/msg/SubgoalCommand.json`
    /// that the Kilted wheels wrote when they built `msgs/` (tests/ros2_type_hashes.rs checks all
    /// of them against a fresh build).
    #[test]
    fn a_hash_rosidl_computed() {
        assert_eq!(
            gmah_type_hash("SubgoalCommand").expect("hash"),
            "RIHS01_33c8087bd98685cbf079932dc1870a4f98f30c16473a40268393bff467d6488b"
        );
    }
}
