//! The ROS 2 types our endpoints use besides `gmah_msgs`, as their `.msg` definitions (copied
//! from ROS 2 Kilted's packages into `nodes/ros_msgs/`, Apache-2.0 like ROS 2), and the REP 2011
//! type hash of every type our nodes put on the wire, registered as endpoint USER_DATA
//! (`typehash=RIHS01_...;`) so ROS 2 peers see a valid hash on each of our readers and writers.
//!
//! The definitions also give recordings their `ros2msg` schemas (a type and its dependencies).

use std::collections::BTreeMap;
use std::sync::OnceLock;

use gmah_msgs::type_hash::{rihs01, user_data};

macro_rules! defs {
    ($($pkg:literal / $name:literal),* $(,)?) => {
        &[$((concat!($pkg, "/msg/", $name), include_str!(concat!("../ros_msgs/", $pkg, "/msg/", $name, ".msg")))),*]
    };
}

/// `pkg/msg/Type` -> `.msg` text of every standard type we use or that one of them refers to.
pub const STANDARD: &[(&str, &str)] = defs![
    "builtin_interfaces" / "Time",
    "builtin_interfaces" / "Duration",
    "std_msgs" / "Header",
    "std_msgs" / "ColorRGBA",
    "geometry_msgs" / "Point",
    "geometry_msgs" / "Pose",
    "geometry_msgs" / "PoseArray",
    "geometry_msgs" / "Quaternion",
    "geometry_msgs" / "Vector3",
    "nav_msgs" / "MapMetaData",
    "nav_msgs" / "OccupancyGrid",
    "sensor_msgs" / "CompressedImage",
    "visualization_msgs" / "Marker",
    "visualization_msgs" / "MarkerArray",
    "visualization_msgs" / "MeshFile",
    "visualization_msgs" / "UVCoordinate",
    "rcl_interfaces" / "Log",
    "rcl_interfaces" / "Parameter",
    "rcl_interfaces" / "ParameterEvent",
    "rcl_interfaces" / "ParameterValue",
    "rmw_dds_common" / "Gid",
    "rmw_dds_common" / "NodeEntitiesInfo",
    "rmw_dds_common" / "ParticipantEntitiesInfo",
    "rcl_interfaces" / "ParameterDescriptor",
    "rcl_interfaces" / "FloatingPointRange",
    "rcl_interfaces" / "IntegerRange",
    "rcl_interfaces" / "ListParametersResult",
    "rcl_interfaces" / "SetParametersResult",
    "service_msgs" / "ServiceEventInfo",
];

/// The parameter services every node offers (`crate::param_server`), as `.srv` text.
pub const SERVICES: &[(&str, &str)] = &[
    (
        "rcl_interfaces/srv/ListParameters",
        include_str!("../ros_msgs/rcl_interfaces/srv/ListParameters.srv"),
    ),
    (
        "rcl_interfaces/srv/GetParameters",
        include_str!("../ros_msgs/rcl_interfaces/srv/GetParameters.srv"),
    ),
    (
        "rcl_interfaces/srv/GetParameterTypes",
        include_str!("../ros_msgs/rcl_interfaces/srv/GetParameterTypes.srv"),
    ),
    (
        "rcl_interfaces/srv/DescribeParameters",
        include_str!("../ros_msgs/rcl_interfaces/srv/DescribeParameters.srv"),
    ),
    (
        "rcl_interfaces/srv/SetParameters",
        include_str!("../ros_msgs/rcl_interfaces/srv/SetParameters.srv"),
    ),
    (
        "rcl_interfaces/srv/SetParametersAtomically",
        include_str!("../ros_msgs/rcl_interfaces/srv/SetParametersAtomically.srv"),
    ),
];

/// The definitions of the services' parts (`X`, `X_Request`, `X_Response`, `X_Event`).
fn service_definitions() -> &'static BTreeMap<String, String> {
    static PARTS: OnceLock<BTreeMap<String, String>> = OnceLock::new();
    PARTS.get_or_init(|| {
        SERVICES
            .iter()
            .flat_map(|(name, srv)| gmah_msgs::type_hash::service_parts(name, srv))
            .collect()
    })
}

/// The `.msg` text of `pkg/msg/Type`, from `gmah_msgs` or the standard types above.
pub fn definition(ros_type: &str) -> Option<&'static str> {
    if let Some(name) = ros_type.strip_prefix("gmah_msgs/msg/") {
        return gmah_msgs::DEFINITIONS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, text)| *text);
    }
    if let Some(text) = service_definitions().get(ros_type) {
        return Some(text.as_str());
    }
    STANDARD
        .iter()
        .find(|(n, _)| *n == ros_type)
        .map(|(_, text)| *text)
}

/// `pkg/msg/Type` -> `pkg::msg::dds_::Type_` (the DDS type name ROS 2 uses).
pub fn dds_type_name(ros_type: &str) -> String {
    let mut parts = ros_type.split('/');
    let pkg = parts.next().unwrap_or_default();
    let kind = parts.next().unwrap_or_default();
    let name = parts.next().unwrap_or_default();
    format!("{pkg}::{kind}::dds_::{name}_")
}

