//! Launch files: ROS 2's YAML launch format (`launch: [- arg: ..., - node: ...]`) and its XML twin
//! (`<launch><arg/><node>...</node></launch>`), read into one [`LaunchFile`] model so
//! `gmah-launch` runs either and a test can check that a YAML file and its `.launch.xml` twin say
//! the same thing.
//!
//! Supported, as in `ros2 launch`: `arg` (name, default, description); `node` with `pkg`,
//! `exec`, `name`, `namespace`, `args`, `ros_args`, `respawn`, `respawn_delay`,
//! `on_exit: shutdown` (a *required* node: when it ends, everything stops; if it failed, the
//! launch fails), `output`, `param` (`name`/`value` or `from` a params file) and `env`;
//! substitutions `$(var NAME)`, `$(env NAME [DEFAULT])` and `$(dirname)`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_yaml::Value;

/// Errors reading or resolving a launch file.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error("cannot read launch file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("launch file {path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[error("launch argument `{0}` has no value: give it as `{0}:=VALUE`")]
    MissingArg(String),
    #[error("unknown launch argument `{name}` (the file declares: {declared})")]
    UnknownArg { name: String, declared: String },
    #[error("substitution `{0}`: {1}")]
    Substitution(String, String),
}

/// A declared launch argument.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchArg {
    pub name: String,
    pub default: Option<String>,
    pub description: Option<String>,
}

/// One parameter source of a node, in file order.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamEntry {
    /// A params file (`from:`), path as written (substitutions resolved later).
    File(String),
    /// One parameter; the value is YAML (XML attribute strings are read as YAML).
    Value { name: String, value: Value },
}

/// One `node` of a launch file, before substitutions.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NodeSpec {
    pub pkg: String,
    pub exec: String,
    pub name: Option<String>,
    pub namespace: Option<String>,
    pub args: Option<String>,
    pub ros_args: Option<String>,
    pub respawn: bool,
    pub respawn_delay: f64,
    /// `on_exit: shutdown`.
    pub required: bool,
    pub output: Option<String>,
    pub params: Vec<ParamEntry>,
    pub env: Vec<(String, String)>,
}

/// A parsed launch file.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchFile {
    pub path: PathBuf,
    pub args: Vec<LaunchArg>,
    pub nodes: Vec<NodeSpec>,
}

/// A node ready to start: the executable and its full command line.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedNode {
    pub exec: String,
    pub argv: Vec<String>,
    pub respawn: bool,
    pub respawn_delay: f64,
    pub required: bool,
    pub env: Vec<(String, String)>,
}

impl LaunchFile {
    /// Reads a `.yaml` or `.xml` launch file (by extension).
    pub fn load(path: &Path) -> Result<LaunchFile, LaunchError> {
        let text = std::fs::read_to_string(path).map_err(|source| LaunchError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let is_xml = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("xml"));
        if is_xml {
            parse_xml(&text, path)
        } else {
            parse_yaml(&text, path)
        }
    }

