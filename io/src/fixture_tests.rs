//! Files of schema version 1 kept in `tests/fixtures/` must keep reading, as the rows
//! they were written from.
//!
//! The fixtures hold a few rows of every table: observations with every optional part
//! absent and present, both kinds of detection measurement, empty and non-empty laser
//! and sonar lists; plan steps with and without joint evidence; and plan steps in the
//! layout before joint evidence existed (no `joint_*` columns), which read with empty
//! evidence. `write_fixtures` wrote them; it is ignored, as the point of the files is
//! that they stay as they were written.
#![allow(clippy::unwrap_used, reason = "tests may unwrap")]

use std::fmt::Debug;
use std::fs::File;
use std::path::{Path, PathBuf};

use crate::arrow::{read_ipc, read_parquet, write_ipc, write_parquet};
use arrow::array::RecordBatch;
use jointplan_schemas::{
    ArrowRecord, Assignment, Coherence, Command, Confidence, Detection, Event, Hypothesis,
    JointEvidence, Joystick, Measurement, ObjectKind, Observation, Percept, PlanStep, Pose2,
    PoseRecord,
};

const T0: i64 = 1_700_000_000_000_000_000;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn observations() -> Vec<Observation> {
    let bare = Observation::new("r1", T0);
    let mut full = Observation::new("r1", T0 + 500_000_000);
    full.pose = Some(Pose2::new(1.25, -0.5, 0.75));
    full.command = Some(Command {
        v: 0.3,
        omega: -0.125,
    });
    full.joystick = Some(Joystick {
        forward: 0.5,
        turn: -1.0,
    });
    full.detections = vec![
        Detection {
            object_id: "box1".into(),
            kind: ObjectKind::Box,
            measurement: Measurement::RangeBearing {
                range_m: 1.5,
                bearing_rad: 0.25,
            },
        },
        Detection {
            object_id: "r2".into(),
            kind: ObjectKind::Robot,
            measurement: Measurement::RelativePose {
                x: 1.0,
                y: -0.5,
                theta: 0.125,
            },
        },
    ];
    full.laser = Some(vec![2.5, f32::INFINITY, 0.0625]);
    full.sonar = Some(vec![1.0, f32::INFINITY]);
    let mut partial = Observation::new("r2", T0 + 1_000_000);
    partial.pose = Some(Pose2::new(0.0, -0.0, 3.0));
    partial.detections = vec![
        Detection {
            object_id: "lm7".into(),
            kind: ObjectKind::Landmark,
            measurement: Measurement::RelativePose {
                x: -2.0,
                y: 0.5,
                theta: 0.0,
            },
        },
        Detection {
            object_id: "base".into(),
            kind: ObjectKind::Base,
            measurement: Measurement::RangeBearing {
                range_m: 4.0,
                bearing_rad: -3.0,
            },
        },
    ];
    partial.laser = Some(Vec::new());
    let mut other = Observation::new("r2", -5);
    other.command = Some(Command { v: 0.0, omega: 0.0 });
    other.detections = vec![Detection {
        object_id: "x".into(),
        kind: ObjectKind::Other,
        measurement: Measurement::RangeBearing {
            range_m: 0.5,
            bearing_rad: 1.0,
        },
    }];
    other.sonar = Some(vec![0.25; 4]);
    vec![bare, full, partial, other]
}

fn poses() -> Vec<PoseRecord> {
    (0..3)
        .map(|i| PoseRecord {
            robot: format!("r{}", i % 2 + 1),
            t_ns: T0 + i * 500_000_000,
            x: i as f64 * 0.5,
            y: -(i as f64),
            theta: 0.25,
            v: 0.2,
            omega: -0.0625,
        })
        .collect()
}

fn percepts() -> Vec<Percept> {
    [ObjectKind::Box, ObjectKind::Robot, ObjectKind::Landmark]
        .into_iter()
        .enumerate()
        .map(|(i, kind)| Percept {
            robot: "r1".into(),
            t_ns: T0 + i as i64,
            object_id: format!("o{i}"),
            kind,
            x: 2.0 + i as f64,
            y: 0.5,
            last_seen_ns: T0 - 7,
            in_view: i != 1,
        })
        .collect()
}

fn events() -> Vec<Event> {
    vec![
        Event {
            t_ns: T0,
            kind: "SEESBOX".into(),
            observer: "r1".into(),
            subject: "box1".into(),
            importance: 1.0,
        },
        Event {
            t_ns: T0 + 3,
            kind: "SEESROBOT".into(),
            observer: "r2".into(),
            subject: "r1".into(),
            importance: 0.5,
        },
    ]
}

fn coherences() -> Vec<Coherence> {
    Hypothesis::ALL
        .into_iter()
        .enumerate()
        .map(|(i, hypothesis)| Coherence {
            robot: "r1".into(),
            t_ns: T0 + i as i64,
            hypothesis,
            coherent: i % 2 == 0,
            revised: false,
        })
        .collect()
}

