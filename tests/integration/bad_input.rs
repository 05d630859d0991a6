//! Bad input is counted, never fatal: NaN and infinite values, a robot whose time goes
//! backwards, duplicate time stamps, an unknown object kind in a JSON message, and
//! late records. Every run keeps read = accepted + rejected.

use jointplan_dataflows::run::{run, RunOptions, SourceItem};
use jointplan_dataflows::Config;
use jointplan_schemas::decode::observation_from_json;
use jointplan_schemas::{Observation, Pose2};

fn obs(robot: &str, t_s: f64, x: f64) -> Observation {
    let mut o = Observation::new(robot, 1_000_000_000_000 + (t_s * 1e9) as i64);
    o.pose = Some(Pose2::new(x, 0.0, 0.0));
    o
}

#[test]
fn every_bad_record_is_counted_with_its_reason() {
    let mut items: Vec<SourceItem> = (0..40)
        .map(|k| SourceItem::Observation(obs("r1", k as f64 * 0.5, k as f64 * 0.1)))
        .collect();
    // NaN, infinite, backwards, duplicate.
    items.push(SourceItem::Observation(obs("r1", 30.0, f64::NAN)));
    items.push(SourceItem::Observation(obs("r1", 30.5, f64::INFINITY)));
    items.push(SourceItem::Observation(obs("r1", 31.0, 1.0)));
    items.push(SourceItem::Observation(obs("r1", 31.0, 1.0)));
    items.push(SourceItem::Observation(obs("r2", 31.0, 1.0)));
    // A message with an unknown object kind, decoded as a reader would.
    let bad = br#"{"robot":"r1","t_ns":1,"detections":[{"object_id":"x","kind":"ufo","measurement":{"type":"range_bearing","range_m":1.0,"bearing_rad":0.0}}]}"#;
    let reason = observation_from_json(bad).expect_err("unknown kind is rejected");
    items.push(SourceItem::Rejected(reason));
    // Time going backwards for r2, and a record far behind everything (late).
    items.push(SourceItem::Observation(obs("r2", 30.0, 1.0)));
    let mut late = obs("r3", 0.0, 0.0);
    late.t_ns -= 1_000_000_000;
    items.push(SourceItem::Observation(late));
    let n = items.len() as u64;

    let config = Config {
        allowed_lateness_ms: 1_000,
        ..Config::default()
    };
    let out = run(
        items.into_iter(),
        RunOptions {
            config,
            ..RunOptions::default()
        },
    )
    .expect("runs");
    let c = &out.counts;
    assert_eq!(c.read(), n);
    assert_eq!(c.read(), c.accepted() + c.rejected());
    let by = c.by_reason();
    assert_eq!(by.get("non-finite pose"), Some(&2), "{by:?}");
    assert_eq!(by.get("duplicate time stamp"), Some(&1), "{by:?}");
    assert_eq!(by.get("time went backwards"), Some(&1), "{by:?}");
    assert_eq!(by.get("unknown object kind `ufo`"), Some(&1), "{by:?}");
    assert_eq!(by.get("later than allowed lateness"), Some(&1), "{by:?}");
    assert_eq!(c.accepted(), 42);
}