    /// Resolves argument values (`name:=value` overrides win over defaults) and substitutions
    /// into the command lines of every node.
    pub fn resolve(
        &self,
        overrides: &BTreeMap<String, String>,
    ) -> Result<Vec<ResolvedNode>, LaunchError> {
        let dir = self
            .path
            .parent()
            .map(|p| {
                if p.as_os_str().is_empty() {
                    Path::new(".")
                } else {
                    p
                }
            })
            .unwrap_or(Path::new("."))
            .to_path_buf();
        let mut vars = BTreeMap::new();
        for arg in &self.args {
            // A default may use substitutions itself (`$(dirname)/...`, earlier arguments).
            let value = match (overrides.get(&arg.name), &arg.default) {
                (Some(v), _) => v.clone(),
                (None, Some(default)) => substitute(default, &vars, &dir)?,
                (None, None) => return Err(LaunchError::MissingArg(arg.name.clone())),
            };
            vars.insert(arg.name.clone(), value);
        }
        for name in overrides.keys() {
            if !vars.contains_key(name) {
                return Err(LaunchError::UnknownArg {
                    name: name.clone(),
                    declared: self
                        .args
                        .iter()
                        .map(|a| a.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            }
        }
        let sub = |s: &str| substitute(s, &vars, &dir);
        self.nodes
            .iter()
            .map(|node| {
                let mut argv = Vec::new();
                if let Some(args) = &node.args {
                    argv.extend(sub(args)?.split_whitespace().map(str::to_string));
                }
                argv.push("--ros-args".to_string());
                if let Some(name) = &node.name {
                    argv.extend(["-r".to_string(), format!("__node:={}", sub(name)?)]);
                }
                if let Some(ns) = &node.namespace {
                    argv.extend(["-r".to_string(), format!("__ns:={}", sub(ns)?)]);
                }
                for param in &node.params {
                    match param {
                        ParamEntry::File(file) => {
                            argv.extend(["--params-file".to_string(), sub(file)?]);
                        }
                        ParamEntry::Value { name, value } => {
                            let value = substitute_value(value, &sub)?;
                            let text = serde_json::to_string(&value).map_err(|e| {
                                LaunchError::Substitution(name.clone(), e.to_string())
                            })?;
                            argv.extend(["-p".to_string(), format!("{name}:={text}")]);
                        }
                    }
                }
                if let Some(ros_args) = &node.ros_args {
                    argv.extend(sub(ros_args)?.split_whitespace().map(str::to_string));
                }
                let env = node
                    .env
                    .iter()
                    .map(|(k, v)| Ok((k.clone(), sub(v)?)))
                    .collect::<Result<Vec<_>, LaunchError>>()?;
                Ok(ResolvedNode {
                    exec: sub(&node.exec)?,
                    argv,
                    respawn: node.respawn,
                    respawn_delay: node.respawn_delay,
                    required: node.required,
                    env,
                })
            })
            .collect()
    }
}

/// A YAML parameter value after substitutions: a string that was a substitution is re-read as
/// YAML (`$(var episodes)` -> the integer 5), as rcl reads `-p` values.
fn substitute_value(
    value: &Value,
    sub: &dyn Fn(&str) -> Result<String, LaunchError>,
) -> Result<Value, LaunchError> {
    Ok(match value {
        Value::String(s) if s.contains("$(") => {
            let text = sub(s)?;
            serde_yaml::from_str(&text).unwrap_or(Value::String(text))
        }
        Value::Sequence(items) => Value::Sequence(
            items
                .iter()
                .map(|v| substitute_value(v, sub))
                .collect::<Result<_, _>>()?,
        ),
        other => other.clone(),
    })
}

/// Expands `$(var NAME)`, `$(env NAME [DEFAULT])` and `$(dirname)` in `text`.
pub fn substitute(
    text: &str,
    vars: &BTreeMap<String, String>,
    dir: &Path,
) -> Result<String, LaunchError> {
    let mut out = String::new();
    let mut rest = text;
    while let Some(start) = rest.find("$(") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 2..];
        let end = after.find(')').ok_or_else(|| {
            LaunchError::Substitution(rest[start..].to_string(), "no closing `)`".into())
        })?;
        let inner = &after[..end];
        let mut words = inner.split_whitespace();
        let whole = format!("$({inner})");
        match (words.next(), words.next(), words.next(), words.next()) {
            (Some("var"), Some(name), None, None) => {
                out.push_str(vars.get(name).ok_or_else(|| {
                    LaunchError::Substitution(whole.clone(), format!("no launch argument `{name}`"))
                })?)
            }
            (Some("env"), Some(name), default, None) => match std::env::var(name) {
                Ok(v) => out.push_str(&v),
                Err(_) => out.push_str(default.ok_or_else(|| {
                    LaunchError::Substitution(
                        whole.clone(),
                        format!("environment variable {name} is not set and has no default"),
                    )
                })?),
            },
            (Some("dirname"), None, None, None) => out.push_str(&dir.display().to_string()),
            _ => {
                return Err(LaunchError::Substitution(
                    whole,
                    "supported: $(var NAME), $(env NAME [DEFAULT]), $(dirname)".into(),
                ))
            }
        }
        rest = &after[end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

fn invalid(path: &Path, reason: impl Into<String>) -> LaunchError {
    LaunchError::Invalid {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// A scalar as the string a ROS 2 launch file means (`true`, `1.5`, `robot`).
fn scalar_string(value: &Value, what: &str, path: &Path) -> Result<String, LaunchError> {
    match value {
        Value::String(s) => Ok(s.clone()),
        Value::Bool(b) => Ok(b.to_string()),
        Value::Number(n) => Ok(n.to_string()),
        other => Err(invalid(
            path,
            format!("{what} must be a scalar, found {other:?}"),
        )),
    }
}

fn parse_bool(text: &str, what: &str, path: &Path) -> Result<bool, LaunchError> {
    match text.to_ascii_lowercase().as_str() {
        "true" => Ok(true),
        "false" => Ok(false),
        other => Err(invalid(
            path,
            format!("{what} must be true or false, found `{other}`"),
        )),
    }
}

fn parse_delay(text: &str, path: &Path) -> Result<f64, LaunchError> {
    text.parse::<f64>()
        .ok()
        .filter(|d| d.is_finite() && *d >= 0.0)
        .ok_or_else(|| invalid(path, format!("respawn_delay `{text}` must be seconds >= 0")))
}

fn parse_on_exit(text: &str, path: &Path) -> Result<bool, LaunchError> {
    match text {
        "shutdown" => Ok(true),
        other => Err(invalid(
            path,
            format!("on_exit `{other}`: only `shutdown` is supported"),
        )),
    }
}

fn check_node(node: &NodeSpec, path: &Path) -> Result<(), LaunchError> {
    if node.exec.is_empty() {
        return Err(invalid(path, "a node needs `exec`"));
    }
    if node.pkg.is_empty() {
        return Err(invalid(path, format!("node `{}` needs `pkg`", node.exec)));
    }
    Ok(())
}

/// ROS 2's YAML launch format.
pub fn parse_yaml(text: &str, path: &Path) -> Result<LaunchFile, LaunchError> {
    let doc: Value =
        serde_yaml::from_str(text).map_err(|e| invalid(path, format!("not valid YAML: {e}")))?;
    let Some(items) = doc.get("launch").and_then(Value::as_sequence) else {
        return Err(invalid(
            path,
            "the top level must be `launch:` with a list of `- arg:` / `- node:` entries",
        ));
    };
    if doc.as_mapping().is_some_and(|m| m.len() != 1) {
        return Err(invalid(path, "only `launch:` is allowed at the top level"));
    }
    let mut file = LaunchFile {
        path: path.to_path_buf(),
        args: Vec::new(),
        nodes: Vec::new(),
    };
    for item in items {
        let Some(map) = item.as_mapping().filter(|m| m.len() == 1) else {
            return Err(invalid(
                path,
                format!("each entry must be `- arg:` or `- node:`, found {item:?}"),
            ));
        };
        let (kind, body) = map.iter().next().expect("one entry");
        let body = body
            .as_mapping()
            .ok_or_else(|| invalid(path, format!("{kind:?} must hold a map")))?;
        let field = |key: &str| body.get(key);
        let string = |key: &str| -> Result<Option<String>, LaunchError> {
            field(key).map(|v| scalar_string(v, key, path)).transpose()
        };
        match kind.as_str() {
            Some("arg") => {
                for key in body.keys() {
                    let key = key.as_str().unwrap_or("?");
                    if !["name", "default", "description"].contains(&key) {
                        return Err(invalid(path, format!("arg: unknown key `{key}`")));
                    }
                }
                file.args.push(LaunchArg {
                    name: string("name")?.ok_or_else(|| invalid(path, "an arg needs `name`"))?,
                    default: string("default")?,
                    description: string("description")?,
                });
            }
            Some("node") => {
                const KEYS: &[&str] = &[
                    "pkg",
                    "exec",
                    "name",
                    "namespace",
                    "args",
                    "ros_args",
                    "respawn",
                    "respawn_delay",
                    "on_exit",
                    "output",
                    "param",
                    "env",
                ];
                for key in body.keys() {
                    let key = key.as_str().unwrap_or("?");
                    if !KEYS.contains(&key) {
                        return Err(invalid(
                            path,
                            format!("node: unknown key `{key}` (known: {})", KEYS.join(", ")),
                        ));
                    }
                }
                let mut node = NodeSpec {
                    pkg: string("pkg")?.unwrap_or_default(),
                    exec: string("exec")?.unwrap_or_default(),
                    name: string("name")?,
                    namespace: string("namespace")?,
                    args: string("args")?,
                    ros_args: string("ros_args")?,
                    output: string("output")?,
                    ..Default::default()
                };
                if let Some(r) = string("respawn")? {
                    node.respawn = parse_bool(&r, "respawn", path)?;
                }
                if let Some(d) = string("respawn_delay")? {
                    node.respawn_delay = parse_delay(&d, path)?;
                }
                if let Some(e) = string("on_exit")? {
                    node.required = parse_on_exit(&e, path)?;
                }
                for param in field("param")
                    .and_then(Value::as_sequence)
                    .into_iter()
                    .flatten()
                {
                    if let Some(from) = param.get("from") {
                        node.params.push(ParamEntry::File(scalar_string(
                            from,
                            "param from",
                            path,
                        )?));
                    } else {
                        let name = param
                            .get("name")
                            .map(|v| scalar_string(v, "param name", path))
                            .transpose()?
                            .ok_or_else(|| {
                                invalid(
                                    path,
                                    format!("param {param:?} needs `name` and `value`, or `from`"),
                                )
                            })?;
                        let value = param.get("value").cloned().ok_or_else(|| {
                            invalid(path, format!("param `{name}` needs `value`"))
                        })?;
                        node.params.push(ParamEntry::Value { name, value });
                    }
                }
                for env in field("env")
                    .and_then(Value::as_sequence)
                    .into_iter()
                    .flatten()
                {
                    let get = |k: &str| {
                        env.get(k)
                            .map(|v| scalar_string(v, "env", path))
                            .transpose()?
                            .ok_or_else(|| {
                                invalid(path, format!("env entry {env:?} needs `name` and `value`"))
                            })
                    };
                    node.env.push((get("name")?, get("value")?));
                }
                check_node(&node, path)?;
                file.nodes.push(node);
            }
            _ => {
                return Err(invalid(
                    path,
                    format!("unsupported launch entry {kind:?} (supported: arg, node)"),
                ))
            }
        }
    }
    Ok(file)
}

/// ROS 2's XML launch format.
pub fn parse_xml(text: &str, path: &Path) -> Result<LaunchFile, LaunchError> {
    use quick_xml::events::{BytesStart, Event};

    fn attrs(e: &BytesStart, path: &Path) -> Result<BTreeMap<String, String>, LaunchError> {
        let mut out = BTreeMap::new();
        for attr in e.attributes() {
            let attr = attr.map_err(|err| invalid(path, format!("bad XML attribute: {err}")))?;
            let key = AsRef::<str>::as_ref(&attr.key).to_string();
            let value = attr
                .normalized_value(quick_xml::XmlVersion::Implicit1_0)
                .map_err(|err| invalid(path, format!("bad XML attribute value: {err}")))?
                .to_string();
            out.insert(key, value);
        }
        Ok(out)
    }
    fn known(
        tag: &str,
        a: &BTreeMap<String, String>,
        keys: &[&str],
        path: &Path,
    ) -> Result<(), LaunchError> {
        match a.keys().find(|k| !keys.contains(&k.as_str())) {
            Some(k) => Err(invalid(
                path,
                format!(
                    "<{tag}>: unknown attribute `{k}` (known: {})",
                    keys.join(", ")
                ),
            )),
            None => Ok(()),
        }
    }

    let mut reader = quick_xml::Reader::from_str(text);
    reader.config_mut().trim_text(true);
    let mut file = LaunchFile {
        path: path.to_path_buf(),
        args: Vec::new(),
        nodes: Vec::new(),
    };
    let mut stack: Vec<String> = Vec::new();
    loop {
        let event = reader.read_event().map_err(|e| {
            invalid(
                path,
                format!("XML error at byte {}: {e}", reader.buffer_position()),
            )
        })?;
        let (e, empty) = match &event {
            Event::Start(e) => (e, false),
            Event::Empty(e) => (e, true),
            Event::End(_) => {
                stack.pop();
                continue;
            }
            Event::Eof => break,
            Event::Text(t) if !t.trim().is_empty() => {
                return Err(invalid(path, "unexpected text between elements"))
            }
            _ => continue,
        };
        let tag = AsRef::<str>::as_ref(&e.name()).to_string();
        let a = attrs(e, path)?;
        let parent = stack.last().map(String::as_str);
        match (parent, tag.as_str()) {
            (None, "launch") => {}
            (Some("launch"), "arg") => {
                known("arg", &a, &["name", "default", "description"], path)?;
                file.args.push(LaunchArg {
                    name: a
                        .get("name")
                        .cloned()
                        .ok_or_else(|| invalid(path, "<arg> needs `name`"))?,
                    default: a.get("default").cloned(),
                    description: a.get("description").cloned(),
                });
            }
            (Some("launch"), "node") => {
                known(
                    "node",
                    &a,
                    &[
                        "pkg",
                        "exec",
                        "name",
                        "namespace",
                        "args",
                        "ros_args",
                        "respawn",
                        "respawn_delay",
                        "on_exit",
                        "output",
                    ],
                    path,
                )?;
                let mut node = NodeSpec {
                    pkg: a.get("pkg").cloned().unwrap_or_default(),
                    exec: a.get("exec").cloned().unwrap_or_default(),
                    name: a.get("name").cloned(),
                    namespace: a.get("namespace").cloned(),
                    args: a.get("args").cloned(),
                    ros_args: a.get("ros_args").cloned(),
                    output: a.get("output").cloned(),
                    ..Default::default()
                };
                if let Some(r) = a.get("respawn") {
                    node.respawn = parse_bool(r, "respawn", path)?;
                }
                if let Some(d) = a.get("respawn_delay") {
                    node.respawn_delay = parse_delay(d, path)?;
                }
                if let Some(x) = a.get("on_exit") {
                    node.required = parse_on_exit(x, path)?;
                }
                check_node(&node, path)?;
                file.nodes.push(node);
            }
            (Some("node"), "param") => {
                known("param", &a, &["name", "value", "from"], path)?;
                let node = file.nodes.last_mut().expect("inside <node>");
                if let Some(from) = a.get("from") {
                    node.params.push(ParamEntry::File(from.clone()));
                } else {
                    let (Some(name), Some(value)) = (a.get("name"), a.get("value")) else {
                        return Err(invalid(path, "<param> needs `name` and `value`, or `from`"));
                    };
                    let value = serde_yaml::from_str(value).unwrap_or(Value::String(value.clone()));
                    node.params.push(ParamEntry::Value {
                        name: name.clone(),
                        value,
                    });
                }
            }
            (Some("node"), "env") => {
                known("env", &a, &["name", "value"], path)?;
                let (Some(name), Some(value)) = (a.get("name"), a.get("value")) else {
                    return Err(invalid(path, "<env> needs `name` and `value`"));
                };
                let node = file.nodes.last_mut().expect("inside <node>");
                node.env.push((name.clone(), value.clone()));
            }
            (parent, tag) => {
                return Err(invalid(
                    path,
                    format!(
                        "unsupported element <{tag}> inside <{}>",
                        parent.unwrap_or("document")
                    ),
                ))
            }
        }
        if !empty {
            stack.push(tag);
        }
    }
    if file.nodes.is_empty() {
        return Err(invalid(path, "no <node> elements (is the root <launch>?)"));
    }
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;

    const YAML: &str = r#"
launch:
- arg: {name: episodes, default: "3", description: "episodes to run"}
- node:
    pkg: gmah_nodes
    exec: sim_node
    name: sim
    on_exit: shutdown
    param:
    - from: $(dirname)/params/graph.yaml
    - {name: episodes, value: $(var episodes)}
    - {name: policy, value: random}
- node:
    pkg: gmah_nodes
    exec: robot_node
    name: robot
    namespace: /robot_0
    respawn: "true"
    respawn_delay: 0.5
    env:
    - {name: RUST_LOG, value: "$(env GMAH_TEST_UNSET_VAR warn)"}
"#;

    const XML: &str = r#"<?xml version="1.0"?>
<launch>
  <!-- the same graph -->
  <arg name="episodes" default="3" description="episodes to run"/>
  <node pkg="gmah_nodes" exec="sim_node" name="sim" on_exit="shutdown">
    <param from="$(dirname)/params/graph.yaml"/>
    <param name="episodes" value="$(var episodes)"/>
    <param name="policy" value="random"/>
  </node>
  <node pkg="gmah_nodes" exec="robot_node" name="robot" namespace="/robot_0" respawn="true" respawn_delay="0.5">
    <env name="RUST_LOG" value="$(env GMAH_TEST_UNSET_VAR warn)"/>
  </node>
</launch>
"#;

    #[test]
    fn yaml_and_xml_read_the_same() {
        let y = parse_yaml(YAML, Path::new("cfg/x.yaml")).expect("yaml");
        let x = parse_xml(XML, Path::new("cfg/x.launch.xml")).expect("xml");
        assert_eq!(y.args, x.args);
        assert_eq!(y.nodes, x.nodes);
        assert_eq!(y.nodes.len(), 2);
        assert!(y.nodes[0].required && !y.nodes[0].respawn);
        assert!(y.nodes[1].respawn && y.nodes[1].respawn_delay == 0.5);
    }

    #[test]
    fn resolves_command_lines() {
        let y = parse_yaml(YAML, Path::new("cfg/x.yaml")).expect("yaml");
        let mut overrides = BTreeMap::new();
        overrides.insert("episodes".to_string(), "7".to_string());
        let nodes = y.resolve(&overrides).expect("resolve");
        assert_eq!(nodes[0].exec, "sim_node");
        assert_eq!(
            nodes[0].argv,
            vec![
                "--ros-args",
                "-r",
                "__node:=sim",
                "--params-file",
                "cfg/params/graph.yaml",
                "-p",
                "episodes:=7",
                "-p",
                "policy:=\"random\""
            ]
        );
        assert_eq!(
            nodes[1].env,
            vec![("RUST_LOG".to_string(), "warn".to_string())]
        );
        assert!(nodes[1].argv.contains(&"__ns:=/robot_0".to_string()));
        // The command line parses back into the same parameters.
        let args = crate::ros_args::RosArgs::parse(nodes[0].argv.clone()).expect("ros args");
        assert_eq!(args.node_name.as_deref(), Some("sim"));
        overrides.insert("nope".into(), "1".into());
        assert!(matches!(
            y.resolve(&overrides),
            Err(LaunchError::UnknownArg { .. })
        ));
    }

    #[test]
    fn refuses_bad_files_with_a_message() {
        for bad in [
            "nodes: []",
            "launch:\n- group: {}\n",
            "launch:\n- node: {exec: x}\n",
            "launch:\n- node: {pkg: p, exec: x, respawn: maybe}\n",
            "launch:\n- node: {pkg: p, exec: x, colour: red}\n",
            "launch:\n- node: {pkg: p, exec: x, on_exit: restart}\n",
            "launch:\n- node: {pkg: p, exec: x, param: [{name: a}]}\n",
        ] {
            assert!(
                parse_yaml(bad, Path::new("b.yaml")).is_err(),
                "accepted {bad:?}"
            );
        }
        for bad in [
            "<launch><group/></launch>",
            "<launch><node pkg='p' exec='x' colour='red'/></launch>",
            "<launch><node pkg='p' exec='x'><param name='a'/></node></launch>",
            "<launch><node pkg='p' exec='x'></launch>",
            "<launch></launch>",
        ] {
            assert!(
                parse_xml(bad, Path::new("b.xml")).is_err(),
                "accepted {bad:?}"
            );
        }
    }

    #[test]
    fn substitutions() {
        let mut vars = BTreeMap::new();
        vars.insert("n".to_string(), "3".to_string());
        let dir = Path::new("/cfg");
        assert_eq!(substitute("a$(var n)b", &vars, dir).expect("ok"), "a3b");
        assert_eq!(
            substitute("$(dirname)/p.yaml", &vars, dir).expect("ok"),
            "/cfg/p.yaml"
        );
        assert!(substitute("$(var m)", &vars, dir).is_err());
        assert!(substitute("$(find-pkg-share x)", &vars, dir).is_err());
        assert!(substitute("$(var n", &vars, dir).is_err());
    }
}