fn assignments() -> Vec<Assignment> {
    vec![
        Assignment {
            entity: "r1".into(),
            t_ns: T0,
            cluster: 0,
        },
        Assignment {
            entity: "box1".into(),
            t_ns: T0,
            cluster: u32::MAX,
        },
    ]
}

fn plan_steps() -> Vec<PlanStep> {
    let step = |robot: &str, start_ns: i64, action, joint: Vec<JointEvidence>| PlanStep {
        robot: robot.into(),
        start_ns,
        end_ns: start_ns + 2_000_000_000,
        action,
        cluster: 1,
        joint_with: joint.iter().map(|j| j.robot.clone()).collect(),
        confidence: Confidence::from_counts([0, 3, 1, u64::MAX, 2]),
        joint,
    };
    let evidence = |robot: &str, object: Option<&str>| JointEvidence {
        robot: robot.into(),
        overlap_ns: 1_500_000_000,
        mean_distance_mm: 700,
        object: object.map(str::to_string),
    };
    vec![
        step("r1", T0, Hypothesis::Search, Vec::new()),
        step(
            "r1",
            T0 + 2_000_000_000,
            Hypothesis::Push,
            vec![evidence("r2", Some("box1"))],
        ),
        step(
            "r2",
            T0 + 2_000_000_000,
            Hypothesis::Push,
            vec![evidence("r1", Some("box1")), evidence("r3", None)],
        ),
    ]
}

/// The plan steps as read from a file without joint evidence: `joint_with` kept, no
/// evidence.
fn plan_steps_without_evidence() -> Vec<PlanStep> {
    plan_steps()
        .into_iter()
        .map(|mut s| {
            s.joint.clear();
            s
        })
        .collect()
}

fn reads_back<T: ArrowRecord + PartialEq + Debug>(stem: &str, expected: &[T]) {
    let ipc = fixture(&format!("{stem}.arrow"));
    assert_eq!(read_ipc::<T>(&ipc).unwrap(), expected, "{}", ipc.display());
    let pq = fixture(&format!("{stem}.parquet"));
    assert_eq!(
        read_parquet::<T>(&pq).unwrap(),
        expected,
        "{}",
        pq.display()
    );
}

#[test]
fn fixtures_of_every_table_read_as_written() {
    reads_back("observations", &observations());
    reads_back("poses", &poses());
    reads_back("percepts", &percepts());
    reads_back("events", &events());
    reads_back("coherences", &coherences());
    reads_back("assignments", &assignments());
    reads_back("plan_steps", &plan_steps());
}

#[test]
fn plan_steps_without_joint_evidence_columns_read() {
    let pq = fixture("plan_steps_no_evidence.parquet");
    let reader = crate::arrow::parquet_batches::<PlanStep>(&pq).unwrap();
    assert!(reader.schema().column_with_name("joint_with").is_some());
    assert!(reader
        .schema()
        .column_with_name("joint_overlap_ns")
        .is_none());
    reads_back("plan_steps_no_evidence", &plan_steps_without_evidence());
}

/// A plan-step batch in the layout before joint evidence: without its three columns.
fn without_evidence(batch: &RecordBatch) -> RecordBatch {
    let keep: Vec<usize> = (0..batch.num_columns())
        .filter(|&i| !batch.schema().field(i).name().starts_with("joint_") || i == 5)
        .collect();
    let projected = batch.project(&keep).unwrap();
    assert_eq!(projected.schema().field(5).name(), "joint_with");
    projected
}

#[test]
#[ignore = "writes tests/fixtures; the fixtures are kept as first written"]
fn write_fixtures() {
    let dir = fixture("");
    std::fs::create_dir_all(&dir).unwrap();
    fn both<T: ArrowRecord>(dir: &Path, stem: &str, rows: &[T]) {
        write_ipc(dir.join(format!("{stem}.arrow")), rows).unwrap();
        write_parquet(dir.join(format!("{stem}.parquet")), rows).unwrap();
    }
    both(&dir, "observations", &observations());
    both(&dir, "poses", &poses());
    both(&dir, "percepts", &percepts());
    both(&dir, "events", &events());
    both(&dir, "coherences", &coherences());
    both(&dir, "assignments", &assignments());
    both(&dir, "plan_steps", &plan_steps());

    let old = without_evidence(&PlanStep::to_record_batch(&plan_steps()).unwrap());
    let schema = old.schema();
    let file = File::create(dir.join("plan_steps_no_evidence.arrow")).unwrap();
    let mut ipc = arrow::ipc::writer::FileWriter::try_new(file, &schema).unwrap();
    ipc.write(&old).unwrap();
    ipc.finish().unwrap();
    let file = File::create(dir.join("plan_steps_no_evidence.parquet")).unwrap();
    let mut pq = parquet::arrow::ArrowWriter::try_new(file, schema.clone(), None).unwrap();
    pq.write(&old).unwrap();
    pq.close().unwrap();
}
