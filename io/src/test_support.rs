//! Generators and fixtures shared by the unit tests.

use std::path::PathBuf;

use jointplan_schemas::{
    Area, Assignment, Coherence, Command, Confidence, Detection, Event, Hypothesis, JointEvidence,
    Joystick, Measurement, ObjectKind, Observation, Percept, PlanStep, Pose2, PoseRecord, TaskMap,
};
use proptest::collection::vec;
use proptest::option;
use proptest::prelude::*;

/// Finite doubles that survive JSON exactly (serde_json writes the shortest round-trip form).
pub fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![-1.0e6..1.0e6f64, Just(0.0), Just(-0.0), Just(1e-300)]
}

/// Ranges in metres: exact binary fractions, or +inf for "no return" (JSON `null`).
pub fn range() -> impl Strategy<Value = f32> {
    prop_oneof![
        8 => (0u32..400_000).prop_map(|x| x as f32 / 64.0),
        1 => Just(f32::INFINITY),
    ]
}

pub fn robot_id() -> impl Strategy<Value = String> {
    "[a-z][a-z0-9_]{0,5}"
}

pub fn kind() -> impl Strategy<Value = ObjectKind> {
    proptest::sample::select(ObjectKind::ALL.to_vec())
}

pub fn measurement() -> impl Strategy<Value = Measurement> {
    prop_oneof![
        (finite(), finite(), finite()).prop_map(|(x, y, theta)| Measurement::RelativePose {
            x,
            y,
            theta
        }),
        (finite(), finite()).prop_map(|(range_m, bearing_rad)| Measurement::RangeBearing {
            range_m,
            bearing_rad
        }),
    ]
}

pub fn detection() -> impl Strategy<Value = Detection> {
    ("[a-z0-9]{1,6}", kind(), measurement()).prop_map(|(object_id, kind, measurement)| Detection {
        object_id,
        kind,
        measurement,
    })
}

/// Observations with every optional part present or not, at a time in `t_ns`.
pub fn observation_in(t_ns: impl Strategy<Value = i64>) -> impl Strategy<Value = Observation> {
    (
        robot_id(),
        t_ns,
        option::of((finite(), finite(), finite()).prop_map(|(x, y, t)| Pose2::new(x, y, t))),
        option::of((finite(), finite()).prop_map(|(v, omega)| Command { v, omega })),
        option::of((finite(), finite()).prop_map(|(forward, turn)| Joystick { forward, turn })),
        vec(detection(), 0..4),
        option::of(vec(range(), 0..181)),
        option::of(vec(range(), 0..16)),
    )
        .prop_map(
            |(robot, t_ns, pose, command, joystick, detections, laser, sonar)| Observation {
                robot,
                t_ns,
                pose,
                command,
                joystick,
                detections,
                laser,
                sonar,
            },
        )
}

/// Observations with a non-negative time stamp (writable to MCAP).
pub fn observation() -> impl Strategy<Value = Observation> {
    observation_in(0..i64::MAX / 2)
}

pub fn hypothesis() -> impl Strategy<Value = Hypothesis> {
    proptest::sample::select(Hypothesis::ALL.to_vec())
}

pub fn pose_record() -> impl Strategy<Value = PoseRecord> {
    (
        robot_id(),
        any::<i64>(),
        finite(),
        finite(),
        finite(),
        finite(),
        finite(),
    )
        .prop_map(|(robot, t_ns, x, y, theta, v, omega)| PoseRecord {
            robot,
            t_ns,
            x,
            y,
            theta,
            v,
            omega,
        })
}

pub fn percept() -> impl Strategy<Value = Percept> {
    (
        robot_id(),
        any::<i64>(),
        "[a-z0-9]{1,6}",
        kind(),
        finite(),
        finite(),
        any::<i64>(),
        any::<bool>(),
    )
        .prop_map(
            |(robot, t_ns, object_id, kind, x, y, last_seen_ns, in_view)| Percept {
                robot,
                t_ns,
                object_id,
                kind,
                x,
                y,
                last_seen_ns,
                in_view,
            },
        )
}

pub fn event() -> impl Strategy<Value = Event> {
    (any::<i64>(), "[A-Z]{1,9}", robot_id(), robot_id(), finite()).prop_map(
        |(t_ns, kind, observer, subject, importance)| Event {
            t_ns,
            kind,
            observer,
            subject,
            importance,
        },
    )
}

