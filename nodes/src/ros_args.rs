//! ROS 2 command-line arguments (SPEC 4.3), as `ros2 run` / `ros2 launch` pass them:
//! `NODE_ARGS... --ros-args -r __ns:=/robot_0 -r __node:=robot -p key:=value
//! --params-file file.yaml [--log-level LEVEL] [--] NODE_ARGS...`.
//!
//! Follows rcl's rules: several `--ros-args` sections may appear, each ending at `--` or at the
//! end; `-p` values are YAML (`-p seed:=3` is an integer, `-p kind:=random` a string); params
//! files and `-p` overrides apply in the order given, later ones winning.

use std::path::PathBuf;

/// Errors in the command line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ArgsError {
    #[error("`{flag}` needs a value")]
    MissingValue { flag: String },
    #[error("`{flag} {value}`: expected `NAME:=VALUE`")]
    NotAssignment { flag: String, value: String },
    #[error("parameter `{name}`: value `{value}` is not valid YAML: {reason}")]
    BadValue {
        name: String,
        value: String,
        reason: String,
    },
    #[error("namespace `{0}` must be absolute (start with `/`) and not end with `/`")]
    BadNamespace(String),
    #[error("node name `{0}` must be non-empty and use only letters, digits and `_`")]
    BadNodeName(String),
    #[error("unknown ROS argument `{0}` (known: -r/--remap, -p/--param, --params-file, --log-level, -e/--enclave, --disable-rosout-logs, --disable-stdout-logs, --disable-external-lib-logs)")]
    Unknown(String),
}

/// The parsed command line of one node.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    /// Arguments outside every `--ros-args` section, for the node itself (program name excluded).
    pub node_args: Vec<String>,
    /// `-r __ns:=...`
    pub namespace: Option<String>,
    /// `-r __node:=...` (or `__name:=`)
    pub node_name: Option<String>,
    /// Topic remappings `-r from:=to`, in order.
    pub remaps: Vec<(String, String)>,
    /// Parameter sources in command-line order.
    pub param_sources: Vec<ParamSource>,
    /// `--log-level LEVEL` (the node-wide level; `name:=level` forms are kept whole).
    pub log_level: Option<String>,
    /// `--disable-rosout-logs`
    pub disable_rosout: bool,
}

/// One `-p` or `--params-file`, kept in order because later sources override earlier ones.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamSource {
    Override {
        name: String,
        value: serde_yaml::Value,
    },
    File(PathBuf),
}

impl RosArgs {
    /// Parses the arguments after the program name.
    pub fn parse<I, S>(args: I) -> Result<RosArgs, ArgsError>
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        let mut out = RosArgs::default();
        let mut args = args.into_iter().map(Into::into);
        let mut in_ros = false;
        while let Some(arg) = args.next() {
            if arg == "--ros-args" {
                in_ros = true;
                continue;
            }
            if !in_ros {
                out.node_args.push(arg);
                continue;
            }
            let mut value_of = |flag: &str| {
                args.next().ok_or_else(|| ArgsError::MissingValue {
                    flag: flag.to_string(),
                })
            };
            match arg.as_str() {
                "--" => in_ros = false,
                "-r" | "--remap" => {
                    let value = value_of(&arg)?;
                    let (from, to) = split_assignment(&arg, &value)?;
                    out.remap(from, to)?;
                }
                "-p" | "--param" => {
                    let value = value_of(&arg)?;
                    let (name, raw) = split_assignment(&arg, &value)?;
                    let value = parse_yaml_value(&name, &raw)?;
                    out.param_sources
                        .push(ParamSource::Override { name, value });
                }
                "--params-file" => {
                    let file = value_of(&arg)?;
                    out.param_sources
                        .push(ParamSource::File(PathBuf::from(file)));
                }
                "--log-level" => out.log_level = Some(value_of(&arg)?),
                "-e" | "--enclave" => {
                    value_of(&arg)?; // security enclaves are not supported; accepted for ros2 run
                }
                "--disable-rosout-logs" => out.disable_rosout = true,
                "--enable-rosout-logs" => out.disable_rosout = false,
                "--disable-stdout-logs"
                | "--enable-stdout-logs"
                | "--disable-external-lib-logs"
                | "--enable-external-lib-logs" => {}
                other => {
                    // `-rFROM:=TO` / `-pNAME:=VALUE` without a space, as rcl also accepts.
                    if let Some(rest) = other.strip_prefix("-r").filter(|r| r.contains(":=")) {
                        let (from, to) = split_assignment("-r", rest)?;
                        out.remap(from, to)?;
                    } else if let Some(rest) = other.strip_prefix("-p").filter(|r| r.contains(":="))
                    {
                        let (name, raw) = split_assignment("-p", rest)?;
                        let value = parse_yaml_value(&name, &raw)?;
                        out.param_sources
                            .push(ParamSource::Override { name, value });
                    } else {
                        return Err(ArgsError::Unknown(other.to_string()));
                    }
                }
            }
        }
        Ok(out)
    }

    fn remap(&mut self, from: String, to: String) -> Result<(), ArgsError> {
        match from.as_str() {
            "__ns" => {
                let ns = normalise_namespace(&to)?;
                self.namespace = Some(ns);
            }
            "__node" | "__name" => {
                if to.is_empty() || !to.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
                    return Err(ArgsError::BadNodeName(to));
                }
                self.node_name = Some(to);
            }
            _ => self.remaps.push((from, to)),
        }
        Ok(())
    }

    /// The topic name after `-r from:=to` remappings (exact matches on the resolved name or on
    /// the name as the node wrote it).
    pub fn remap_topic(&self, written: &str, resolved: &str) -> String {
        self.remaps
            .iter()
            .rev()
            .find(|(from, _)| from == resolved || from == written)
            .map(|(_, to)| to.clone())
            .unwrap_or_else(|| resolved.to_string())
    }
}

