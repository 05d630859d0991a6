//! Whether two overlapping steps of two robots are one joint action.
//!
//! Sharing a cluster and overlapping in time is not enough: two robots searching one
//! room in sync share a cluster, yet each searches on its own. Two steps are joint
//! only when the robots are *physically coupled* over the overlap (the reading of the
//! method's own demonstration: Search and Approach are independent even when
//! synchronised, Push is tightly coupled):
//!
//! - **at the same object**: for at least `min_fraction` of the paired ticks both
//!   robots act on the same remembered object (of a kind in `object_kinds`): it is
//!   within `object_reach_m` of the robot and in front of it (within
//!   `object_bearing_rad` of its heading), as a pushed box is and a box the robot
//!   turns away from is not. Each robot measures against its own estimate of the
//!   object, so odometry drift between the robots does not matter; or
//! - **moving together**: for at least `min_fraction` of the paired ticks the robots
//!   are within `coupling_distance_m` of each other, both move (speed at least
//!   `min_speed`), with headings within `max_heading_diff_rad` and speeds within
//!   `max_speed_diff` of each other, and their distance over those ticks is steady
//!   (standard deviation at most `max_distance_std_m`).
//!
//! With `same_action` (the default) the two steps must also have the same action: a
//! joint action is one action done together, so a robot waiting at a box is not
//! pushing it with the robot that pushes.
//!
//! Ticks are paired by time: each tick of the robot whose name sorts first takes the
//! other robot's nearest tick within `pair_tolerance_ms`, both inside the overlap. The
//! pairing and so the answer are the same whichever step asks, and depend only on
//! ticks inside the overlap: a step's evidence never changes once both steps are
//! over. Fewer than `min_ticks` pairs are not enough evidence.

use jointplan_schemas::{EntityId, ObjectKind, PoseRecord, RobotId};
use serde::{Deserialize, Serialize};

use crate::memory::Perceived;

/// Thresholds of physical coupling. Reconstructed choices; see the module docs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CouplingParams {
    /// Joint steps have the same action.
    pub same_action: bool,
    /// Object kinds robots act on jointly.
    pub object_kinds: Vec<ObjectKind>,
    /// A robot within this distance of a remembered object is at it, m. Pushers of a
    /// box stand about half a box and half a robot from its centre.
    pub object_reach_m: f64,
    /// An object acted on lies within this angle of the robot's heading, rad.
    pub object_bearing_rad: f64,
    /// Robots moving together stay within this distance of each other, m: about two
    /// robot widths, closer than robots that merely drive the same way.
    pub coupling_distance_m: f64,
    /// Robots moving together head within this angle of each other, rad.
    pub max_heading_diff_rad: f64,
    /// Robots moving together have speeds within this of each other, m/s.
    pub max_speed_diff: f64,
    /// A robot slower than this is not moving, m/s.
    pub min_speed: f64,
    /// The distance of robots moving together varies at most this much (standard
    /// deviation), m.
    pub max_distance_std_m: f64,
    /// The fraction of the paired ticks a coupling must hold for.
    pub min_fraction: f64,
    /// Fewer paired ticks than this are not evidence.
    pub min_ticks: usize,
    /// Two robots' ticks at most this far apart in time are paired, ms.
    pub pair_tolerance_ms: u64,
}

impl Default for CouplingParams {
    fn default() -> Self {
        Self {
            same_action: true,
            object_kinds: vec![ObjectKind::Box],
            object_reach_m: 1.2,
            object_bearing_rad: std::f64::consts::FRAC_PI_2,
            coupling_distance_m: 1.0,
            max_heading_diff_rad: 0.5,
            max_speed_diff: 0.1,
            min_speed: 0.05,
            max_distance_std_m: 0.25,
            min_fraction: 0.5,
            min_ticks: 3,
            pair_tolerance_ms: 1_000,
        }
    }
}

impl CouplingParams {
    /// One line for the run summary.
    pub fn summary(&self) -> String {
        let kinds: Vec<&str> = self.object_kinds.iter().map(|k| k.as_str()).collect();
        format!(
            "joint = same cluster{} + overlap + coupled for {:.0}% of ≥{} paired ticks \
             (±{} ms): at one {} within {} m and {} rad of heading, or moving together within {} m (Δheading ≤ {} \
             rad, Δspeed ≤ {} m/s, speed ≥ {} m/s, distance sd ≤ {} m)",
            if self.same_action { " + action" } else { "" },
            self.min_fraction * 100.0,
            self.min_ticks,
            self.pair_tolerance_ms,
            if kinds.is_empty() {
                "(no object kind)".to_string()
            } else {
                kinds.join("/")
            },
            self.object_reach_m,
            self.object_bearing_rad,
            self.coupling_distance_m,
            self.max_heading_diff_rad,
            self.max_speed_diff,
            self.min_speed,
            self.max_distance_std_m,
        )
    }
}

/// What the plan needs of one robot tick to judge coupling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Motion {
    /// The robot.
    pub robot: RobotId,
    /// Time, ns.
    pub t_ns: i64,
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// Heading, rad.
    pub theta: f64,
    /// Translational speed, m/s.
    pub v: f64,
    /// The nearest remembered object of a coupling kind within reach and in front of
    /// the robot, if any.
    pub near: Option<EntityId>,
}

impl Motion {
    /// The motion of one perceived tick.
    pub fn of(p: &Perceived, params: &CouplingParams) -> Self {
        let PoseRecord {
            t_ns,
            x,
            y,
            theta,
            v,
            ..
        } = &p.pose;
        let near = p
            .objects
            .iter()
            .filter(|o| params.object_kinds.contains(&o.kind))
            .filter(|o| {
                let bearing = (o.y - y).atan2(o.x - x);
                angle_diff(bearing, *theta) <= params.object_bearing_rad
            })
            .map(|o| ((o.x - x).hypot(o.y - y), o))
            .filter(|(d, _)| *d <= params.object_reach_m)
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.object.cmp(&b.1.object)))
            .map(|(_, o)| o.object);
        Self {
            robot: p.id,
            t_ns: *t_ns,
            x: *x,
            y: *y,
            theta: *theta,
            v: *v,
            near,
        }
    }
}

/// One tick of a robot's motion track (the robot is the track's); the object it is at
/// by its id (named in the plan's `EntityNames` only when evidence reports it).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Tick {
    pub t_ns: i64,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub near: Option<EntityId>,
}

impl Tick {
    /// The track tick of `m`.
    pub(crate) fn of(m: Motion) -> Self {
        Self {
            t_ns: m.t_ns,
            x: m.x,
            y: m.y,
            theta: m.theta,
            v: m.v,
            near: m.near,
        }
    }
}

/// Inserts a tick into a time-sorted track (a repeated time replaces the tick).
pub(crate) fn insert(track: &mut Vec<Tick>, tick: Tick) {
    match track.last() {
        Some(last) if last.t_ns < tick.t_ns => track.push(tick),
        None => track.push(tick),
        _ => match track.binary_search_by_key(&tick.t_ns, |t| t.t_ns) {
            Ok(i) => track[i] = tick,
            Err(i) => track.insert(i, tick),
        },
    }
}

/// The smallest absolute difference of two angles, rad.
pub(crate) fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}
