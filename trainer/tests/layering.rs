//! The trainer's module layering (issue 12; `src/lib.rs` documents it): every top-level module
//! imports only from the layers below it, so there are no import cycles and nothing below the
//! command line imports it. The test reads every source file and checks each `crate::<module>`
//! path outside comments against the layer table.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Layers from the bottom up; a module may import from its own layer's modules only when they
/// are listed as allowed below, and from any lower layer.
const LAYERS: [&[&str]; 9] = [
    &["error", "malloc_tuning"],
    &["core", "plot"],
    &["pool"],
    &["harness", "stats", "rliable"],
    &["rollout"],
    &["envs"],
    &["algos", "gmah"],
    &["registry", "bench_update"],
    &["cli", "experiment"],
];

/// Same-layer imports that are allowed (from, to): GMAH's stages train with the PPO update,
/// the CLI dispatches the experiment commands, and the statistics read the CSV logs.
const SAME_LAYER: [(&str, &str); 3] = [
    ("gmah", "algos"),
    ("cli", "experiment"),
    ("stats", "harness"),
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The `crate::<name>` modules a line of code names (comments skipped).
fn crate_paths(line: &str) -> Vec<String> {
    let code = line.split("//").next().unwrap_or("");
    let mut names = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let after = &rest[i + "crate::".len()..];
        let name: String = after
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        if !name.is_empty() {
            names.push(name);
        }
        rest = after;
    }
    names
}

#[test]
fn every_module_imports_only_from_lower_layers() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut violations = BTreeSet::new();
    let mut seen_modules = BTreeSet::new();
    for file in &files {
        let rel = file.strip_prefix(&src).unwrap();
        let first = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let module = first.trim_end_matches(".rs").to_string();
        if module == "lib" || module == "bin" {
            continue;
        }
        seen_modules.insert(module.clone());
        let Some(from) = layer_of(&module) else {
            violations.insert(format!(
                "{}: module `{module}` is in no layer",
                rel.display()
            ));
            continue;
        };
        let text = std::fs::read_to_string(file).unwrap();
        for (k, line) in text.lines().enumerate() {
            if line.trim_start().starts_with("//") {
                continue;
            }
            for target in crate_paths(line) {
                if target == module || matches!(target.as_str(), "Result" | "TrainerError") {
                    continue;
                }
                let Some(to) = layer_of(&target) else {
                    violations.insert(format!(
                        "{}:{}: unknown module `{target}`",
                        rel.display(),
                        k + 1
                    ));
                    continue;
                };
                let allowed = to < from
                    || (to == from && SAME_LAYER.contains(&(module.as_str(), target.as_str())));
                if !allowed {
                    violations.insert(format!(
                        "{}:{}: `{module}` (layer {from}) imports `{target}` (layer {to})",
                        rel.display(),
                        k + 1
                    ));
                }
            }
        }
    }
    assert!(
        violations.is_empty(),
        "layering violations:\n{}",
        violations.into_iter().collect::<Vec<_>>().join("\n")
    );
    // The table covers the real tree, not an imagined one.
    for name in [
        "core",
        "harness",
        "envs",
        "algos",
        "gmah",
        "registry",
        "cli",
        "experiment",
    ] {
        assert!(
            seen_modules.contains(name),
            "module `{name}` not found under src/"
        );
    }
}

#[test]
fn the_checker_sees_paths_and_skips_comments() {
    assert_eq!(crate_paths("use crate::algos::ppo::{a, b};"), ["algos"]);
    assert_eq!(
        crate_paths("let x = crate::envs::trash::make_env(&c)?; // crate::cli"),
        ["envs"]
    );
    assert!(crate_paths("/// see [`crate::cli`]").is_empty());
}
