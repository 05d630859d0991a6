//! The real UTIAS MRCLAM Dataset 7 (`../shared/datasets/mrclam/MRCLAM_Dataset7`):
//! loaded rows reconcile with the files, and the pipeline turns the five robots'
//! aggregated command ticks into a plan whose steps cover every robot's span. The
//! Vicon files are never read here: poses come from integrating commands. Written to
//! Parquet (as `jointplan convert --format mrclam` does) and read back, the folder gives
//! the same observations and the same plan.

use std::collections::BTreeMap;

use jointplan_dataflows::run::{run, RunOptions, SourceItem};
use jointplan_dataflows::Config;
use jointplan_datasets::mrclam::{load, MrclamOptions};
use jointplan_io::{open_observations, write_observations, Item, ReadOptions};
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
    // The Parquet round trip: same observations, same plan.
    let tmp = tempfile::tempdir().expect("tempdir");
    let parquet = tmp.path().join("dataset7.parquet");
    write_observations(&parquet, &data.observations, None).expect("writes");
    let items: Vec<Item> = open_observations(&parquet, &ReadOptions::all())
        .expect("opens")
        .collect::<Result<_, _>>()
        .expect("reads");
    let read_back: Vec<_> = items
        .iter()
        .filter_map(|i| match i {
            Item::Observation(o) => Some(o.clone()),
            Item::Rejected { .. } => None,
        })
        .collect();
    assert_eq!(read_back.len(), items.len(), "no row rejected");
    assert_eq!(read_back, data.observations);
    let from_file = run(
        items.into_iter().filter_map(|i| match i {
            Item::Observation(o) => Some(SourceItem::Observation(o)),
            Item::Rejected { .. } => None,
        }),
        RunOptions {
            config: batch(&config),
            ..RunOptions::default()
        },
    )
    .expect("the pipeline runs");
    assert_eq!(
        from_file.plan, out.plan,
        "the Parquet file plans like the folder"
    );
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
