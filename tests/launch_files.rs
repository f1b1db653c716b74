//! Every launch file in launch_configs/ has a `.launch.xml` twin with the same arguments, nodes
//! and parameters; every command line it produces parses; every params file it names is a valid
//! ROS 2 params file for the node that reads it.

use std::collections::BTreeMap;
use std::path::PathBuf;

use gmah_nodes::launch::LaunchFile;
use gmah_nodes::params::Params;
use gmah_nodes::ros_args::{ParamSource, RosArgs};

fn configs() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("launch_configs")
}

#[test]
fn every_yaml_launch_file_has_an_equivalent_xml_twin() {
    let mut yamls: Vec<PathBuf> = std::fs::read_dir(configs())
        .expect("launch_configs/")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    yamls.sort();
    assert!(!yamls.is_empty(), "no launch files in launch_configs/");
    for yaml in yamls {
        let stem = yaml
            .file_stem()
            .expect("file name")
            .to_string_lossy()
            .to_string();
        let xml = configs().join(format!("{stem}.launch.xml"));
        assert!(
            xml.is_file(),
            "{} has no twin {}",
            yaml.display(),
            xml.display()
        );
        let a = LaunchFile::load(&yaml).unwrap_or_else(|e| panic!("{e}"));
        let b = LaunchFile::load(&xml).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(a.args, b.args, "{stem}: arguments differ");
        assert_eq!(a.nodes, b.nodes, "{stem}: nodes differ");
        // Both resolve to the same command lines.
        let none = BTreeMap::new();
        let ra = a
            .resolve(&none)
            .unwrap_or_else(|e| panic!("{stem}.yaml: {e}"));
        let rb = b
            .resolve(&none)
            .unwrap_or_else(|e| panic!("{stem}.launch.xml: {e}"));
        assert_eq!(ra, rb);
    }
}

#[test]
fn default_launch_resolves_to_valid_node_command_lines() {
    let file = LaunchFile::load(&configs().join("default.yaml")).expect("default.yaml");
    let mut args = BTreeMap::new();
    args.insert("episodes".to_string(), "4".to_string());
    args.insert("seed".to_string(), "9".to_string());
    let nodes = file.resolve(&args).expect("resolve");
    let execs: Vec<&str> = nodes.iter().map(|n| n.exec.as_str()).collect();
    assert_eq!(
        execs,
        [
            "sim_node",
            "coordinator_node",
            "robot_node",
            "robot_node",
            "robot_node"
        ]
    );
    assert!(nodes[0].required, "the sim ends the launch");
    assert!(nodes[2..].iter().all(|n| n.respawn), "robots respawn");
    for (i, node) in nodes.iter().enumerate() {
        let ros =
            RosArgs::parse(node.argv.clone()).unwrap_or_else(|e| panic!("{}: {e}", node.exec));
        let ns = ros.namespace.clone().unwrap_or_else(|| "/".into());
        let name = ros.node_name.clone().expect("every node is named");
        let fqn = if ns == "/" {
            format!("/{name}")
        } else {
            format!("{ns}/{name}")
        };
        for source in &ros.param_sources {
            if let ParamSource::File(f) = source {
                assert!(f.is_file(), "{fqn}: params file {} missing", f.display());
            }
        }
        let params =
            Params::resolve(&ros.param_sources, &fqn).unwrap_or_else(|e| panic!("{fqn}: {e}"));
        assert_eq!(params.get::<u64>("seed").expect("seed"), Some(9), "{fqn}");
        match node.exec.as_str() {
            "sim_node" => {
                assert_eq!(params.get::<u32>("episodes").expect("episodes"), Some(4));
                assert_eq!(
                    params.get::<f64>("action_timeout_ms").expect("ms"),
                    Some(250.0)
                );
            }
            "robot_node" => {
                assert_eq!(
                    params.get::<u8>("agent_id").expect("agent id"),
                    Some((i - 2) as u8)
                );
                assert_eq!(ns, format!("/robot_{}", i - 2));
                assert_eq!(
                    params.get::<String>("policy").expect("policy").as_deref(),
                    Some("gmah")
                );
                let checkpoint: String = params.require("checkpoint").expect("checkpoint");
                assert!(
                    PathBuf::from(&checkpoint).join("low/meta.json").is_file(),
                    "the default launch's checkpoint {checkpoint} is not a pipeline folder"
                );
                assert_eq!(
                    params.get::<f64>("subgoal_timeout_ms").expect("ms"),
                    Some(50.0)
                );
            }
            "coordinator_node" => {
                assert_eq!(params.get::<u32>("subgoal_interval").expect("C"), Some(16));
            }
            other => panic!("unexpected node {other}"),
        }
    }
}
