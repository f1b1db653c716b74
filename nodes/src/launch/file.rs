//! The launch-file model ([`LaunchFile`]: arguments and nodes), loading by extension, and
//! resolution of arguments and substitutions into the command line of every node.
//!
//! Supported, as in `ros2 launch`: `arg` (name, default, description); `node` with `pkg`,
//! `exec`, `name`, `namespace`, `args`, `ros_args`, `respawn`, `respawn_delay`,
//! `on_exit: shutdown` (a *required* node: when it ends, everything stops; if it failed, the
//! launch fails), `output`, `param` (`name`/`value` or `from` a params file) and `env`;
//! substitutions `$(var NAME)`, `$(env NAME [DEFAULT])` and `$(dirname)`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_yaml::Value;

use super::parse::{parse_xml, parse_yaml};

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
    /// `host`: the network host this node runs on with `gmah-launch --hosts` (our extension;
    /// nodes without it get a host of their own).
    pub host: Option<String>,
}

/// A `link` entry of a launch file (our extension): the impairment of the links of the hosts
/// whose name, or a node's name on them, matches `pattern` (`gmah-launch --hosts` only).
#[derive(Debug, Clone, PartialEq)]
pub struct LinkEntry {
    pub pattern: String,
    /// `loss=5%,rate=1mbit` as `--link` takes it after the `:`.
    pub settings: String,
}

/// A parsed launch file.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchFile {
    pub path: PathBuf,
    pub args: Vec<LaunchArg>,
    pub nodes: Vec<NodeSpec>,
    pub links: Vec<LinkEntry>,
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
    /// The node's name without the leading `/` (`sim`, `robot_0/robot`), for `--link` globs.
    pub node_name: String,
    /// Its `host` field, substituted.
    pub host: Option<String>,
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
                let exec = sub(&node.exec)?;
                let name = match &node.name {
                    Some(n) => sub(n)?,
                    None => Path::new(&exec)
                        .file_name()
                        .map_or(exec.clone(), |f| f.to_string_lossy().into_owned()),
                };
                let namespace = match &node.namespace {
                    Some(ns) => sub(ns)?,
                    None => String::new(),
                };
                let namespace = namespace.trim_matches('/');
                let node_name = if namespace.is_empty() {
                    name
                } else {
                    format!("{namespace}/{name}")
                };
                Ok(ResolvedNode {
                    exec,
                    node_name,
                    host: node.host.as_deref().map(sub).transpose()?,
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

#[cfg(test)]
mod tests {
    use super::*;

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