fn split_assignment(flag: &str, value: &str) -> Result<(String, String), ArgsError> {
    match value.split_once(":=") {
        Some((name, v)) if !name.is_empty() => Ok((name.to_string(), v.to_string())),
        _ => Err(ArgsError::NotAssignment {
            flag: flag.to_string(),
            value: value.to_string(),
        }),
    }
}

fn parse_yaml_value(name: &str, raw: &str) -> Result<serde_yaml::Value, ArgsError> {
    if raw.is_empty() {
        return Ok(serde_yaml::Value::String(String::new()));
    }
    serde_yaml::from_str(raw).map_err(|e| ArgsError::BadValue {
        name: name.to_string(),
        value: raw.to_string(),
        reason: e.to_string(),
    })
}

/// `/robot_0` stays, `robot_0` becomes `/robot_0`, `/` stays; `/a/` and `//` are refused.
pub fn normalise_namespace(ns: &str) -> Result<String, ArgsError> {
    let ns = if ns.starts_with('/') {
        ns.to_string()
    } else {
        format!("/{ns}")
    };
    let valid_segments = ns == "/"
        || ns[1..].split('/').all(|seg| {
            !seg.is_empty() && seg.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        });
    if !valid_segments {
        return Err(ArgsError::BadNamespace(ns));
    }
    Ok(ns)
}

/// Resolves a topic name against a namespace like rcl: absolute names stay, relative names are
/// put under the namespace (`observation` in `/robot_0` -> `/robot_0/observation`).
pub fn resolve_topic(namespace: &str, name: &str) -> String {
    if name.starts_with('/') {
        name.to_string()
    } else if namespace == "/" {
        format!("/{name}")
    } else {
        format!("{namespace}/{name}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_ros2_run_command_line() {
        let args = RosArgs::parse([
            "--verbose",
            "--ros-args",
            "-r",
            "__ns:=/robot_0",
            "-r",
            "__node:=robot",
            "-p",
            "agent_id:=2",
            "-p",
            "policy:=random",
            "--params-file",
            "p.yaml",
            "-p",
            "timeout_ms:=12.5",
            "-r",
            "/sim/state:=/other/state",
            "--log-level",
            "debug",
            "--",
            "tail",
        ])
        .expect("valid");
        assert_eq!(args.node_args, vec!["--verbose", "tail"]);
        assert_eq!(args.namespace.as_deref(), Some("/robot_0"));
        assert_eq!(args.node_name.as_deref(), Some("robot"));
        assert_eq!(args.log_level.as_deref(), Some("debug"));
        assert_eq!(
            args.param_sources,
            vec![
                ParamSource::Override {
                    name: "agent_id".into(),
                    value: serde_yaml::Value::from(2)
                },
                ParamSource::Override {
                    name: "policy".into(),
                    value: serde_yaml::Value::from("random")
                },
                ParamSource::File("p.yaml".into()),
                ParamSource::Override {
                    name: "timeout_ms".into(),
                    value: serde_yaml::Value::from(12.5)
                },
            ]
        );
        assert_eq!(
            args.remap_topic("/sim/state", "/sim/state"),
            "/other/state".to_string()
        );
        assert_eq!(
            args.remap_topic("action", "/robot_0/action"),
            "/robot_0/action"
        );
    }

    #[test]
    fn compact_forms_and_several_sections() {
        let args = RosArgs::parse([
            "--ros-args",
            "-r__ns:=robot_1",
            "--",
            "x",
            "--ros-args",
            "-pseed:=[1, 2]",
        ])
        .expect("valid");
        assert_eq!(args.namespace.as_deref(), Some("/robot_1"));
        assert_eq!(args.node_args, vec!["x"]);
        assert!(matches!(
            &args.param_sources[0],
            ParamSource::Override { name, value } if name == "seed" && value.is_sequence()
        ));
    }

    #[test]
    fn refuses_bad_arguments_with_a_message() {
        assert_eq!(
            RosArgs::parse(["--ros-args", "-p"]),
            Err(ArgsError::MissingValue { flag: "-p".into() })
        );
        assert!(matches!(
            RosArgs::parse(["--ros-args", "-p", "seed=3"]),
            Err(ArgsError::NotAssignment { .. })
        ));
        assert!(matches!(
            RosArgs::parse(["--ros-args", "-r", "__ns:=/a//b"]),
            Err(ArgsError::BadNamespace(_))
        ));
        assert!(matches!(
            RosArgs::parse(["--ros-args", "-r", "__node:=my-node"]),
            Err(ArgsError::BadNodeName(_))
        ));
        assert!(matches!(
            RosArgs::parse(["--ros-args", "--frobnicate"]),
            Err(ArgsError::Unknown(_))
        ));
        assert!(matches!(
            RosArgs::parse(["--ros-args", "-p", "x:=[1,"]),
            Err(ArgsError::BadValue { .. })
        ));
        // Without --ros-args everything belongs to the node.
        let plain = RosArgs::parse(["-p", "x"]).expect("node args");
        assert_eq!(plain.node_args, vec!["-p", "x"]);
    }

    #[test]
    fn resolves_topics_like_rcl() {
        assert_eq!(
            resolve_topic("/robot_0", "observation"),
            "/robot_0/observation"
        );
        assert_eq!(resolve_topic("/", "observation"), "/observation");
        assert_eq!(resolve_topic("/robot_0", "/sim/state"), "/sim/state");
    }
}
