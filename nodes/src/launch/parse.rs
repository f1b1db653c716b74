//! Readers of ROS 2's YAML launch format (`launch: [- arg: ..., - node: ...]`) and its XML twin
//! (`<launch><arg/><node>...</node></launch>`) into one [`LaunchFile`] model, so `gmah-launch`
//! runs either and a test can check that a YAML file and its `.launch.xml` twin say the same.

use std::collections::BTreeMap;
use std::path::Path;

use serde_yaml::Value;

use super::file::{LaunchArg, LaunchError, LaunchFile, LinkEntry, NodeSpec, ParamEntry};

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

/// The longest `respawn_delay`: one hour (a larger one would overflow a `Duration` or mean
/// "never", which is `respawn: false`).
pub const MAX_RESPAWN_DELAY_S: f64 = 3600.0;

fn parse_delay(text: &str, path: &Path) -> Result<f64, LaunchError> {
    text.parse::<f64>()
        .ok()
        .filter(|d| (0.0..=MAX_RESPAWN_DELAY_S).contains(d))
        .ok_or_else(|| {
            invalid(
                path,
                format!("respawn_delay `{text}` must be seconds in 0..={MAX_RESPAWN_DELAY_S}"),
            )
        })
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

/// The keys of a `link` entry: `match` (a glob over host and node names) and the impairments of
/// `gmah-launch --link` (see `super::hosts`).
const LINK_KEYS: &[&str] = &["match", "loss", "rate", "delay", "jitter"];

/// A `link` entry: `match` plus the impairments, kept as text (checked by `super::hosts`, which
/// also reads `--link`, so both give the same errors).
fn link_entry(items: Vec<(String, String)>, path: &Path) -> Result<LinkEntry, LaunchError> {
    let mut pattern = None;
    let mut settings = Vec::new();
    for (key, value) in items {
        if key == "match" {
            pattern = Some(value);
        } else {
            settings.push(format!("{key}={value}"));
        }
    }
    let pattern =
        pattern.ok_or_else(|| invalid(path, "a link needs `match` (a glob over node names)"))?;
    Ok(LinkEntry {
        pattern,
        settings: settings.join(","),
    })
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
        links: Vec::new(),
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
                    "host",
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
                    host: string("host")?,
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
            Some("link") => {
                let mut items = Vec::new();
                for (key, value) in body {
                    let key = key.as_str().unwrap_or("?");
                    if !LINK_KEYS.contains(&key) {
                        return Err(invalid(
                            path,
                            format!(
                                "link: unknown key `{key}` (known: {})",
                                LINK_KEYS.join(", ")
                            ),
                        ));
                    }
                    items.push((key.to_string(), scalar_string(value, key, path)?));
                }
                file.links.push(link_entry(items, path)?);
            }
            _ => {
                return Err(invalid(
                    path,
                    format!("unsupported launch entry {kind:?} (supported: arg, node, link)"),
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
        links: Vec::new(),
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
                        "host",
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
                    host: a.get("host").cloned(),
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
            (Some("launch"), "link") => {
                known("link", &a, LINK_KEYS, path)?;
                file.links.push(link_entry(a.into_iter().collect(), path)?);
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
}

#[cfg(test)]
mod fleet_tests {
    use super::*;

    /// The `--hosts` extensions: a node's `host` and top-level `link` entries, in both formats.
    #[test]
    fn host_fields_and_links_read_the_same_in_yaml_and_xml() {
        let yaml = r#"
launch:
- link: {match: "robot_*", loss: 5%, rate: 1mbit}
- node: {pkg: gmah_nodes, exec: sim_node, name: sim, host: base}
- node: {pkg: gmah_nodes, exec: robot_node, name: robot, namespace: /robot_0}
"#;
        let xml = r#"<launch>
  <link match="robot_*" loss="5%" rate="1mbit"/>
  <node pkg="gmah_nodes" exec="sim_node" name="sim" host="base"/>
  <node pkg="gmah_nodes" exec="robot_node" name="robot" namespace="/robot_0"/>
</launch>"#;
        let p = Path::new("f.yaml");
        let a = parse_yaml(yaml, p).expect("yaml");
        let b = parse_xml(xml, p).expect("xml");
        assert_eq!(a.nodes, b.nodes);
        assert_eq!(a.links, b.links);
        assert_eq!(a.nodes[0].host.as_deref(), Some("base"));
        assert_eq!(a.links.len(), 1);
        assert_eq!(a.links[0].pattern, "robot_*");
        let spec = super::super::hosts::link_from_file(&a.links[0]).expect("valid link");
        assert_eq!(spec.impairment.loss_pct, Some(5.0));
        let nodes = a.resolve(&BTreeMap::new()).expect("resolve");
        assert_eq!(nodes[0].host.as_deref(), Some("base"));
        assert_eq!(nodes[1].node_name, "robot_0/robot");

        let bad = "launch:\n- link: {loss: 5%}\n";
        let e = parse_yaml(bad, p).expect_err("no match");
        assert!(e.to_string().contains("needs `match`"), "{e}");
        let bad = "launch:\n- link: {match: x, los: 5%}\n";
        let e = parse_yaml(bad, p).expect_err("typo");
        assert!(e.to_string().contains("unknown key `los`"), "{e}");
    }
}
