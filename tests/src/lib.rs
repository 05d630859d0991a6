//! Shared helpers for jointplan's integration tests: locating `../shared/datasets`,
//! running the pipeline on in-memory observations, and comparing plans.

use std::collections::HashMap;
use std::path::PathBuf;

use jointplan_app::fleets::{options, source};
use jointplan_dataflows::run::{run, RunOutput};
use jointplan_dataflows::Config;
use jointplan_schemas::{Observation, Plan};

/// The shared datasets folder (`<workspace>/../shared/datasets`), or `None` when it is
/// missing outside CI. Under `CI=true` a missing folder is a test failure.
pub fn shared_datasets() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/datasets");
    if dir.is_dir() {
        return Some(dir);
    }
    assert!(
        std::env::var("CI").map_or(true, |v| v != "true"),
        "CI=true but the shared datasets are missing at {}",
        dir.display()
    );
    eprintln!(
        "!!! SKIPPING: shared datasets not found at {} !!!",
        dir.display()
    );
    None
}

/// Runs the pipeline over `observations` with `workers` threads.
pub fn run_with(observations: &[Observation], config: &Config, workers: usize) -> RunOutput {
    run(source(observations), options(config, workers)).expect("the pipeline runs")
}

/// A configuration that re-clusters only at the end (a batch computation).
pub fn batch(config: &Config) -> Config {
    let mut c = config.clone();
    c.segment.recluster_every_ms = None;
    c
}

/// The plan with cluster ids renamed in order of first appearance (by robot, then
/// time), so plans that differ only in cluster naming compare equal.
pub fn canonical(plan: &Plan) -> Plan {
    let mut names: HashMap<u32, u32> = HashMap::new();
    let mut p = plan.clone();
    for s in &mut p.steps {
        let n = names.len() as u32;
        s.cluster = *names.entry(s.cluster).or_insert(n);
    }
    p
}
