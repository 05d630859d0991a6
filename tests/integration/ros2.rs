//! ROS 2 bags written with jointplan's own CDR encoder replay through the pipeline: a
//! simulated trial is written as Twist commands and Odometry poses per robot (one robot
//! little endian, the other big endian, under a non-default topic pattern, with channels
//! the reader must skip), read back, and planned; the plan equals the plan of the same
//! observations given directly (poses and commands only: a bag carries no detections).

use jointplan_dataflows::run::{run, RunOptions, SourceItem};
use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_io::ros2::{encode, yaw, MessageType, Ros2BagWriter, Stamp, TopicPatterns};
use jointplan_io::{open_observations_with, Item, ReadOptions};
use jointplan_schemas::{Observation, Pose2};
use jointplan_tests::{batch, run_with};

/// The pose as it comes back from a quaternion about z (the yaw may differ in its last
/// bit from the angle it was made of).
fn through_quaternion(p: Pose2) -> Pose2 {
    let (s, c) = (p.theta / 2.0).sin_cos();
    Pose2::new(p.x, p.y, yaw([0.0, 0.0, s, c]).unwrap_or(f64::NAN))
}

#[test]
fn a_simulated_trial_written_as_a_ros2_bag_plans_like_its_observations() {
    let sim = simulate(&SimConfig::trial(1, 0)).expect("simulates");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("trial1-ros2.mcap");
    let mut w = Ros2BagWriter::create(&path).expect("creates");
    let robots: Vec<String> = {
        let mut r: Vec<String> = sim.observations.iter().map(|o| o.robot.clone()).collect();
        r.sort();
        r.dedup();
        r
    };
    assert_eq!(robots.len(), 2);
    let mut channels = std::collections::BTreeMap::new();
    for r in &robots {
        let cmd = w
            .add_topic(&format!("/team/{r}/cmd_vel"), MessageType::Twist)
            .expect("channel");
        let odom = w
            .add_topic(&format!("/team/{r}/odom"), MessageType::Odometry)
            .expect("channel");
        channels.insert(r.clone(), (cmd, odom));
    }
    let log = w
        .add_channel("/rosout", "rcl_interfaces/msg/Log", "uint8 level", "cdr")
        .expect("channel");
    let mut expected = Vec::new();
    for o in &sim.observations {
        let (cmd, odom) = channels[&o.robot];
        let little = o.robot == robots[0];
        let t = u64::try_from(o.t_ns).expect("positive time");
        let mut e = Observation::new(o.robot.clone(), o.t_ns);
        if let Some(c) = o.command {
            let bytes = encode::twist(little, [c.v, 0.0, 0.0], [0.0, 0.0, c.omega]);
            w.write(cmd, t, &bytes).expect("writes");
            e.command = Some(c);
        }
        if let Some(p) = o.pose {
            let bytes = encode::odometry(
                little,
                Stamp::from_ns(o.t_ns),
                "odom",
                "base_link",
                &p,
                (0.0, 0.0),
            );
            // Logged a little after its stamp, as a real driver would.
            w.write(odom, t + 250_000, &bytes).expect("writes");
            e.pose = Some(through_quaternion(p));
        }
        w.write(log, t, &[0, 1, 0, 0, 20]).expect("writes");
        if e.pose.is_some() || e.command.is_some() {
            expected.push(e);
        }
    }
    w.finish().expect("finishes");
    assert!(expected.len() > 900, "{} observations", expected.len());
    assert!(expected
        .iter()
        .all(|e| e.pose.is_some() && e.command.is_some()));

    let patterns = TopicPatterns::parse(&["/team/{robot}/*"]).expect("pattern");
    let mut source = open_observations_with(&path, &ReadOptions::all(), &patterns).expect("opens");
    let items: Vec<Item> = source
        .by_ref()
        .collect::<Result<_, _>>()
        .expect("reads to the end");
    let got: Vec<Observation> = items
        .iter()
        .filter_map(|i| match i {
            Item::Observation(o) => Some(o.clone()),
            Item::Rejected { .. } => None,
        })
        .collect();
    assert_eq!(got.len(), items.len(), "nothing rejected");
    assert_eq!(
        got, expected,
        "each command and pose of a tick merged into one"
    );
    let skipped = source.skipped_channels();
    assert_eq!(skipped.len(), 1);
    assert_eq!(skipped[0].topic, "/rosout");
    assert_eq!(skipped[0].messages, sim.observations.len() as u64);

    let config = batch(&Config {
        task: Some(sim.task.clone()),
        ..Config::default()
    });
    let from_bag = run(
        items.into_iter().map(|i| match i {
            Item::Observation(o) => SourceItem::Observation(o),
            Item::Rejected { reason, .. } => SourceItem::Rejected(reason),
        }),
        RunOptions {
            config: config.clone(),
            ..RunOptions::default()
        },
    )
    .expect("the pipeline runs");
    assert_eq!(from_bag.counts.read(), expected.len() as u64);
    assert_eq!(
        from_bag.counts.accepted(),
        from_bag.counts.read(),
        "no duplicate time stamps: {:?}",
        from_bag.counts.by_reason()
    );
    assert_eq!(from_bag.plan.robots, robots);
    let direct = run_with(&expected, &config, 1);
    assert_eq!(from_bag.plan, direct.plan);
    assert!(from_bag.plan.steps.len() >= 4, "{:?}", from_bag.plan.steps);
}

#[test]
fn under_the_default_pattern_the_first_segment_names_the_robot() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("default.mcap");
    let mut w = Ros2BagWriter::create(&path).expect("creates");
    let a = w
        .add_topic("/alpha/cmd_vel", MessageType::Twist)
        .expect("channel");
    let b = w
        .add_topic("/beta/pose", MessageType::PoseStamped)
        .expect("channel");
    let c = w
        .add_topic("/cmd_vel", MessageType::Twist)
        .expect("channel");
    for k in 1..=5u64 {
        let t = k * 1_000_000_000;
        let twist = encode::twist(k % 2 == 0, [0.1, 0.0, 0.0], [0.0, 0.0, 0.2]);
        w.write(a, t, &twist).expect("writes");
        w.write(c, t, &twist).expect("writes");
        let pose = encode::pose_stamped(
            true,
            Stamp::default(),
            "map",
            &Pose2::new(k as f64, 0.0, 0.0),
        );
        w.write(b, t, &pose).expect("writes");
    }
    w.finish().expect("finishes");
    let mut source = open_observations_with(&path, &ReadOptions::all(), &TopicPatterns::default())
        .expect("opens");
    let got: Vec<(String, i64)> = source
        .by_ref()
        .map(|i| match i.expect("reads") {
            Item::Observation(o) => (o.robot, o.t_ns),
            Item::Rejected { reason, .. } => panic!("rejected: {reason}"),
        })
        .collect();
    let mut want = Vec::new();
    for k in 1..=5i64 {
        // A zero header stamp falls back to the log time.
        want.push(("alpha".to_string(), k * 1_000_000_000));
        want.push(("beta".to_string(), k * 1_000_000_000));
    }
    assert_eq!(got, want);
    let skipped = source.skipped_channels();
    assert_eq!(skipped.len(), 1);
    assert_eq!(
        (skipped[0].topic.as_str(), skipped[0].messages),
        ("/cmd_vel", 5)
    );
    assert!(
        skipped[0].reason.contains("topic pattern"),
        "{}",
        skipped[0].reason
    );
}
