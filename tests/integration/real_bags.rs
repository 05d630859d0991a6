//! Real MCAP files written by ROS 2 tooling (`../shared/datasets/mcap/ros2-rosbag2`):
//! `inspect` reads every one and names the `wrong_format` encoding of the
//! `wrong_rmw_test` bag; replaying one yields no observations and reports each channel
//! as skipped. Leaves out CDR decoding of robot motion (none of these bags has any).

use std::path::{Path, PathBuf};

use jointplan_io::{inspect, open_observations, ReadOptions};
use jointplan_tests::shared_datasets;

fn mcap_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            mcap_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "mcap") {
            out.push(p);
        }
    }
}

#[test]
fn inspect_reads_every_real_ros2_bag() {
    let Some(root) = shared_datasets() else {
        return;
    };
    let mut files = Vec::new();
    mcap_files(&root.join("mcap/ros2-rosbag2"), &mut files);
    files.sort();
    assert!(files.len() >= 10, "found only {} bags", files.len());
    let mut saw_wrong_format = false;
    for f in &files {
        let report = inspect(f).unwrap_or_else(|e| panic!("inspect {}: {e}", f.display()));
        let text = report.to_string();
        assert!(
            text.contains("ros2"),
            "{}: profile not shown:\n{text}",
            f.display()
        );
        if f.to_string_lossy().contains("wrong_rmw") {
            assert!(text.contains("wrong_format"), "{}:\n{text}", f.display());
            saw_wrong_format = true;
        }
    }
    assert!(saw_wrong_format, "the wrong_rmw_test bag was not found");
}

#[test]
fn replaying_a_ros2_bag_skips_and_reports_its_channels() {
    let Some(root) = shared_datasets() else {
        return;
    };
    let mut files = Vec::new();
    mcap_files(&root.join("mcap/ros2-rosbag2"), &mut files);
    let talker = files
        .iter()
        .find(|f| f.to_string_lossy().contains("talker"))
        .expect("talker bag present");
    let mut source = open_observations(talker, &ReadOptions::all()).expect("opens");
    let items: Vec<_> = source.by_ref().collect();
    assert!(
        items.is_empty(),
        "a ROS 2 bag holds no jointplan observations"
    );
    let skipped = source.skipped_channels();
    assert!(
        skipped
            .iter()
            .any(|c| c.topic == "/topic" && c.messages == 10),
        "{skipped:?}"
    );
    assert!(skipped.iter().all(|c| !c.reason.is_empty()));
}
