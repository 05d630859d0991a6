//! The record types: one robot observation, and what the pipeline derives from it.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A planar pose in metres and radians, in whichever frame the holder states.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct Pose2 {
    /// x in metres.
    pub x: f64,
    /// y in metres.
    pub y: f64,
    /// Heading in radians, counter-clockwise from the x axis.
    pub theta: f64,
}

impl Pose2 {
    /// A pose from its parts.
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    /// Maps a point given in this pose's frame into the frame the pose is expressed in:
    /// `world_from_robot * p`.
    pub fn transform_point(&self, local_x: f64, local_y: f64) -> (f64, f64) {
        let (s, c) = self.theta.sin_cos();
        (
            self.x + c * local_x - s * local_y,
            self.y + s * local_x + c * local_y,
        )
    }

    /// Euclidean distance between the positions of two poses.
    pub fn distance(&self, other: &Pose2) -> f64 {
        (self.x - other.x).hypot(self.y - other.y)
    }
}

/// A motor command of a differential-drive robot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct Command {
    /// Translational speed, m/s.
    pub v: f64,
    /// Rotational speed, rad/s.
    pub omega: f64,
}

/// The teleoperator's joystick deflection, each axis in [-1, 1].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct Joystick {
    /// Forward axis.
    pub forward: f64,
    /// Turn axis (positive turns left).
    pub turn: f64,
}

/// What a detected object is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObjectKind {
    /// A box to be found and pushed.
    Box,
    /// Another robot.
    Robot,
    /// A static landmark.
    Landmark,
    /// The base station.
    Base,
    /// Anything else.
    Other,
}

impl ObjectKind {
    /// Every kind, in declaration order.
    pub const ALL: [ObjectKind; 5] = [
        ObjectKind::Box,
        ObjectKind::Robot,
        ObjectKind::Landmark,
        ObjectKind::Base,
        ObjectKind::Other,
    ];

    /// The lowercase name used in files.
    pub const fn as_str(self) -> &'static str {
        match self {
            ObjectKind::Box => "box",
            ObjectKind::Robot => "robot",
            ObjectKind::Landmark => "landmark",
            ObjectKind::Base => "base",
            ObjectKind::Other => "other",
        }
    }
}

impl fmt::Display for ObjectKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ObjectKind {
    type Err = crate::Error;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ObjectKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| crate::Error::UnknownVariant {
                what: "object kind",
                value: s.to_string(),
            })
    }
}

/// Where a detected object is, relative to the observing robot.
///
/// In files, tagged by a `type` field (`relative_pose`, `range_bearing`); between
/// workers, by variant index (serde in [`crate::compact`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Measurement {
    /// The object's pose in the robot frame.
    RelativePose {
        /// Forward offset, m.
        x: f64,
        /// Leftward offset, m.
        y: f64,
        /// Object heading relative to the robot heading, rad.
        theta: f64,
    },
    /// Range and bearing from the robot.
    RangeBearing {
        /// Range, m.
        range_m: f64,
        /// Bearing, rad, counter-clockwise from the robot's heading.
        bearing_rad: f64,
    },
}

impl Measurement {
    /// The detected position in the robot frame (forward, left), metres.
    pub fn robot_frame_xy(&self) -> (f64, f64) {
        match *self {
            Measurement::RelativePose { x, y, .. } => (x, y),
            Measurement::RangeBearing {
                range_m,
                bearing_rad,
            } => (range_m * bearing_rad.cos(), range_m * bearing_rad.sin()),
        }
    }

    /// Range from the robot, metres.
    pub fn range(&self) -> f64 {
        let (x, y) = self.robot_frame_xy();
        x.hypot(y)
    }
}

/// One recognised object in one observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// The object's unique id (a fiducial id, a barcode's subject, a robot id).
    pub object_id: String,
    /// What the object is.
    pub kind: ObjectKind,
    /// Where it is relative to the observer.
    pub measurement: Measurement,
}

/// One timestamped observation of one robot: the unit every source decodes to.
///
/// In files, absent options are left out; between workers every field is written
/// (`Serialize` in [`crate::compact`]).
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct Observation {
    /// The robot's id, as the input names it.
    pub robot: String,
    /// Time stamp, integer nanoseconds since the Unix epoch.
    pub t_ns: i64,
    /// Logged odometry pose, if the source has one.
    #[serde(default)]
    pub pose: Option<Pose2>,
    /// Motor command in force at this time.
    #[serde(default)]
    pub command: Option<Command>,
    /// Joystick input.
    #[serde(default)]
    pub joystick: Option<Joystick>,
    /// Objects recognised in this observation.
    #[serde(default)]
    pub detections: Vec<Detection>,
    /// Laser ranges, 181 beams over 0–180°, metres.
    #[serde(default)]
    pub laser: Option<Vec<f32>>,
    /// Sonar ranges, 16 transducers, metres.
    #[serde(default)]
    pub sonar: Option<Vec<f32>>,
}