pub fn coherence() -> impl Strategy<Value = Coherence> {
    (
        robot_id(),
        any::<i64>(),
        hypothesis(),
        any::<bool>(),
        any::<bool>(),
    )
        .prop_map(|(robot, t_ns, hypothesis, coherent, revised)| Coherence {
            robot,
            t_ns,
            hypothesis,
            coherent,
            revised,
        })
}

pub fn assignment() -> impl Strategy<Value = Assignment> {
    (robot_id(), any::<i64>(), any::<u32>()).prop_map(|(entity, t_ns, cluster)| Assignment {
        entity,
        t_ns,
        cluster,
    })
}

pub fn plan_step() -> impl Strategy<Value = PlanStep> {
    (
        robot_id(),
        any::<i64>(),
        any::<i64>(),
        hypothesis(),
        any::<u32>(),
        vec(
            (
                robot_id(),
                any::<i64>(),
                any::<u32>(),
                option::of(robot_id()),
            ),
            0..3,
        ),
        any::<[u64; 5]>(),
    )
        .prop_map(
            |(robot, start_ns, end_ns, action, cluster, joint, c)| PlanStep {
                robot,
                start_ns,
                end_ns,
                action,
                cluster,
                joint_with: joint.iter().map(|j| j.0.clone()).collect(),
                confidence: Confidence::from_counts(c),
                joint: joint
                    .into_iter()
                    .map(
                        |(robot, overlap_ns, mean_distance_mm, object)| JointEvidence {
                            robot,
                            overlap_ns,
                            mean_distance_mm,
                            object,
                        },
                    )
                    .collect(),
            },
        )
}

fn area(name: &str, x_min: f64, y_min: f64, x_max: f64, y_max: f64) -> Area {
    Area {
        name: name.to_string(),
        x_min,
        y_min,
        x_max,
        y_max,
    }
}

/// The search-and-rescue arena.
pub fn task() -> TaskMap {
    TaskMap {
        base: area("base", 0.0, 0.0, 2.0, 2.0),
        search: area("search", 2.0, 0.0, 8.0, 6.0),
        destination: area("destination", 8.0, 0.0, 10.0, 2.0),
        bounds: area("bounds", 0.0, 0.0, 10.0, 6.0),
    }
}

/// A deterministic demonstration: `robots` robots logging every 0.5 s, `per_robot` each,
/// robot `k` offset by `k` ms, with laser, sonar and detections.
pub fn demo(robots: usize, per_robot: usize) -> Vec<Observation> {
    let mut out = Vec::new();
    for i in 0..per_robot {
        for k in 0..robots {
            let t_ns = 1_700_000_000_000_000_000 + i as i64 * 500_000_000 + k as i64 * 1_000_000;
            let mut o = Observation::new(format!("r{}", k + 1), t_ns);
            o.pose = Some(Pose2::new(i as f64 * 0.1, k as f64, 0.01 * i as f64));
            o.command = Some(Command {
                v: 0.3,
                omega: 0.05,
            });
            o.joystick = Some(Joystick {
                forward: 0.5,
                turn: -0.25,
            });
            if i % 3 == 0 {
                o.detections.push(Detection {
                    object_id: "box1".into(),
                    kind: ObjectKind::Box,
                    measurement: Measurement::RangeBearing {
                        range_m: 1.5,
                        bearing_rad: 0.25,
                    },
                });
            }
            if i % 5 == 0 {
                o.detections.push(Detection {
                    object_id: "r9".into(),
                    kind: ObjectKind::Robot,
                    measurement: Measurement::RelativePose {
                        x: 1.0,
                        y: -0.5,
                        theta: 0.125,
                    },
                });
            }
            o.laser = Some((0..181).map(|b| ((b + i) % 50) as f32 * 0.125).collect());
            o.sonar = Some(
                (0..16)
                    .map(|b| if b == 3 { f32::INFINITY } else { b as f32 })
                    .collect(),
            );
            out.push(o);
        }
    }
    out
}

/// `<workspace>/../shared/datasets/<rel>`, or `None` (after a loud message) when it is
/// missing; missing data fails the test when `CI=true`.
pub fn shared_dataset(rel: &str) -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/datasets")
        .join(rel);
    if dir.exists() {
        return Some(dir);
    }
    let msg = format!(
        "shared dataset {} is missing: this test needs ../shared/datasets next to the workspace",
        dir.display()
    );
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("{msg}");
    }
    eprintln!("\n!!!!!!!!!! SKIPPED: {msg} !!!!!!!!!!\n");
    None
}

/// Every `*.mcap` file under `dir`, sorted.
pub fn mcap_files(dir: &std::path::Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|e| e == "mcap") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}
