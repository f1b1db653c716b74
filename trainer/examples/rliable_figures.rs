//! Prints `gmah_trainer::rliable`'s figures for score sets read from a JSON file, as JSON, so
//! `scripts/check_rliable.py` can compare them with the `rliable` Python package on the same
//! inputs. Usage: `cargo run --release -p gmah_trainer --example rliable_figures -- IN.json`.
//!
//! Input: `{"reps", "seed", "confidence", "gamma", "cases": [{"name", "x", "y", "taus"}]}` with
//! `x` and `y` as `num_runs x num_tasks` matrices. Output, per case: the aggregates and the
//! performance profile of `x` and of `y`, and P(X > Y), each with its bootstrap interval.

use std::process::ExitCode;

use anyhow::Context;
use gmah_trainer::rliable::{self, Aggregates, Bootstrap, Estimate, Profile, Scores};
use serde::{Deserialize, Serialize};

#[derive(Deserialize)]
struct Input {
    reps: usize,
    seed: u64,
    confidence: f64,
    gamma: f64,
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    x: Vec<Vec<f64>>,
    y: Vec<Vec<f64>>,
    taus: Vec<f64>,
}

#[derive(Serialize)]
struct Method {
    aggregates: Aggregates,
    profile: Profile,
}

#[derive(Serialize)]
struct CaseOut {
    name: String,
    x: Method,
    y: Method,
    poi: Estimate,
}

fn method(s: &Scores, taus: &[f64], gamma: f64, bs: &Bootstrap) -> anyhow::Result<Method> {
    Ok(Method {
        aggregates: rliable::aggregates(s, gamma, bs)?,
        profile: rliable::performance_profile(s, taus, bs)?,
    })
}

fn run(path: &str) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {path}"))?;
    let input: Input = serde_json::from_str(&text).with_context(|| format!("parsing {path}"))?;
    let bs = Bootstrap {
        reps: input.reps,
        confidence: input.confidence,
        seed: input.seed,
    };
    let mut out = Vec::new();
    for c in &input.cases {
        let ctx = |which: &str| format!("case `{}`, {which}", c.name);
        let x = Scores::new(&c.x).with_context(|| ctx("x"))?;
        let y = Scores::new(&c.y).with_context(|| ctx("y"))?;
        out.push(CaseOut {
            name: c.name.clone(),
            x: method(&x, &c.taus, input.gamma, &bs).with_context(|| ctx("x"))?,
            y: method(&y, &c.taus, input.gamma, &bs).with_context(|| ctx("y"))?,
            poi: rliable::probability_of_improvement_ci(&x, &y, &bs)
                .with_context(|| ctx("P(X > Y)"))?,
        });
    }
    println!("{}", serde_json::json!({ "cases": out }));
    Ok(())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let [_, path] = args.as_slice() else {
        eprintln!("usage: rliable_figures IN.json");
        return ExitCode::from(2);
    };
    match run(path) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
