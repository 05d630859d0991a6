//! Every type that crosses a worker or process boundary survives timely's serializer.
//!
//! Between processes timely encodes each batch of an `Exchange` pact (and of
//! differential's arrangements) as a `Message` of a `Vec` with bincode. Serde features
//! that need a self-describing format (internally tagged or untagged enums, `flatten`,
//! `skip_serializing_if`, `deserialize_any`) serialize there but fail to decode, and
//! only a run over TCP would show it. So this sends one value of each such type through
//! `Message`'s own `Bytesable` implementation, the code timely runs on both ends of a
//! connection, and checks it comes back equal. A new type that crosses workers gets a
//! line in [`every_exchanged_type_round_trips`]. Leaves out the transport itself (see
//! `cluster`).

use std::fmt::Debug;
use std::panic::{catch_unwind, AssertUnwindSafe};

use jointplan_operators::events::Tag;
use jointplan_operators::hammer::{HammerInput, Judgement};
use jointplan_operators::memory::{Perceived, Seen};
use jointplan_operators::plan::coupling::Motion;
use jointplan_operators::plan::{CountTriple, PlanInput};
use jointplan_operators::segment::{
    AssignmentTriple, GroupJob, GroupSolved, SegKey, SegmentInput, Tick,
};
use jointplan_operators::spectral::{Clustering, EventLink, Sample};
use jointplan_operators::validate::Rejected;
use jointplan_schemas::{
    Assignment, Coherence, Command, Confidence, Detection, EntityId, Event, Hypothesis,
    JointEvidence, Joystick, Measurement, ObjectKind, Observation, Percept, Plan, PlanStep, Pose2,
    PoseRecord, RejectReason, Revision, RobotId,
};
use timely::bytes::arc::BytesMut;
use timely::communication::Bytesable;
use timely::dataflow::channels::{Message, Stamp};
use timely::ExchangeData;

/// `values` as timely sends them to another process and decodes them there, or the
/// panic message of the decoding.
fn through_timely<D: ExchangeData + Clone>(values: &[D]) -> Result<Vec<D>, String> {
    let message = Message::new(Stamp::from_elem(7u64), values.to_vec());
    let mut bytes = Vec::with_capacity(message.length_in_bytes());
    message.into_bytes(&mut bytes);
    if bytes.len() != message.length_in_bytes() {
        return Err(format!(
            "wrote {} bytes, announced {}",
            bytes.len(),
            message.length_in_bytes()
        ));
    }
    let decoded = catch_unwind(AssertUnwindSafe(|| {
        <Message<u64, Vec<D>> as Bytesable>::from_bytes(BytesMut::from(bytes).freeze())
    }))
    .map_err(|panic| {
        panic
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default()
    })?;
    Ok(decoded.data)
}

/// Checks that `values` come back equal; records the type's name if not.
fn check<D: ExchangeData + Clone + PartialEq + Debug>(failed: &mut Vec<String>, values: Vec<D>) {
    let name = std::any::type_name::<D>();
    match through_timely(&values) {
        Ok(back) if back == values => {}
        Ok(back) => failed.push(format!("{name}: {values:?} came back as {back:?}")),
        Err(e) => failed.push(format!("{name}: {e}")),
    }
}

fn observations() -> Vec<Observation> {
    let mut full = Observation::new("r1", 1_000_000_007);
    full.pose = Some(Pose2::new(1.0, -2.0, 0.5));
    full.command = Some(Command {
        v: 0.3,
        omega: -0.1,
    });
    full.joystick = Some(Joystick {
        forward: 1.0,
        turn: -0.5,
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
                x: 0.5,
                y: 0.25,
                theta: 3.0,
            },
        },
    ];
    full.laser = Some(vec![1.0, f32::INFINITY]);
    full.sonar = Some(vec![0.5; 16]);
    // Every option absent, and each present alone: bincode has no field names, so a
    // field left out anywhere shifts every field after it.
    let mut some = vec![full.clone(), Observation::new("r2", 3)];
    let mut only_sonar = Observation::new("r3", 4);
    only_sonar.sonar = full.sonar.clone();
    some.push(only_sonar);
    let mut only_pose = Observation::new("r3", 5);
    only_pose.pose = full.pose;
    some.push(only_pose);
    some
}

