//! Incremental semantics: the final revision equals a batch computation over the
//! whole log, with 1 and 2 workers, also when clustering windows are kept; 2 workers give exactly the plan of 1; applying the
//! revisions in order rebuilds the plan at every re-clustering boundary, which equals
//! a fresh run over the observations up to that boundary. Leaves out multi-process
//! runs (same code path as threads, through timely's cluster mode).

use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_schemas::{Observation, Plan, Pose2};
use jointplan_tests::{batch, canonical, run_with};
use proptest::prelude::*;

fn trial(t: u8, seed: u64) -> (Vec<Observation>, Config) {
    let sim = simulate(&SimConfig::trial(t, seed)).expect("simulates");
    let config = Config {
        task: Some(sim.task),
        ..Config::default()
    };
    (sim.observations, config)
}

macro_rules! workers_test {
    ($name:ident, |$w:ident| $body:block) => {
        mod $name {
            #[allow(unused_imports)]
            use super::*;
            #[test]
            fn one_worker() {
                let $w: usize = 1;
                $body
            }
            #[test]
            fn two_workers() {
                let $w: usize = 2;
                $body
            }
        }
    };
}

workers_test!(final_revision_equals_batch, |workers| {
    let (obs, config) = trial(4, 5);
    let incremental = run_with(&obs, &config, workers);
    let one_shot = run_with(&obs, &batch(&config), workers);
    assert!(
        incremental.stats.reclusterings > 10,
        "re-clustered on a cadence"
    );
    assert_eq!(one_shot.stats.reclusterings, 1, "batch clusters once");
    assert_eq!(canonical(&incremental.plan), canonical(&one_shot.plan));
    // The last revision's plan, rebuilt from differences, is the final plan.
    let mut rebuilt = Plan::empty();
    for r in &incremental.revisions {
        rebuilt.apply(r);
    }
    assert_eq!(rebuilt, incremental.plan);
});

workers_test!(kept_windows_give_the_batch_plan, |workers| {
    // Windows of 30 s: several are over, and kept, long before the end.
    let (obs, mut config) = trial(4, 5);
    config.segment.window_ms = Some(30_000);
    let incremental = run_with(&obs, &config, workers);
    let one_shot = run_with(&obs, &batch(&config), workers);
    assert!(
        incremental.stats.windows_kept >= 4,
        "{:?}",
        incremental.stats
    );
    assert_eq!(one_shot.stats.windows_kept, 0);
    assert_eq!(canonical(&incremental.plan), canonical(&one_shot.plan));
});

#[test]
fn two_workers_give_the_plan_of_one() {
    let (obs, config) = trial(1, 2);
    let one = run_with(&obs, &config, 1);
    let two = run_with(&obs, &config, 2);
    assert_eq!(one.plan, two.plan);
    assert_eq!(one.revisions.len(), two.revisions.len());
    assert_eq!(one.counts, two.counts);
}

workers_test!(revised_judgements_give_the_batch_plan, |workers| {
    // Two boxes in turn: the drive away from the first delivery is judged Dock, then
    // revised once the robot sets out searching. Windows of 30 s are kept long before
    // the revisions reach back into them.
    let mut sim_config = SimConfig {
        seed: 2,
        ..SimConfig::default()
    };
    sim_config.variation.later_boxes = 1;
    let sim = simulate(&sim_config).expect("simulates");
    let mut config = Config {
        task: Some(sim.task),
        ..Config::default()
    };
    config.segment.window_ms = Some(30_000);
    let options = |config: &Config| jointplan_dataflows::run::RunOptions {
        config: config.clone(),
        timely_args: vec!["-w".into(), workers.to_string()],
        export: true,
        ..jointplan_dataflows::run::RunOptions::default()
    };
    let source = || {
        sim.observations
            .clone()
            .into_iter()
            .map(jointplan_dataflows::run::SourceItem::Observation)
    };
    let incremental = jointplan_dataflows::run::run(source(), options(&config)).expect("runs");
    let one_shot = jointplan_dataflows::run::run(source(), options(&batch(&config))).expect("runs");
    let revised = incremental
        .exports
        .as_ref()
        .expect("exported")
        .coherences
        .iter()
        .filter(|c| c.revised)
        .count();
    assert!(revised > 20, "{revised} judgements revised");
    assert!(
        incremental.stats.windows_kept >= 4,
        "{:?}",
        incremental.stats
    );
    assert_eq!(canonical(&incremental.plan), canonical(&one_shot.plan));
    let mut rebuilt = Plan::empty();
    for r in &incremental.revisions {
        rebuilt.apply(r);
    }
    assert_eq!(rebuilt, incremental.plan);
});

/// Random observation streams: two robots wandering, sometimes seeing each other.
fn random_stream() -> impl Strategy<Value = Vec<Observation>> {
    prop::collection::vec((-0.3f64..0.5, -0.6f64..0.6, any::<bool>()), 20..90).prop_map(|steps| {
        let mut out = Vec::new();
        let mut poses = [Pose2::new(0.0, 0.0, 0.0), Pose2::new(3.0, 0.0, 3.1)];
        for (k, (v, w, sees)) in steps.into_iter().enumerate() {
            for (i, robot) in ["a", "b"].into_iter().enumerate() {
                let p = &mut poses[i];
                p.theta += w;
                p.x += v * p.theta.cos();
                p.y += v * p.theta.sin();
                let mut o = Observation::new(robot, 1_000_000_000_000 + k as i64 * 500_000_000);
                o.pose = Some(*p);
                if sees {
                    o.detections.push(jointplan_schemas::Detection {
                        object_id: if i == 0 { "b".into() } else { "a".into() },
                        kind: jointplan_schemas::ObjectKind::Robot,
                        measurement: jointplan_schemas::Measurement::RangeBearing {
                            range_m: 1.0,
                            bearing_rad: 0.1,
                        },
                    });
                }
                out.push(o);
            }
        }
        out
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 6, ..ProptestConfig::default() })]

    #[test]
    fn revisions_rebuild_every_snapshot(obs in random_stream(), window_s in prop::sample::select(vec![0u64, 10, 300])) {
        // Windows of 10 s are kept while the stream (10 to 45 s) goes on; 300 s is
        // the default (one window here); 0 is the whole history.
        let mut config = Config::default();
        config.segment.recluster_every_ms = Some(5_000);
        config.segment.window_ms = (window_s > 0).then_some(window_s * 1_000);
        let full = run_with(&obs, &config, 1);
        let mut rebuilt = Plan::empty();
        let mut revisions = full.revisions.iter().peekable();
        let first_ms = obs[0].t_ns / 1_000_000;
        let last_ms = obs[obs.len() - 1].t_ns / 1_000_000;
        let mut boundary = (first_ms / 5_000 + 1) * 5_000;
        while boundary <= last_ms {
            while let Some(r) = revisions.next_if(|r| r.t_ns <= boundary * 1_000_000) {
                rebuilt.apply(r);
            }
            let prefix: Vec<Observation> =
                obs.iter().filter(|o| o.t_ns / 1_000_000 <= boundary).cloned().collect();
            let fresh = run_with(&prefix, &config, 1);
            prop_assert_eq!(canonical(&rebuilt), canonical(&fresh.plan), "at boundary {} ms", boundary);
            boundary += 5_000;
        }
        for r in revisions {
            rebuilt.apply(r);
        }
        prop_assert_eq!(&rebuilt, &full.plan);
    }
}