impl Observation {
    /// An observation with only a robot and a time stamp.
    pub fn new(robot: impl Into<String>, t_ns: i64) -> Self {
        Self {
            robot: robot.into(),
            t_ns,
            pose: None,
            command: None,
            joystick: None,
            detections: Vec::new(),
            laser: None,
            sonar: None,
        }
    }

    /// Checks that every number is finite. Returns the first offending field.
    pub fn first_non_finite(&self) -> Option<&'static str> {
        if let Some(p) = &self.pose {
            if !(p.x.is_finite() && p.y.is_finite() && p.theta.is_finite()) {
                return Some("pose");
            }
        }
        if let Some(c) = &self.command {
            if !(c.v.is_finite() && c.omega.is_finite()) {
                return Some("command");
            }
        }
        if let Some(j) = &self.joystick {
            if !(j.forward.is_finite() && j.turn.is_finite()) {
                return Some("joystick");
            }
        }
        for d in &self.detections {
            let ok = match d.measurement {
                Measurement::RelativePose { x, y, theta } => {
                    x.is_finite() && y.is_finite() && theta.is_finite()
                }
                Measurement::RangeBearing {
                    range_m,
                    bearing_rad,
                } => range_m.is_finite() && bearing_rad.is_finite(),
            };
            if !ok {
                return Some("detection");
            }
        }
        // Laser and sonar legitimately carry +inf for "no return"; NaN is not allowed.
        if self.laser.iter().flatten().any(|r| r.is_nan()) {
            return Some("laser");
        }
        if self.sonar.iter().flatten().any(|r| r.is_nan()) {
            return Some("sonar");
        }
        None
    }
}

/// A robot pose in the world (odometry) frame at one time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    /// Robot id.
    pub robot: String,
    /// Time stamp, ns since the Unix epoch.
    pub t_ns: i64,
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// Heading, rad.
    pub theta: f64,
    /// Translational speed in force, m/s (commanded, or estimated from poses).
    pub v: f64,
    /// Rotational speed in force, rad/s.
    pub omega: f64,
}

impl PoseRecord {
    /// The pose part.
    pub fn pose(&self) -> Pose2 {
        Pose2::new(self.x, self.y, self.theta)
    }
}

/// A tracked object in the world frame as one robot remembers it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Percept {
    /// The robot that remembers the object.
    pub robot: String,
    /// Time of this memory state, ns.
    pub t_ns: i64,
    /// Object id.
    pub object_id: String,
    /// Object kind.
    pub kind: ObjectKind,
    /// World-frame x, m.
    pub x: f64,
    /// World-frame y, m.
    pub y: f64,
    /// When the object was last seen, ns.
    pub last_seen_ns: i64,
    /// Whether the object is in view at `t_ns` (false: remembered only).
    pub in_view: bool,
}

/// A tagged event: an observer saw a subject that matters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Time, ns.
    pub t_ns: i64,
    /// Event kind, e.g. `SEESBOX`.
    pub kind: String,
    /// Observing robot.
    pub observer: String,
    /// The subject seen (object or robot id).
    pub subject: String,
    /// Importance added to the affinity between observer and subject.
    pub importance: f64,
}

/// One of HAMMER's five hypotheses (inverse–forward model pairs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Hypothesis {
    /// Stay still.
    Idle,
    /// Move towards unexplored space.
    Search,
    /// Move towards a remembered object.
    Approach,
    /// Push a box towards the destination area.
    Push,
    /// Return to the base.
    Dock,
}

impl Hypothesis {
    /// All hypotheses, in a fixed order used for tie-breaks and array indices.
    pub const ALL: [Hypothesis; 5] = [
        Hypothesis::Idle,
        Hypothesis::Search,
        Hypothesis::Approach,
        Hypothesis::Push,
        Hypothesis::Dock,
    ];