fn pose() -> PoseRecord {
    PoseRecord {
        robot: "r1".into(),
        t_ns: 5,
        x: 1.0,
        y: 2.0,
        theta: -0.5,
        v: 0.3,
        omega: 0.1,
    }
}

fn percept() -> Percept {
    Percept {
        robot: "r1".into(),
        t_ns: 5,
        object_id: "box1".into(),
        kind: ObjectKind::Box,
        x: 4.0,
        y: -1.0,
        last_seen_ns: 3,
        in_view: true,
    }
}

fn seen() -> Seen {
    Seen {
        object: EntityId::of("box1"),
        kind: ObjectKind::Box,
        x: 4.0,
        y: -1.0,
        last_seen_ns: 3,
        in_view: true,
    }
}

fn tag() -> Tag {
    Tag {
        t_ns: 5,
        rule: 0,
        observer: EntityId::of("r1"),
        subject: EntityId::of("box1"),
        importance: 1.0,
    }
}

fn event() -> Event {
    Event {
        t_ns: 5,
        kind: "SEESBOX".into(),
        observer: "r1".into(),
        subject: "box1".into(),
        importance: 1.0,
    }
}

fn coherence() -> Coherence {
    Coherence {
        robot: "r1".into(),
        t_ns: 5,
        hypothesis: Hypothesis::Push,
        coherent: true,
        revised: true,
    }
}

fn step() -> PlanStep {
    PlanStep {
        robot: "r1".into(),
        start_ns: 5,
        end_ns: 9,
        action: Hypothesis::Search,
        cluster: 2,
        joint_with: vec!["r2".into()],
        confidence: Confidence::from_counts([0, 4, 1, 0, 0]),
        joint: vec![JointEvidence {
            robot: "r2".into(),
            overlap_ns: 4,
            mean_distance_mm: 650,
            object: Some("box1".into()),
        }],
    }
}

/// A robot tick's motion, as the plan takes it.
fn motion(near: Option<&str>) -> Motion {
    Motion {
        robot: RobotId(3),
        t_ns: 5,
        x: 1.0,
        y: 2.0,
        theta: 0.5,
        v: 0.3,
        near: near.map(EntityId::of),
    }
}

