//! Turns robot-frame detections into world-frame object estimates and remembers
//! each object for a while after it was last seen.
//!
//! Inputs are `(Posed, time)` exchanged by robot; outputs one [`Perceived`] per input:
//! the robot's pose and every object it remembers at that time. An object seen at
//! `t_seen` is remembered while `t - t_seen <= memory_ns` (default 3 s, as in the
//! original demonstrations); it is `in_view` only in the observation that saw it.
//! Several detections of one object in one observation are averaged. Records are
//! processed per robot in time order, so memory never depends on arrival order.
//!
//! # Examples
//!
//! ```
//! use jointplan_operators::memory::{Memory, MemoryParams};
//! use jointplan_operators::odometry::Posed;
//! use jointplan_schemas::{Detection, Measurement, ObjectKind, PoseRecord, RobotId};
//!
//! let mut memory = Memory::new(MemoryParams::default());
//! let pose = PoseRecord { robot: "r1".into(), t_ns: 0, x: 1.0, y: 0.0, theta: 0.0, v: 0.0, omega: 0.0 };
//! let seen = Detection { object_id: "box1".into(), kind: ObjectKind::Box,
//!     measurement: Measurement::RangeBearing { range_m: 2.0, bearing_rad: 0.0 } };
//! let p = memory.perceive(Posed { id: RobotId(0), pose, detections: vec![seen] });
//! assert_eq!(p.percepts[0].x, 3.0);
//! ```

use foldhash::{HashMap, HashMapExt};
use std::collections::BTreeMap;

use jointplan_schemas::{ObjectKind, Percept, PoseRecord, RobotId};
use serde::{Deserialize, Serialize};

use crate::odometry::Posed;
use crate::ordered::Step;

/// Parameters of short memory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MemoryParams {
    /// How long an object stays remembered after it was last seen, ns (default 3 s).
    pub memory_ns: i64,
}

impl Default for MemoryParams {
    fn default() -> Self {
        Self {
            memory_ns: 3_000_000_000,
        }
    }
}

/// A robot's pose and what it remembers, at one observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Perceived {
    /// The robot's id in this run.
    pub id: RobotId,
    /// Pose and speeds.
    pub pose: PoseRecord,
    /// Remembered objects, sorted by object id.
    pub percepts: Vec<Percept>,
}

#[derive(Clone, Debug)]
struct Remembered {
    kind: ObjectKind,
    x: f64,
    y: f64,
    last_seen_ns: i64,
}

/// The short-memory state machine, one memory per robot.
#[derive(Debug, Default)]
pub struct Memory {
    params: MemoryParams,
    robots: HashMap<RobotId, BTreeMap<String, Remembered>>,
}

impl Memory {
    /// A new operator state.
    pub fn new(params: MemoryParams) -> Self {
        Self {
            params,
            robots: HashMap::new(),
        }
    }

    /// Updates the robot's memory with one observation and returns its contents.
    pub fn perceive(&mut self, posed: Posed) -> Perceived {
        let t = posed.pose.t_ns;
        let pose = posed.pose.pose();
        let memory = self.robots.entry(posed.id).or_default();
        let mut seen: BTreeMap<&str, (ObjectKind, f64, f64, u32)> = BTreeMap::new();
        for d in &posed.detections {
            let (lx, ly) = d.measurement.robot_frame_xy();
            let (wx, wy) = pose.transform_point(lx, ly);
            let e = seen
                .entry(d.object_id.as_str())
                .or_insert((d.kind, 0.0, 0.0, 0));
            e.1 += wx;
            e.2 += wy;
            e.3 += 1;
        }
        for (id, (kind, sx, sy, n)) in &seen {
            memory.insert(
                (*id).to_string(),
                Remembered {
                    kind: *kind,
                    x: sx / f64::from(*n),
                    y: sy / f64::from(*n),
                    last_seen_ns: t,
                },
            );
        }
        let horizon = self.params.memory_ns;
        memory.retain(|_, r| t - r.last_seen_ns <= horizon);
        let percepts = memory
            .iter()
            .map(|(id, r)| Percept {
                robot: posed.pose.robot.clone(),
                t_ns: t,
                object_id: id.clone(),
                kind: r.kind,
                x: r.x,
                y: r.y,
                last_seen_ns: r.last_seen_ns,
                in_view: r.last_seen_ns == t,
            })
            .collect();
        Perceived {
            id: posed.id,
            pose: posed.pose,
            percepts,
        }
    }
}

impl Step for Memory {
    type In = Posed;
    type Out = Perceived;

    fn step(&mut self, _time: u64, record: Posed, out: &mut Vec<Perceived>) {
        out.push(self.perceive(record));
    }

    fn sort(records: &mut [Posed]) {
        // Robots do not interact here: any fixed order will do.
        records.sort_by_key(|p| (p.pose.t_ns, p.id));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointplan_schemas::{Detection, Measurement};

    fn posed(t_ns: i64, theta: f64, detections: Vec<Detection>) -> Posed {
        Posed {
            id: RobotId(0),
            pose: PoseRecord {
                robot: "r1".into(),
                t_ns,
                x: 0.0,
                y: 0.0,
                theta,
                v: 0.0,
                omega: 0.0,
            },
            detections,
        }
    }

    #[test]
    fn remembers_for_three_seconds_then_forgets() {
        let mut m = Memory::new(MemoryParams::default());
        let d = Detection {
            object_id: "box1".into(),
            kind: ObjectKind::Box,
            measurement: Measurement::RelativePose {
                x: 1.0,
                y: 0.0,
                theta: 0.0,
            },
        };
        // Facing +y, an object 1 m ahead is at (0, 1) in the world.
        let p = m.perceive(posed(0, std::f64::consts::FRAC_PI_2, vec![d]));
        assert!((p.percepts[0].x).abs() < 1e-12 && (p.percepts[0].y - 1.0).abs() < 1e-12);
        assert!(p.percepts[0].in_view);
        let p = m.perceive(posed(3_000_000_000, 0.0, vec![]));
        assert_eq!(p.percepts.len(), 1);
        assert!(!p.percepts[0].in_view);
        let p = m.perceive(posed(3_000_000_001, 0.0, vec![]));
        assert!(p.percepts.is_empty());
    }
}
