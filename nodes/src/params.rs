//! Node parameters from ROS 2 params files and `-p` overrides (SPEC 4.3).
//!
//! A params file maps node names to `ros__parameters`:
//! ```yaml
//! /**:                       # every node
//!   ros__parameters:
//!     action_timeout_ms: 250
//! /robot_0/robot:            # one node, by fully-qualified name (`robot_0/robot` also works)
//!   ros__parameters:
//!     agent_id: 0
//!     policy: {kind: random} # nested maps flatten to `policy.kind`
//! ```
//! Keys may use rcl's wildcards: `*` matches within one name segment, `**` any number of
//! segments. All matching sections apply, in file order.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde_yaml::Value;

use crate::ros_args::ParamSource;

/// Errors in params files or parameter values.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    #[error("cannot read params file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("params file {path} is not valid YAML: {source}")]
    Yaml {
        path: PathBuf,
        source: serde_yaml::Error,
    },
    #[error("params file {path}: {reason}")]
    Layout { path: PathBuf, reason: String },
    #[error("parameter `{name}` = {value}: {reason}")]
    Type {
        name: String,
        value: String,
        reason: String,
    },
    #[error("parameter `{0}` is required (give it with `-p {0}:=VALUE` or in a params file)")]
    Missing(String),
}

/// The resolved parameters of one node: name -> (value, where it came from).
#[derive(Debug, Clone, Default)]
pub struct Params {
    values: BTreeMap<String, (Value, String)>,
}

impl Params {
    /// Applies `sources` in order for the node whose fully-qualified name is `fqn`
    /// (e.g. `/robot_0/robot`). Relative params-file paths are taken as given (the caller's
    /// working directory), like rcl.
    pub fn resolve(sources: &[ParamSource], fqn: &str) -> Result<Params, ParamsError> {
        let mut params = Params::default();
        for source in sources {
            match source {
                ParamSource::Override { name, value } => {
                    params.set(name, value.clone(), "-p".to_string());
                }
                ParamSource::File(path) => params.load_file(path, fqn)?,
            }
        }
        Ok(params)
    }

    /// Sets a parameter (later sets win).
    pub fn set(&mut self, name: &str, value: Value, origin: String) {
        self.values.insert(name.to_string(), (value, origin));
    }

    fn load_file(&mut self, path: &Path, fqn: &str) -> Result<(), ParamsError> {
        let text = std::fs::read_to_string(path).map_err(|source| ParamsError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        self.load_str(&text, path, fqn)
    }

    /// Loads a params document (`path` only names it in errors).
    pub fn load_str(&mut self, text: &str, path: &Path, fqn: &str) -> Result<(), ParamsError> {
        let layout = |reason: String| ParamsError::Layout {
            path: path.to_path_buf(),
            reason,
        };
        let doc: Value = serde_yaml::from_str(text).map_err(|source| ParamsError::Yaml {
            path: path.to_path_buf(),
            source,
        })?;
        let Value::Mapping(nodes) = doc else {
            return Err(layout(
                "the top level must map node names to `ros__parameters`".into(),
            ));
        };
        for (key, section) in nodes {
            let Value::String(pattern) = key else {
                return Err(layout(format!("node key {key:?} is not a string")));
            };
            let Value::Mapping(mut section) = section else {
                return Err(layout(format!("`{pattern}` must hold `ros__parameters:`")));
            };
            let Some(body) = section.remove("ros__parameters") else {
                return Err(layout(format!("`{pattern}` has no `ros__parameters:` key")));
            };
            if let Some(other) = section.keys().next() {
                return Err(layout(format!(
                    "`{pattern}`: unexpected key {other:?} next to `ros__parameters`"
                )));
            }
            if !node_pattern_matches(&pattern, fqn) {
                continue;
            }
            let origin = format!("{}[{pattern}]", path.display());
            let mut flat = Vec::new();
            flatten("", body, &mut flat).map_err(layout)?;
            for (name, value) in flat {
                self.set(&name, value, origin.clone());
            }
        }
        Ok(())
    }

    /// A typed parameter, `None` when unset.
    pub fn get<T: DeserializeOwned>(&self, name: &str) -> Result<Option<T>, ParamsError> {
        let Some((value, origin)) = self.values.get(name) else {
            return Ok(None);
        };
        serde_yaml::from_value(value.clone())
            .map(Some)
            .map_err(|e| ParamsError::Type {
                name: name.to_string(),
                value: format!("{} (from {origin})", yaml_inline(value)),
                reason: e.to_string(),
            })
    }

    /// A typed parameter with a default.
    pub fn get_or<T: DeserializeOwned>(&self, name: &str, default: T) -> Result<T, ParamsError> {
        Ok(self.get(name)?.unwrap_or(default))
    }

    /// A typed parameter that must be set.
    pub fn require<T: DeserializeOwned>(&self, name: &str) -> Result<T, ParamsError> {
        self.get(name)?
            .ok_or_else(|| ParamsError::Missing(name.to_string()))
    }

    /// Parameters set but not in `known` (likely typos), with where they came from.
    /// `use_sim_time` (set by launch tools for every node) is always known.
    pub fn unknown(&self, known: &[&str]) -> Vec<String> {
        self.values
            .iter()
            .filter(|(name, _)| name.as_str() != "use_sim_time" && !known.contains(&name.as_str()))
            .map(|(name, (_, origin))| format!("{name} (from {origin})"))
            .collect()
    }

    /// Every parameter with its value (sorted by name).
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Value)> {
        self.values.iter().map(|(n, (v, _))| (n.as_str(), v))
    }

