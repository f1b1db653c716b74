//! The committed pretrained GMAH (`checkpoints/gmah_trash/`, see its RECIPE.md) still loads and
//! still reaches its figures on 100 evaluation episodes (T = 128), with a margin for the small
//! sample: team return >= 7.3 (issue 13's goal), all 10 trash in >= 99% of episodes, <= 1.2
//! collisions and cleared episodes <= 39 steps on average (1000 episodes: 7.744, 99.9%, 0.71,
//! 37.4; issue 13's goals for those two are <= 1.0 and <= 38 over 1000 episodes).
//! The evaluation is deterministic (same seed, same numbers), so a change to loading or
//! inference that alters behaviour shows up here.

use std::path::PathBuf;

use gmah_trainer::envs::trash::eval::report;
use gmah_trainer::gmah::trash::deploy::{Pipeline, TeamEvaluator};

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
    assert!(r.team_return >= 7.3, "{}", r.line());
    assert!(r.full_clear_rate >= 0.99, "{}", r.line());
    assert!(r.collisions <= 1.2, "{}", r.line());
    assert!(r.cleared_episode_length <= 39.0, "{}", r.line());
    // Deterministic: the same evaluation again gives the same episodes.
    assert_eq!(eps[..10], ev.evaluate(10, 12345).unwrap()[..]);
}
