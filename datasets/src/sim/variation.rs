//! Demonstration families: how a run may differ from the recorded trials.
//!
//! The recorded trials are one arena, one search habit, 2 Hz logging and good
//! odometry. Demonstrations brought by users differ in all of these, so the
//! simulator can vary them, one knob each (all off by default):
//!
//! | knob | what changes | where |
//! |---|---|---|
//! | `SimConfig::tick_ns` | logging rate (50 ms ..= 10 s) | engine |
//! | [`Variation::pose_jitter_m`], [`Variation::heading_jitter_rad`] | white noise on every logged pose, as a jittery localiser gives | after the run |
//! | [`Variation::drift`] | odometry scale error of this size (both signs drawn), and heading drift of `drift · 0.1` rad per metre driven | robot bodies |
//! | [`Variation::pattern`] | how teleoperators search: the default coverage walk, a lawnmower, a spiral or a random walk | search routes |
//! | [`Variation::map`] | the arena mirrored (east–west), turned by quarter turns about the origin and scaled | after the run |
//! | `SimConfig::robots` | 3 or 4 robots per box: searchers who never push | scenario |
//! | [`Variation::later_boxes`] | each team delivers up to two more boxes, one after another, searching again after each delivery | scenario, engine |
//! | [`Variation::waiting_mate`] | the pusher that does not find the box waits in the base until told where it is | scenario, engine |
//!
//! A map transform changes the world the robots live in, not what they do: every
//! logged pose and the task map are transformed; detections, which are in the robot
//! frame, are mirrored when the map is, and every range scales with the map (a
//! scaled map scales the robots, the box and the sensors' reach with it). The
//! ground truth stays what the robots were doing.

use jointplan_schemas::{Area, Measurement, Observation, Pose2, TaskMap};

use super::world::wrap_angle;
use crate::rng::Rng;

/// How teleoperators search the search area.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum SearchPattern {
    /// The trials' habit: a walk to the least visited neighbouring waypoint,
    /// preferring the robot's own half and going straight.
    #[default]
    Coverage,
    /// Back and forth along the columns of the robot's half.
    Lawnmower,
    /// Round the robot's half from its edge inwards, then out again.
    Spiral,
    /// A random neighbouring waypoint every step, anywhere in the area.
    RandomWalk,
}

impl SearchPattern {
    /// Every pattern, in declaration order.
    pub const ALL: [SearchPattern; 4] = [
        SearchPattern::Coverage,
        SearchPattern::Lawnmower,
        SearchPattern::Spiral,
        SearchPattern::RandomWalk,
    ];

    /// The pattern's command-line name.
    pub fn name(self) -> &'static str {
        match self {
            SearchPattern::Coverage => "coverage",
            SearchPattern::Lawnmower => "lawnmower",
            SearchPattern::Spiral => "spiral",
            SearchPattern::RandomWalk => "random-walk",
        }
    }

    /// The pattern of a command-line name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }
}

/// A rigid transform and scale of the whole arena.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapTransform {
    /// Mirror east–west (x → −x) first.
    pub mirror: bool,
    /// Then turn counter-clockwise about the origin by this many quarter turns.
    pub quarter_turns: u8,
    /// Then scale every length by this factor (> 0).
    pub scale: f64,
}

impl Default for MapTransform {
    fn default() -> Self {
        Self {
            mirror: false,
            quarter_turns: 0,
            scale: 1.0,
        }
    }
}

impl MapTransform {
    /// Whether this transform changes nothing.
    pub fn is_identity(&self) -> bool {
        !self.mirror && self.quarter_turns.is_multiple_of(4) && self.scale == 1.0
    }

    /// A point of the original arena in the transformed one.
    pub fn point(&self, x: f64, y: f64) -> (f64, f64) {
        let x = if self.mirror { -x } else { x };
        let (x, y) = match self.quarter_turns % 4 {
            0 => (x, y),
            1 => (-y, x),
            2 => (-x, -y),
            _ => (y, -x),
        };
        (x * self.scale, y * self.scale)
    }

    /// A heading of the original arena in the transformed one.
    pub fn heading(&self, theta: f64) -> f64 {
        let theta = if self.mirror {
            std::f64::consts::PI - theta
        } else {
            theta
        };
        wrap_angle(theta + f64::from(self.quarter_turns % 4) * std::f64::consts::FRAC_PI_2)
    }

    fn pose(&self, p: Pose2) -> Pose2 {
        let (x, y) = self.point(p.x, p.y);
        Pose2::new(x, y, self.heading(p.theta))
    }

    fn area(&self, a: &Area) -> Area {
        let (x0, y0) = self.point(a.x_min, a.y_min);
        let (x1, y1) = self.point(a.x_max, a.y_max);
        Area {
            name: a.name.clone(),
            x_min: x0.min(x1),
            y_min: y0.min(y1),
            x_max: x0.max(x1),
            y_max: y0.max(y1),
        }
    }

    /// The task map in the transformed arena.
    pub fn task(&self, t: &TaskMap) -> TaskMap {
        TaskMap {
            base: self.area(&t.base),
            search: self.area(&t.search),
            destination: self.area(&t.destination),
            bounds: self.area(&t.bounds),
        }
    }

