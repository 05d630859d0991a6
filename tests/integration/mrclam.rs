//! The real UTIAS MRCLAM Dataset 7 (`../shared/datasets/mrclam/MRCLAM_Dataset7`):
//! loaded rows reconcile with the files, and the pipeline turns the five robots'
//! aggregated command ticks into a plan whose steps cover every robot's span. The
//! Vicon files are never read here: poses come from integrating commands.

use std::collections::BTreeMap;

use jointplan_dataflows::Config;
use jointplan_datasets::mrclam::{load, MrclamOptions};
use jointplan_schemas::ObjectKind;
use jointplan_tests::{batch, run_with, shared_datasets};

#[test]
fn dataset7_replays_to_a_five_robot_plan() {
    let Some(root) = shared_datasets() else {
        return;
    };
    let dir = root.join("mrclam/MRCLAM_Dataset7");
    let data = load(&dir, &MrclamOptions::default()).expect("loads");
    assert!(
        data.initial_poses.is_empty(),
        "no ground truth unless asked for"
    );
    assert!(data.observations.iter().all(|o| o.pose.is_none()));
    let total = data.total_counts();
    assert_eq!(total.read(), total.accepted() + total.rejected());
    assert_eq!(
        total.read(),
        296_613 + 20_282,
        "rows of the odometry and measurement files"
    );
    let mut config = Config::default();
    config.hammer.approach_kinds = vec![ObjectKind::Robot, ObjectKind::Landmark];
    let out = run_with(&data.observations, &batch(&config), 1);
    assert_eq!(out.counts.read(), data.observations.len() as u64);
    assert_eq!(out.counts.read(), out.counts.accepted());
    assert_eq!(out.plan.robots, vec!["1", "2", "3", "4", "5"]);
    let mut spans: BTreeMap<&str, (i64, i64)> = BTreeMap::new();
    for o in &data.observations {
        let e = spans.entry(o.robot.as_str()).or_insert((o.t_ns, o.t_ns));
        e.1 = o.t_ns;
    }
    for (robot, (first, last)) in spans {
        let steps: Vec<_> = out.plan.steps_of(robot).collect();
        assert_eq!(
            steps.first().map(|s| s.start_ns),
            Some(first),
            "robot {robot}"
        );
        assert_eq!(steps.last().map(|s| s.end_ns), Some(last), "robot {robot}");
        for w in steps.windows(2) {
            assert_eq!(
                w[0].end_ns, w[1].start_ns,
                "robot {robot}: steps tile the span"
            );
        }
    }
    eprintln!(
        "Dataset 7: {} observations, {} clusters, {} steps",
        data.observations.len(),
        out.plan.clusters,
        out.plan.steps.len()
    );
}