    /// Every parameter as `name: value` (sorted), for the start-up log.
    pub fn describe(&self) -> String {
        self.values
            .iter()
            .map(|(name, (value, _))| format!("{name}={}", yaml_inline(value)))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

fn yaml_inline(value: &Value) -> String {
    serde_json::to_string(value).unwrap_or_else(|_| format!("{value:?}"))
}

/// Flattens nested maps into dotted names (`policy: {kind: x}` -> `policy.kind`).
fn flatten(prefix: &str, value: Value, out: &mut Vec<(String, Value)>) -> Result<(), String> {
    match value {
        Value::Mapping(map) => {
            for (key, value) in map {
                let Value::String(key) = key else {
                    return Err(format!(
                        "parameter name {key:?} under `{prefix}` is not a string"
                    ));
                };
                let name = if prefix.is_empty() {
                    key
                } else {
                    format!("{prefix}.{key}")
                };
                flatten(&name, value, out)?;
            }
            Ok(())
        }
        leaf if prefix.is_empty() => Err(format!(
            "`ros__parameters` must be a map of parameters, found {leaf:?}"
        )),
        leaf => {
            out.push((prefix.to_string(), leaf));
            Ok(())
        }
    }
}

/// Whether a params-file node key (`/**`, `/robot_*/robot`, `robot`, `/robot_0/robot`) selects
/// the node `fqn`. A key without a leading `/` is taken as absolute, like rcl.
pub fn node_pattern_matches(pattern: &str, fqn: &str) -> bool {
    let pattern = pattern.trim_start_matches('/');
    let fqn = fqn.trim_start_matches('/');
    let pat: Vec<&str> = pattern.split('/').filter(|s| !s.is_empty()).collect();
    let name: Vec<&str> = fqn.split('/').filter(|s| !s.is_empty()).collect();
    if pat.len() == 1 && pat[0] != "**" && !pat[0].contains('*') {
        // A bare node name selects that node in any namespace (`robot` matches /robot_0/robot),
        // as a convenience; rcl would need `/**/robot`.
        return name.last() == Some(&pat[0]);
    }
    segments_match(&pat, &name)
}

fn segments_match(pat: &[&str], name: &[&str]) -> bool {
    match pat.split_first() {
        None => name.is_empty(),
        Some((&"**", rest)) => (0..=name.len()).any(|skip| segments_match(rest, &name[skip..])),
        Some((seg, rest)) => match name.split_first() {
            Some((first, tail)) => glob_segment(seg, first) && segments_match(rest, tail),
            None => false,
        },
    }
}

/// `*` within one segment matches any run of characters.
fn glob_segment(pattern: &str, text: &str) -> bool {
    match pattern.split_once('*') {
        None => pattern == text,
        Some((head, tail)) => {
            let Some(rest) = text.strip_prefix(head) else {
                return false;
            };
            (0..=rest.len())
                .filter(|&i| rest.is_char_boundary(i))
                .any(|i| glob_segment(tail, &rest[i..]))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"
/**:
  ros__parameters:
    action_timeout_ms: 250
    policy:
      kind: random
      seed: 1
/robot_*/robot:
  ros__parameters:
    subgoal_timeout_ms: 40
/robot_1/robot:
  ros__parameters:
    agent_id: 1
    policy:
      seed: 7
sim:
  ros__parameters:
    episodes: 3
"#;

    fn load(fqn: &str) -> Params {
        let mut params = Params::default();
        params
            .load_str(FILE, Path::new("test.yaml"), fqn)
            .expect("valid params file");
        params
    }

    #[test]
    fn sections_apply_by_node_name_in_file_order() {
        let robot = load("/robot_1/robot");
        assert_eq!(robot.get::<u8>("agent_id").expect("u8"), Some(1));
        assert_eq!(robot.get::<u64>("policy.seed").expect("u64"), Some(7));
        assert_eq!(
            robot.get::<String>("policy.kind").expect("str").as_deref(),
            Some("random")
        );
        assert_eq!(
            robot.get::<f64>("subgoal_timeout_ms").expect("f64"),
            Some(40.0)
        );
        assert_eq!(robot.get::<u32>("episodes").expect("u32"), None);

        let sim = load("/sim");
        assert_eq!(sim.get::<u32>("episodes").expect("u32"), Some(3));
        assert_eq!(sim.get::<u64>("action_timeout_ms").expect("u64"), Some(250));
        assert_eq!(sim.get::<u64>("subgoal_timeout_ms").expect("u64"), None);
    }

    #[test]
    fn overrides_apply_in_command_line_order() {
        let dir = std::env::temp_dir().join(format!("gmah_params_{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let file = dir.join("p.yaml");
        std::fs::write(&file, FILE).expect("write params file");
        let sources = vec![
            ParamSource::Override {
                name: "agent_id".into(),
                value: Value::from(9),
            },
            ParamSource::File(file.clone()),
            ParamSource::Override {
                name: "policy.seed".into(),
                value: Value::from(11),
            },
        ];
        let params = Params::resolve(&sources, "/robot_1/robot").expect("resolve");
        assert_eq!(
            params.get::<u8>("agent_id").expect("u8"),
            Some(1),
            "file after -p wins"
        );
        assert_eq!(params.get::<u64>("policy.seed").expect("u64"), Some(11));
        std::fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn type_errors_and_missing_values_name_the_parameter() {
        let robot = load("/robot_1/robot");
        let err = robot.get::<u8>("policy.kind").unwrap_err().to_string();
        assert!(
            err.contains("policy.kind") && err.contains("test.yaml"),
            "{err}"
        );
        let err = robot.require::<u8>("nope").unwrap_err().to_string();
        assert!(err.contains("`nope` is required"), "{err}");
        assert_eq!(
            robot.unknown(&[
                "agent_id",
                "policy.kind",
                "policy.seed",
                "action_timeout_ms"
            ]),
            vec!["subgoal_timeout_ms (from test.yaml[/robot_*/robot])".to_string()]
        );
    }

    #[test]
    fn malformed_files_are_refused() {
        let mut p = Params::default();
        for bad in [
            "- a\n- b\n",
            "/**:\n  params: {}\n",
            "/**:\n  ros__parameters: 3\n",
            "/**:\n  ros__parameters: {}\n  extra: 1\n",
            "/**: [\n",
        ] {
            assert!(
                p.load_str(bad, Path::new("bad.yaml"), "/sim").is_err(),
                "accepted {bad:?}"
            );
        }
    }

    #[test]
    fn node_patterns() {
        assert!(node_pattern_matches("/**", "/robot_0/robot"));
        assert!(node_pattern_matches("/**", "/sim"));
        assert!(node_pattern_matches("/**/robot", "/robot_0/robot"));
        assert!(node_pattern_matches("/robot_*/robot", "/robot_12/robot"));
        assert!(!node_pattern_matches("/robot_*/robot", "/sim"));
        assert!(node_pattern_matches("robot_0/robot", "/robot_0/robot"));
        assert!(!node_pattern_matches("/robot_0/robot", "/robot_1/robot"));
        assert!(node_pattern_matches("robot", "/robot_3/robot"));
        assert!(node_pattern_matches("/*", "/sim"));
        assert!(!node_pattern_matches("/*", "/robot_0/robot"));
    }
}