    /// Name as written in files.
    pub const fn as_str(self) -> &'static str {
        match self {
            Hypothesis::Idle => "Idle",
            Hypothesis::Search => "Search",
            Hypothesis::Approach => "Approach",
            Hypothesis::Push => "Push",
            Hypothesis::Dock => "Dock",
        }
    }

    /// One-letter code used in figures.
    pub const fn letter(self) -> char {
        match self {
            Hypothesis::Idle => 'I',
            Hypothesis::Search => 'S',
            Hypothesis::Approach => 'A',
            Hypothesis::Push => 'P',
            Hypothesis::Dock => 'D',
        }
    }

    /// Index into [`Hypothesis::ALL`].
    pub const fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for Hypothesis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Hypothesis {
    type Err = crate::Error;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Hypothesis::ALL
            .into_iter()
            .find(|h| h.as_str() == s)
            .ok_or_else(|| crate::Error::UnknownVariant {
                what: "hypothesis",
                value: s.to_string(),
            })
    }
}

/// Whether one hypothesis's prediction matched what one robot did at one tick.
///
/// A judgement can be revised once later ticks tell what the robot was doing (HAMMER
/// revises a drive towards the base after a delivery that turns out to be the next
/// search): the revision is a second record of the same robot, tick and hypothesis,
/// with `revised` set and `coherent` flipped. The latest record of a key holds.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Coherence {
    /// Robot id.
    pub robot: String,
    /// Time of the state the prediction started from, ns.
    pub t_ns: i64,
    /// The hypothesis.
    pub hypothesis: Hypothesis,
    /// Binary coherence.
    pub coherent: bool,
    /// Whether this record revises an earlier judgement of the same tick and
    /// hypothesis (absent in files written before revisions: false).
    #[serde(default)]
    pub revised: bool,
}

/// The cluster one entity belongs to at one time.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Assignment {
    /// Entity id (a robot, or a tracked object such as a box).
    pub entity: String,
    /// Time, ns.
    pub t_ns: i64,
    /// Cluster id, stable across revisions.
    pub cluster: u32,
}

/// Accumulated confidence of each hypothesis over one plan step.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Default, Serialize, Deserialize,
)]
pub struct Confidence {
    /// Idle.
    #[serde(rename = "Idle")]
    pub idle: u64,
    /// Search.
    #[serde(rename = "Search")]
    pub search: u64,
    /// Approach.
    #[serde(rename = "Approach")]
    pub approach: u64,
    /// Push.
    #[serde(rename = "Push")]
    pub push: u64,
    /// Dock.
    #[serde(rename = "Dock")]
    pub dock: u64,
}

impl Confidence {
    /// Builds from counts in [`Hypothesis::ALL`] order.
    pub fn from_counts(c: [u64; 5]) -> Self {
        Self {
            idle: c[0],
            search: c[1],
            approach: c[2],
            push: c[3],
            dock: c[4],
        }
    }

    /// Counts in [`Hypothesis::ALL`] order.
    pub fn counts(&self) -> [u64; 5] {
        [self.idle, self.search, self.approach, self.push, self.dock]
    }

    /// The hypothesis with the highest confidence; ties go to the earlier one in
    /// [`Hypothesis::ALL`] order except that Idle never wins a tie.
    pub fn argmax(&self) -> Hypothesis {
        let c = self.counts();
        let mut best = 0;
        for i in 1..5 {
            if c[i] > c[best] || (best == 0 && c[i] == c[best]) {
                best = i;
            }
        }
        if c.iter().all(|&x| x == 0) {
            return Hypothesis::Idle;
        }
        Hypothesis::ALL[best]
    }
}

/// One step of one robot's plan.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct PlanStep {
    /// Robot id.
    pub robot: String,
    /// Start, ns (inclusive).
    pub start_ns: i64,
    /// End, ns: the start of the next step, or the last observation.
    pub end_ns: i64,
    /// The action, argmax of confidence.
    pub action: Hypothesis,
    /// Cluster id.
    pub cluster: u32,
    /// The robots this step is a joint action with: in the same cluster, overlapping
    /// in time, and physically coupled over the overlap (see [`JointEvidence`]).
    pub joint_with: Vec<String>,
    /// Accumulated confidence per hypothesis.
    pub confidence: Confidence,
    /// What makes this step joint with each robot of `joint_with`, in the same order.
    #[serde(default)]
    pub joint: Vec<JointEvidence>,
}