#[test]
fn every_exchanged_type_round_trips() {
    let r1 = RobotId(3);
    let tick: Tick = (r1, 5);
    let seg: SegKey = (r1, 5, 2);
    let judgement = Judgement {
        robot: r1,
        t_ns: 5,
        hypothesis: Hypothesis::Push,
        coherent: true,
        revised: true,
    };
    let mut failed = Vec::new();

    // Source to Validate: exchanged by robot id.
    check(
        &mut failed,
        observations().into_iter().map(|o| (r1, o)).collect(),
    );
    // Into HAMMER: ticks stay, sightings and starts are broadcast.
    check(
        &mut failed,
        vec![
            HammerInput::Tick(
                Perceived {
                    id: r1,
                    entity: EntityId::of("r1"),
                    pose: pose(),
                    objects: vec![seen()],
                    named: vec![(EntityId::of("box1"), "box1".into())],
                }
                .into(),
            ),
            HammerInput::Sighting(r1, EntityId::of("r1"), seen()),
            HammerInput::Start(RobotId(4), Pose2::new(1.0, 2.0, 0.5)),
        ],
    );
    // Into Segment: exchanged to worker 0.
    check(
        &mut failed,
        vec![
            SegmentInput::Pose(r1, pose()),
            SegmentInput::Object {
                t_ns: 5,
                observer: EntityId::of("r1"),
                seen: seen(),
            },
            SegmentInput::Event(tag()),
            SegmentInput::Coherence(judgement),
        ],
    );
    // A re-clustering's interaction groups, to the workers that solve them and back.
    check(
        &mut failed,
        vec![GroupJob {
            index: 3,
            samples: vec![Sample {
                entity: 1,
                t: 0.5,
                x: -1.0,
                y: 2.0,
            }],
            links: vec![EventLink {
                a: 0,
                b: 1,
                t: 0.5,
                importance: 1.0,
            }],
        }],
    );
    check(
        &mut failed,
        vec![GroupSolved {
            index: 3,
            clustering: Clustering {
                labels: vec![0, 1, 1],
                k: 2,
                ncut_values: vec![0.01],
            },
        }],
    );
    // Differential's join and count arrange these by key.
    check(&mut failed, vec![((tick, seg), 7u64, -1isize)]);
    check(&mut failed, vec![((tick, Hypothesis::Dock), 7u64, 1isize)]);
    check(
        &mut failed,
        vec![(((seg, Hypothesis::Approach), ()), 7u64, 1isize)],
    );
    // Into BuildPlan: exchanged to worker 0.
    check::<AssignmentTriple>(&mut failed, vec![((tick, seg), 7, 1)]);
    check(
        &mut failed,
        vec![
            PlanInput::Assign(((tick, seg), 7, 1)),
            PlanInput::Motion(motion(None)),
            PlanInput::Motion(motion(Some("box1"))),
            PlanInput::Name(r1, "r1".into()),
            PlanInput::ObjectName(EntityId::of("box1"), "box1".into()),
        ],
    );
    check::<CountTriple>(&mut failed, vec![(((seg, Hypothesis::Idle), 3), 7, -1)]);
    // Gathered to worker 0 for the run's counts and exports.
    check(&mut failed, vec![(), ()]);
    check(
        &mut failed,
        vec![
            Rejected {
                robot: "r1".into(),
                t_ns: 5,
                reason: RejectReason::NonFinite {
                    field: "pose".into(),
                },
            },
            Rejected {
                robot: "r2".into(),
                t_ns: 6,
                reason: RejectReason::DuplicateTimestamp,
            },
        ],
    );
    check(&mut failed, vec![pose()]);
    check(&mut failed, vec![(r1, 5i64, seen())]);
    check(&mut failed, vec![tag()]);
    check(&mut failed, vec![percept()]);
    check(&mut failed, vec![event()]);
    check(&mut failed, vec![judgement]);
    check(&mut failed, vec![coherence()]);
    check(
        &mut failed,
        vec![Assignment {
            entity: "box1".into(),
            t_ns: 5,
            cluster: 1,
        }],
    );
    // Plan records: produced on worker 0 today, but small enough to send anywhere.
    check(&mut failed, vec![step()]);
    check(
        &mut failed,
        vec![Revision {
            t_ns: 9,
            wall_ns: 11,
            retracted: vec![step()],
            added: Vec::new(),
        }],
    );
    let mut plan = Plan::empty();
    plan.steps.push(step());
    let mut partner = step();
    partner.robot = "r2".into();
    partner.joint_with = vec!["r1".into()];
    partner.joint[0].robot = "r1".into();
    plan.steps.push(partner);
    plan.refresh_summary();
    assert_eq!(plan.coalitions.len(), 1, "the two steps form a coalition");
    check(&mut failed, vec![plan]);

    assert!(
        failed.is_empty(),
        "types that do not survive timely's serializer:\n{}",
        failed.join("\n")
    );
}

#[test]
fn the_check_fails_on_what_bincode_cannot_read() {
    // `serde_json::Value` reads with `deserialize_any`, as an internally tagged or
    // untagged enum does: it is written, then does not decode (timely's panic message
    // is printed above).
    let mut failed = Vec::new();
    check(
        &mut failed,
        vec![serde_json::json!({"type": "range_bearing"})],
    );
    assert_eq!(failed.len(), 1, "{failed:?}");
    assert!(
        failed[0].contains("DeserializeAnyNotSupported"),
        "{failed:?}"
    );
}