    /// One observation in the transformed arena.
    pub fn observation(&self, obs: &mut Observation) {
        let s = self.scale;
        if let Some(p) = obs.pose.as_mut() {
            *p = self.pose(*p);
        }
        if let Some(c) = obs.command.as_mut() {
            c.v *= s;
            if self.mirror {
                c.omega = -c.omega;
            }
        }
        if let Some(j) = obs.joystick.as_mut() {
            if self.mirror {
                j.turn = -j.turn;
            }
        }
        for d in &mut obs.detections {
            match &mut d.measurement {
                Measurement::RelativePose { x, y, theta } => {
                    *x *= s;
                    *y *= s;
                    if self.mirror {
                        *y = -*y;
                        *theta = wrap_angle(std::f64::consts::PI - *theta);
                    }
                }
                Measurement::RangeBearing {
                    range_m,
                    bearing_rad,
                } => {
                    *range_m *= s;
                    if self.mirror {
                        *bearing_rad = -*bearing_rad;
                    }
                }
            }
        }
        for ranges in [obs.laser.as_mut(), obs.sonar.as_mut()]
            .into_iter()
            .flatten()
        {
            for r in ranges.iter_mut() {
                *r *= s as f32;
            }
            if self.mirror {
                ranges.reverse();
            }
        }
    }
}

/// How one run differs from the recorded trials (see the module docs).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Variation {
    /// Standard deviation of white noise added to each logged position, m.
    pub pose_jitter_m: f64,
    /// Standard deviation of white noise added to each logged heading, rad.
    pub heading_jitter_rad: f64,
    /// Odometry scale error of this relative size, if set (the trials draw theirs
    /// up to 1 %).
    pub drift: Option<f64>,
    /// How teleoperators search.
    pub pattern: SearchPattern,
    /// The arena's transform.
    pub map: MapTransform,
    /// Boxes each team delivers after its first (0 ..= 2), in order: after each
    /// delivery both pushers search again. Band `m`'s boxes are `box{mK+1}` ..
    /// `box{mK+K}` with `K = later_boxes + 1`.
    pub later_boxes: usize,
    /// The pusher that does not find the first box waits (Idle) in the base instead
    /// of searching, and drives to the box once its mate has found it.
    pub waiting_mate: bool,
}

/// Stream kind of the pose jitter (after the scenario's kinds).
const STREAM_POSE_JITTER: u64 = 8;

impl Variation {
    /// Whether every knob is off: the run is as the trials are.
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Applies the logged-data knobs (jitter, map) to a finished run's observations
    /// and task map. `robot_index` gives each observation's robot number, for its
    /// own noise stream.
    pub(crate) fn apply(
        &self,
        seed: u64,
        observations: &mut [Observation],
        robot_index: impl Fn(&str) -> usize,
        task: &mut TaskMap,
    ) {
        let jitter = self.pose_jitter_m > 0.0 || self.heading_jitter_rad > 0.0;
        if jitter {
            let mut rngs: std::collections::HashMap<usize, Rng> = Default::default();
            for obs in observations.iter_mut() {
                let i = robot_index(&obs.robot);
                let rng = rngs.entry(i).or_insert_with(|| {
                    Rng::stream(seed, super::scenario::stream_id(STREAM_POSE_JITTER, i))
                });
                if let Some(p) = obs.pose.as_mut() {
                    p.x += rng.gaussian(0.0, self.pose_jitter_m);
                    p.y += rng.gaussian(0.0, self.pose_jitter_m);
                    p.theta = wrap_angle(p.theta + rng.gaussian(0.0, self.heading_jitter_rad));
                }
            }
        }
        if !self.map.is_identity() {
            for obs in observations.iter_mut() {
                self.map.observation(obs);
            }
            *task = self.map.task(task);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transforms_keep_relative_geometry() {
        let m = MapTransform {
            mirror: true,
            quarter_turns: 1,
            scale: 2.0,
        };
        // A robot at (1, 0) heading east sees a box 1 m ahead, at (2, 0).
        let robot = m.pose(Pose2::new(1.0, 0.0, 0.0));
        let boxp = m.point(2.0, 0.0);
        let mut obs = Observation::new("r1", 0);
        obs.detections.push(jointplan_schemas::Detection {
            object_id: "box1".into(),
            kind: jointplan_schemas::ObjectKind::Box,
            measurement: Measurement::RangeBearing {
                range_m: 1.0,
                bearing_rad: 0.3,
            },
        });
        m.observation(&mut obs);
        // Mirrored then turned: east becomes west, then south.
        assert!((robot.x - 0.0).abs() < 1e-12 && (robot.y + 2.0).abs() < 1e-12);
        assert!((boxp.1 + 4.0).abs() < 1e-12);
        assert!((robot.theta + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let Measurement::RangeBearing {
            range_m,
            bearing_rad,
        } = obs.detections[0].measurement
        else {
            unreachable!()
        };
        assert_eq!((range_m, bearing_rad), (2.0, -0.3));
        // The detection, placed from the transformed pose, lands where the
        // transformed world has the object.
        let seen = robot.transform_point(range_m * bearing_rad.cos(), range_m * bearing_rad.sin());
        let truth = m.point(1.0 + 0.3f64.cos(), 0.3f64.sin());
        assert!((seen.0 - truth.0).abs() < 1e-9 && (seen.1 - truth.1).abs() < 1e-9);
    }

    #[test]
    fn areas_stay_ordered() {
        let m = MapTransform {
            mirror: false,
            quarter_turns: 3,
            scale: 0.5,
        };
        let a = m.area(&Area {
            name: "a".into(),
            x_min: 1.0,
            y_min: 2.0,
            x_max: 3.0,
            y_max: 6.0,
        });
        assert!(a.x_min < a.x_max && a.y_min < a.y_max);
        assert!(a.contains(m.point(2.0, 4.0).0, m.point(2.0, 4.0).1));
    }

    #[test]
    fn pattern_names_round_trip() {
        for p in SearchPattern::ALL {
            assert_eq!(SearchPattern::from_name(p.name()), Some(p));
        }
    }
}
