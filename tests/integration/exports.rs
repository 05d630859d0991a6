//! The exported streams name what the pipeline carries by id: every remembered object
//! and every event comes out under the names the input gave, with the same records
//! from one worker and from two. Checked against the input itself: a remembered object
//! in view at a tick is one the robot detected in that observation, and each such
//! object of a kind in the event table is one event.

use std::collections::{BTreeMap, BTreeSet};

use jointplan_dataflows::run::{run, Exports, RunOptions, SourceItem};
use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_schemas::Observation;

fn exports(observations: Vec<Observation>, config: &Config, workers: usize) -> Exports {
    let options = RunOptions {
        config: config.clone(),
        timely_args: vec!["-w".into(), workers.to_string()],
        export: true,
        ..RunOptions::default()
    };
    // The source runs on a worker thread: it owns its records.
    let source = observations.into_iter().map(SourceItem::Observation);
    run(source, options)
        .expect("runs")
        .exports
        .expect("exported")
}

#[test]
fn exported_objects_and_events_carry_the_inputs_names() {
    // Two robots that see boxes and each other.
    let sim = simulate(&SimConfig::trial(3, 4)).expect("simulates");
    let config = Config {
        task: Some(sim.task.clone()),
        ..Config::default()
    };
    let one = exports(sim.observations.clone(), &config, 1);

    // What each robot detected at each of its ticks, by name.
    let mut detected: BTreeMap<(&str, i64), BTreeSet<&str>> = BTreeMap::new();
    for o in &sim.observations {
        let names = o.detections.iter().map(|d| d.object_id.as_str());
        detected
            .entry((o.robot.as_str(), o.t_ns))
            .or_default()
            .extend(names);
    }
    let robots: BTreeSet<&str> = sim.observations.iter().map(|o| o.robot.as_str()).collect();
    let objects: BTreeSet<&str> = detected.values().flatten().copied().collect();

    assert!(one.percepts.iter().filter(|p| p.in_view).count() > 100);
    for p in &one.percepts {
        assert!(robots.contains(p.robot.as_str()), "{p:?}");
        assert!(objects.contains(p.object_id.as_str()), "{p:?}");
        if p.in_view {
            let seen = &detected[&(p.robot.as_str(), p.t_ns)];
            assert!(
                seen.contains(p.object_id.as_str()),
                "{p:?} not detected then"
            );
        }
    }
    let table = &config.events;
    let tagged = one
        .percepts
        .iter()
        .filter(|p| p.in_view && table.lookup(p.kind).is_some())
        .count();
    assert_eq!(one.events.len(), tagged);
    assert!(one.events.iter().any(|e| e.kind == "SEESROBOT"));
    for e in &one.events {
        assert!(robots.contains(e.observer.as_str()), "{e:?}");
        assert!(detected[&(e.observer.as_str(), e.t_ns)].contains(e.subject.as_str()));
        assert!(table.rules.iter().any(|r| r.kind == e.kind), "{e:?}");
    }

    let two = exports(sim.observations.clone(), &config, 2);
    assert_eq!(one.percepts, two.percepts);
    assert_eq!(one.events, two.events);
}