/// Every message type our nodes publish or subscribe: the seven of `gmah_msgs`, the
/// visualization topics, /rosout, /parameter_events and ros_discovery_info.
pub fn wire_types() -> Vec<String> {
    let mut types: Vec<String> = gmah_msgs::DEFINITIONS
        .iter()
        .map(|(n, _)| format!("gmah_msgs/msg/{n}"))
        .collect();
    types.extend(
        [
            "nav_msgs/msg/OccupancyGrid",
            "visualization_msgs/msg/MarkerArray",
            "geometry_msgs/msg/PoseArray",
            "rcl_interfaces/msg/Log",
            "rcl_interfaces/msg/ParameterEvent",
            "rmw_dds_common/msg/ParticipantEntitiesInfo",
        ]
        .map(String::from),
    );
    types
}

/// `pkg/srv/X` -> RIHS01 hash of the parameter services: ROS 2 puts the service's hash on its
/// request and reply endpoints.
pub fn service_hashes() -> &'static BTreeMap<String, String> {
    static HASHES: OnceLock<BTreeMap<String, String>> = OnceLock::new();
    HASHES.get_or_init(|| {
        SERVICES
            .iter()
            .filter_map(|(name, _)| match rihs01(name, definition) {
                Ok(hash) => Some((name.to_string(), hash)),
                Err(e) => {
                    log::error!("no type hash for {name}: {e}");
                    None
                }
            })
            .collect()
    })
}

/// `pkg/msg/Type` -> RIHS01 hash, for [`wire_types`].
pub fn type_hashes() -> &'static BTreeMap<String, String> {
    static HASHES: OnceLock<BTreeMap<String, String>> = OnceLock::new();
    HASHES.get_or_init(|| {
        wire_types()
            .into_iter()
            .filter_map(|t| match rihs01(&t, definition) {
                Ok(hash) => Some((t, hash)),
                // The definitions are compiled in and the tests below hash every one, so this
                // is a bug here; the endpoints of `t` then go without a hash (ROS 2: INVALID).
                Err(e) => {
                    log::error!("no type hash for {t}: {e}");
                    None
                }
            })
            .collect()
    })
}

/// Registers the USER_DATA of every wire type with RustDDS (vendor/rustdds's patch), before
/// the first endpoint exists. Idempotent.
pub fn register_type_hashes() {
    static DONE: OnceLock<()> = OnceLock::new();
    DONE.get_or_init(|| {
        for (ros_type, hash) in type_hashes() {
            ros2_client::dds::rustdds::discovery::set_endpoint_user_data(
                &dds_type_name(ros_type),
                user_data(hash).into_bytes(),
            );
        }
        for (service, hash) in service_hashes() {
            for part in ["Request", "Response"] {
                ros2_client::dds::rustdds::discovery::set_endpoint_user_data(
                    &format!("{}_{part}_", dds_type_name(service).trim_end_matches('_')),
                    user_data(hash).into_bytes(),
                );
            }
        }
    });
}

/// An MCAP `ros2msg` schema: the type's `.msg` text, then each type it refers to (transitively)
/// after a `====` line and `MSG: pkg/Type`, as rosbag2 writes them.
pub fn ros2msg_schema(ros_type: &str) -> Option<String> {
    let mut out = definition(ros_type)?.to_string();
    let mut seen = std::collections::BTreeSet::new();
    let mut todo = referenced(ros_type);
    while let Some(t) = todo.pop() {
        if !seen.insert(t.clone()) {
            continue;
        }
        let text = definition(&t)?;
        out.push_str(
            "\n================================================================================\n",
        );
        out.push_str(&format!("MSG: {}\n", t.replace("/msg/", "/")));
        out.push_str(text);
        todo.extend(referenced(&t));
    }
    Some(out)
}

/// The nested types a definition names, as `pkg/msg/Type`.
fn referenced(ros_type: &str) -> Vec<String> {
    let pkg = ros_type.split('/').next().unwrap_or_default();
    let Some(text) = definition(ros_type) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        let Some((ty, rest)) = line.split_once(char::is_whitespace) else {
            continue;
        };
        if rest.contains('=') {
            continue;
        }
        let base = ty.split('[').next().unwrap_or(ty);
        if base.starts_with(|c: char| c.is_ascii_uppercase()) || base.contains('/') {
            out.push(match base.split_once('/') {
                Some((p, t)) => format!("{p}/msg/{t}"),
                None if base == "Header" => "std_msgs/msg/Header".to_string(),
                None => format!("{pkg}/msg/{base}"),
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_wire_type_hashes() {
        let hashes = type_hashes();
        assert_eq!(hashes.len(), 13);
        for (t, h) in hashes {
            assert!(h.starts_with("RIHS01_") && h.len() == 7 + 64, "{t}: {h}");
        }
    }

    /// rosidl's hashes from the Kilted wheels' `share/<pkg>/msg/<Type>.json` (tests/interop_ros2.rs
    /// checks every type against the installed files).
    #[test]
    fn standard_hashes_match_rosidl() {
        let h = type_hashes();
        assert_eq!(
            h["visualization_msgs/msg/MarkerArray"],
            "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf"
        );
    }

    #[test]
    fn dds_names_and_schemas() {
        assert_eq!(
            dds_type_name("nav_msgs/msg/OccupancyGrid"),
            "nav_msgs::msg::dds_::OccupancyGrid_"
        );
        let schema = ros2msg_schema("nav_msgs/msg/OccupancyGrid").expect("known type");
        for dep in [
            "MSG: std_msgs/Header",
            "MSG: builtin_interfaces/Time",
            "MSG: nav_msgs/MapMetaData",
            "MSG: geometry_msgs/Pose",
            "MSG: geometry_msgs/Quaternion",
        ] {
            assert_eq!(schema.matches(dep).count(), 1, "{dep} once in the schema");
        }
        assert!(ros2msg_schema("nope/msg/Nope").is_none());
    }
}
