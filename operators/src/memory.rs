//! Turns robot-frame detections into world-frame object estimates and remembers
//! each object for a while after it was last seen.
//!
//! Inputs are `(Posed, time)` exchanged by robot; outputs one [`Perceived`] per input:
//! the robot's pose and every object it remembers at that time, each a [`Seen`] that
//! names the object by its [`EntityId`] (the hash of its name: no string per tick).
//! The name goes along once, in the first output of this worker's memory that holds
//! the object ([`Perceived::named`]), for whatever names objects on output. An object seen at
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
//! use jointplan_schemas::{Detection, EntityId, Measurement, ObjectKind, PoseRecord, RobotId};
//!
//! let mut memory = Memory::new(MemoryParams::default());
//! let pose = PoseRecord { robot: "r1".into(), t_ns: 0, x: 1.0, y: 0.0, theta: 0.0, v: 0.0, omega: 0.0 };
//! let seen = Detection { object_id: "box1".into(), kind: ObjectKind::Box,
//!     measurement: Measurement::RangeBearing { range_m: 2.0, bearing_rad: 0.0 } };
//! let p = memory.perceive(Posed { id: RobotId(0), pose, detections: vec![seen] });
//! assert_eq!(p.objects[0].x, 3.0);
//! assert_eq!(p.named, vec![(EntityId::of("box1"), "box1".to_string())]);
//! ```

use foldhash::{HashMap, HashMapExt, HashSet};
use std::collections::BTreeMap;

use jointplan_schemas::{EntityId, ObjectKind, Percept, PoseRecord, RobotId};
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

/// One object a robot remembers, at one of its ticks (the tick is the record's that
/// holds it). `Copy`: no name, the object is its id.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Seen {
    /// The object.
    pub object: EntityId,
    /// Its kind.
    pub kind: ObjectKind,
    /// World-frame x, m.
    pub x: f64,
    /// World-frame y, m.
    pub y: f64,
    /// When it was last seen, ns.
    pub last_seen_ns: i64,
    /// Whether it is in view at the tick (false: remembered only).
    pub in_view: bool,
}

impl Seen {
    /// The exported record of this memory at `t_ns`, named.
    pub fn percept(&self, robot: &str, t_ns: i64, object: &str) -> Percept {
        Percept {
            robot: robot.to_owned(),
            t_ns,
            object_id: object.to_owned(),
            kind: self.kind,
            x: self.x,
            y: self.y,
            last_seen_ns: self.last_seen_ns,
            in_view: self.in_view,
        }
    }
}

/// A robot's pose and what it remembers, at one observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Perceived {
    /// The robot's id in this run.
    pub id: RobotId,
    /// The robot as an entity others see: the id of its name.
    pub entity: EntityId,
    /// Pose and speeds.
    pub pose: PoseRecord,
    /// Remembered objects, sorted by id.
    pub objects: Vec<Seen>,
    /// The names of the objects among `objects` this worker's memory holds for the
    /// first time (usually none).
    pub named: Vec<(EntityId, String)>,
}

#[derive(Clone, Debug)]
struct Remembered {
    kind: ObjectKind,
    x: f64,
    y: f64,
    last_seen_ns: i64,
}

/// One robot's memory.
#[derive(Debug)]
struct RobotMemory {
    entity: EntityId,
    objects: BTreeMap<EntityId, Remembered>,
}

/// The short-memory state machine, one memory per robot.
#[derive(Debug, Default)]
pub struct Memory {
    params: MemoryParams,
    robots: HashMap<RobotId, RobotMemory>,
    /// The objects whose names have gone out.
    named: HashSet<EntityId>,
}

impl Memory {
    /// A new operator state.
    pub fn new(params: MemoryParams) -> Self {
        Self {
            params,
            robots: HashMap::new(),
            named: HashSet::default(),
        }
    }

    /// Updates the robot's memory with one observation and returns its contents.
    pub fn perceive(&mut self, posed: Posed) -> Perceived {
        let t = posed.pose.t_ns;
        let pose = posed.pose.pose();
        let memory = self.robots.entry(posed.id).or_insert_with(|| RobotMemory {
            entity: EntityId::of(&posed.pose.robot),
            objects: BTreeMap::new(),
        });
        let mut named = Vec::new();
        let mut seen: BTreeMap<EntityId, (ObjectKind, f64, f64, u32)> = BTreeMap::new();
        for d in &posed.detections {
            let (lx, ly) = d.measurement.robot_frame_xy();
            let (wx, wy) = pose.transform_point(lx, ly);
            let id = EntityId::of(&d.object_id);
            if self.named.insert(id) {
                named.push((id, d.object_id.clone()));
            }
            let e = seen.entry(id).or_insert((d.kind, 0.0, 0.0, 0));
            e.1 += wx;
            e.2 += wy;
            e.3 += 1;
        }
        for (id, (kind, sx, sy, n)) in seen {
            memory.objects.insert(
                id,
                Remembered {
                    kind,
                    x: sx / f64::from(n),
                    y: sy / f64::from(n),
                    last_seen_ns: t,
                },
            );
        }
        let horizon = self.params.memory_ns;
        memory.objects.retain(|_, r| t - r.last_seen_ns <= horizon);
        let objects = memory
            .objects
            .iter()
            .map(|(&id, r)| Seen {
                object: id,
                kind: r.kind,
                x: r.x,
                y: r.y,
                last_seen_ns: r.last_seen_ns,
                in_view: r.last_seen_ns == t,
            })
            .collect();
        Perceived {
            id: posed.id,
            entity: memory.entity,
            pose: posed.pose,
            objects,
            named,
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
        assert!((p.objects[0].x).abs() < 1e-12 && (p.objects[0].y - 1.0).abs() < 1e-12);
        assert!(p.objects[0].in_view);
        assert_eq!(p.named.len(), 1);
        let p = m.perceive(posed(3_000_000_000, 0.0, vec![]));
        assert_eq!(p.objects.len(), 1);
        assert!(!p.objects[0].in_view);
        assert!(p.named.is_empty(), "a name goes out once");
        let p = m.perceive(posed(3_000_000_001, 0.0, vec![]));
        assert!(p.objects.is_empty());
    }
}
