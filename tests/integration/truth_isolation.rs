//! Ground truth never reaches the recognizer: a simulated MCAP holds only observation
//! channels (and the a priori task map), and replaying it gives the same plan whether
//! or not the truth CSV sits beside it.

use jointplan_app::replay::{replay as replay_input, Input, Replay};
use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, write_truth_csv, SimConfig};
use jointplan_io::{inspect, write_observations, ReadOptions};

/// Replays `path` as `jointplan replay` does (the task map from the file).
fn replay(path: &std::path::Path) -> jointplan_schemas::Plan {
    let input = Input::File {
        path: path.to_path_buf(),
        range: ReadOptions::all(),
        patterns: Default::default(),
    };
    let settings = Replay {
        quiet: true,
        ..Replay::default()
    };
    let replayed = replay_input(&input, Config::default(), &settings).expect("replays");
    let reader = replayed.reader.expect("a file has a reader's report");
    assert!(
        reader.error.is_none(),
        "read to the end: {:?}",
        reader.error
    );
    replayed.out.plan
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