/// Why a step is joint with one other robot's step: how long they overlap, how far
/// apart the robots were, and the object both were at, if that is what coupled them.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct JointEvidence {
    /// The other robot.
    pub robot: String,
    /// Length of the overlap of the two steps, ns.
    pub overlap_ns: i64,
    /// Mean distance between the robots over the overlap, mm.
    pub mean_distance_mm: u32,
    /// The remembered object both robots were at for most of the overlap, if any.
    pub object: Option<String>,
}

/// Robots acting jointly: the steps linked by joint evidence, from the first to the
/// last moment two of them act together.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Coalition {
    /// The robots, sorted.
    pub robots: Vec<String>,
    /// Start of the earliest overlap of two of its steps, ns.
    pub start_ns: i64,
    /// End of the latest overlap of two of its steps, ns.
    pub end_ns: i64,
    /// The action of its steps (the one covering most of their time if they differ).
    pub action: Hypothesis,
    /// The object most of its joint evidence names, if any.
    pub object: Option<String>,
}

/// A multirobot joint action plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Robot ids, sorted.
    pub robots: Vec<String>,
    /// Number of clusters.
    pub clusters: u32,
    /// First observation, ns.
    pub start_ns: i64,
    /// Last observation, ns.
    pub end_ns: i64,
    /// `(end_ns - start_ns)` in seconds.
    pub total_time_s: f64,
    /// Steps, by robot then time.
    pub steps: Vec<PlanStep>,
    /// The coalitions the joint steps form, by start time (derived from `steps`).
    #[serde(default)]
    pub coalitions: Vec<Coalition>,
}

impl Plan {
    /// The steps of one robot, in time order.
    pub fn steps_of<'a>(&'a self, robot: &'a str) -> impl Iterator<Item = &'a PlanStep> + 'a {
        self.steps.iter().filter(move |s| s.robot == robot)
    }

    /// The action a robot performs at time `t_ns`, if it is covered by a step.
    pub fn action_at(&self, robot: &str, t_ns: i64) -> Option<&PlanStep> {
        let mut last = None;
        for s in self.steps.iter().filter(|s| s.robot == robot) {
            if s.start_ns <= t_ns {
                last = Some(s);
            }
        }
        last.filter(|s| t_ns <= s.end_ns)
    }
}

/// An axis-aligned rectangular area of the task map, world frame, metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Area {
    /// Name, e.g. `base`.
    pub name: String,
    /// Lower x bound.
    pub x_min: f64,
    /// Lower y bound.
    pub y_min: f64,
    /// Upper x bound.
    pub x_max: f64,
    /// Upper y bound.
    pub y_max: f64,
}

impl Area {
    /// The centre point.
    pub fn centre(&self) -> (f64, f64) {
        (
            0.5 * (self.x_min + self.x_max),
            0.5 * (self.y_min + self.y_max),
        )
    }

    /// Whether a point lies inside (bounds included).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.x_min && x <= self.x_max && y >= self.y_min && y <= self.y_max
    }

    /// Distance from a point to the area (0 inside).
    pub fn distance(&self, x: f64, y: f64) -> f64 {
        let dx = (self.x_min - x).max(0.0).max(x - self.x_max);
        let dy = (self.y_min - y).max(0.0).max(y - self.y_max);
        dx.hypot(dy)
    }
}

/// What the robots know a priori about the task: where the base is, where boxes
/// are searched for, where they must be pushed. This is task configuration, not
/// ground truth of what the robots do; MCAP files carry it as the `jointplan.task`
/// metadata record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskMap {
    /// Area 1: the base, where robots start and dock.
    pub base: Area,
    /// Area 2: where boxes are searched for.
    pub search: Area,
    /// Area 3: where boxes must be pushed.
    pub destination: Area,
    /// Outer bounds of the arena.
    pub bounds: Area,
}

/// One revision of the plan: the steps retracted and added at one event time, as
/// differences against the previous revision.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Revision {
    /// Event time of the revision, ns: the plan of all observations up to it.
    pub t_ns: i64,
    /// Wall-clock time since the run started when the revision was produced, ns.
    pub wall_ns: u64,
    /// Steps no longer in the plan.
    pub retracted: Vec<PlanStep>,
    /// Steps new in the plan.
    pub added: Vec<PlanStep>,
}

impl Plan {
    /// An empty plan.
    pub fn empty() -> Self {
        Plan {
            robots: Vec::new(),
            clusters: 0,
            start_ns: 0,
            end_ns: 0,
            total_time_s: 0.0,
            steps: Vec::new(),
            coalitions: Vec::new(),
        }
    }
}
