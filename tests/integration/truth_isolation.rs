//! Ground truth never reaches the recognizer: a simulated MCAP holds only observation
//! channels (and the a priori task map), and replaying it gives the same plan whether
//! or not the truth CSV sits beside it.

use jointplan_dataflows::run::{run, RunOptions, SourceItem};
use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, write_truth_csv, SimConfig};
use jointplan_io::{inspect, open_observations, write_observations, Item, ReadOptions};

fn replay(path: &std::path::Path) -> jointplan_schemas::Plan {
    let source = open_observations(path, &ReadOptions::all()).expect("opens");
    let task = source.task().cloned();
    let items = source.map(|i| match i.expect("reads") {
        Item::Observation(o) => SourceItem::Observation(o),
        Item::Rejected { reason, .. } => SourceItem::Rejected(reason),
    });
    let items: Vec<SourceItem> = items.collect();
    let config = Config {
        task,
        ..Config::default()
    };
    run(
        items.into_iter(),
        RunOptions {
            config,
            ..RunOptions::default()
        },
    )
    .expect("runs")
    .plan
}

#[test]
fn simulated_files_carry_no_ground_truth() {
    let sim = simulate(&SimConfig::trial(4, 9)).expect("simulates");
    let dir = tempfile::tempdir().expect("tempdir");
    let mcap = dir.path().join("t.mcap");
    write_observations(&mcap, &sim.observations, Some(&sim.task)).expect("writes");
    let report = inspect(&mcap).expect("inspects").to_string();
    assert!(report.contains("/robots/r1/observation") && report.contains("/robots/r2/observation"));
    assert!(!report.to_lowercase().contains("truth"), "{report}");
    let without = replay(&mcap);
    let mut csv = Vec::new();
    write_truth_csv(&mut csv, &sim.truth).expect("csv");
    std::fs::write(dir.path().join("t.truth.csv"), csv).expect("writes truth");
    let with = replay(&mcap);
    assert_eq!(without, with);
    assert!(!without.steps.is_empty());
}
