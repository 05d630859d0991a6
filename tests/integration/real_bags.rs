//! Real MCAP files written by ROS 2 tooling (`../shared/datasets/mcap/ros2-rosbag2`):
//! `inspect` reads every one and names the `wrong_format` encoding of the
//! `wrong_rmw_test` bag; every one replays through the observation reader and the
//! pipeline without error, and reports each of its channels as skipped with a reason
//! (none carries a type jointplan decodes: no robot motion). CDR decoding of robot motion
//! is tested on bags jointplan writes itself (`ros2.rs`).

use std::path::{Path, PathBuf};

use jointplan_dataflows::run::{run, RunOptions, SourceItem};
use jointplan_io::{inspect, open_observations, Item, ReadOptions};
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

#[test]
fn every_real_ros2_bag_replays_and_reports_its_channels_as_skipped() {
    let Some(root) = shared_datasets() else {
        return;
    };
    let mut files = Vec::new();
    mcap_files(&root.join("mcap/ros2-rosbag2"), &mut files);
    files.sort();
    assert!(files.len() >= 10, "found only {} bags", files.len());
    let mut wrong_format_channels = 0;
    for f in &files {
        let name = f.display();
        let report = inspect(f).unwrap_or_else(|e| panic!("inspect {name}: {e}"));
        let mut source =
            open_observations(f, &ReadOptions::all()).unwrap_or_else(|e| panic!("{name}: {e}"));
        let items: Vec<Item> = source
            .by_ref()
            .collect::<Result<_, _>>()
            .unwrap_or_else(|e| panic!("{name}: reading failed: {e}"));
        assert!(items.is_empty(), "{name}: {items:?}");
        let skipped = source.skipped_channels();
        assert_eq!(
            skipped.len(),
            report.channels.len(),
            "{name}: every channel is reported"
        );
        let skipped_messages: u64 = skipped.iter().map(|c| c.messages).sum();
        assert_eq!(
            skipped_messages, report.messages,
            "{name}: every message skipped"
        );
        for c in &skipped {
            assert!(!c.reason.is_empty(), "{name}: {c:?}");
            if c.message_encoding == "wrong_format" {
                assert!(c.reason.contains("`wrong_format`"), "{name}: {}", c.reason);
                wrong_format_channels += 1;
            }
        }
        // Through the pipeline too (the read above ended without error).
        let again = open_observations(f, &ReadOptions::all())
            .unwrap_or_else(|e| panic!("{name}: {e}"))
            .into_boxed();
        let out = run(
            again.filter_map(|i| match i {
                Ok(Item::Observation(o)) => Some(SourceItem::Observation(o)),
                Ok(Item::Rejected { reason, .. }) => Some(SourceItem::Rejected(reason)),
                Err(_) => None,
            }),
            RunOptions::default(),
        )
        .unwrap_or_else(|e| panic!("{name}: the pipeline failed: {e}"));
        assert_eq!(out.counts.read(), 0, "{name}");
        assert!(out.plan.steps.is_empty(), "{name}");
    }
    assert_eq!(
        wrong_format_channels, 2,
        "the wrong_rmw_test bag's two channels"
    );
}
