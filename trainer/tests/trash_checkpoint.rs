//! The committed pretrained GMAH (`checkpoints/gmah_trash/`, see its RECIPE.md) still loads and
//! still reaches the figure on 100 evaluation episodes (T = 128): >= 9.5 of 10 trash
//! delivered on average, all 10 in >= 80% of episodes, cleared episodes <= 64 steps on average.
//! The evaluation is deterministic (same seed, same numbers), so a change to loading or
//! inference that alters behaviour shows up here.

use std::path::PathBuf;

use gmah_trainer::trash::deploy::{Pipeline, TeamEvaluator};
use gmah_trainer::trash::eval::report;

fn committed() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../checkpoints/gmah_trash")
}

#[test]
fn committed_gmah_reaches_the_figure() {
    let p = Pipeline::load(&committed()).expect("checkpoints/gmah_trash loads");
    assert_eq!(p.stage, "mix", "the committed pipeline is fine-tuned");
    assert!(p.mixer.is_some());
    let ev = TeamEvaluator::new(&p, p.default_mode(12345));
    let eps = ev.evaluate(100, 12345).unwrap();
    let r = report("committed", 12345, &eps);
    println!("{}", r.line());
    assert!(r.trash_delivered >= 9.5, "{}", r.line());
    assert!(r.full_clear_rate >= 0.8, "{}", r.line());
    assert!(r.cleared_episode_length <= 64.0, "{}", r.line());
    // A random team gets about -4.46 (SPEC §3.5).
    assert!(r.team_return > 0.0, "{}", r.line());
    // Deterministic: the same evaluation again gives the same episodes.
    assert_eq!(eps[..10], ev.evaluate(10, 12345).unwrap()[..]);
}
