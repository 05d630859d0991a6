//! Gives every observation a pose: the logged odometry pose, or motor commands
//! integrated with the differential-drive (unicycle) model.
//!
//! Inputs are `(Observation, time)`, already exchanged by robot id; outputs are one
//! [`Posed`] per observation, at the observation's time. Each robot's records are
//! processed in time order (see [`crate::ordered`]). When an observation carries a
//! logged pose, that pose is used and the speeds are the logged command, or else the
//! finite difference to the previous pose. When it carries only a command, the
//! previous command is integrated exactly along its arc over the elapsed time, from
//! the robot's initial pose (the origin unless configured).
//!
//! # Examples
//!
//! ```
//! use jointplan_operators::odometry::{integrate, OdometryParams};
//! use jointplan_schemas::{Command, Pose2};
//!
//! // Half a second at 0.4 m/s straight ahead.
//! let p = integrate(Pose2::new(0.0, 0.0, 0.0), Command { v: 0.4, omega: 0.0 }, 0.5);
//! assert!((p.x - 0.2).abs() < 1e-12);
//! let _ = OdometryParams::default();
//! ```

use foldhash::{HashMap, HashMapExt};
use std::collections::BTreeMap;

use jointplan_schemas::{Command, Detection, Observation, Pose2, PoseRecord, RobotId};
use serde::{Deserialize, Serialize};

use crate::ordered::Step;

/// An observation reduced to what later operators need: its pose, and what it saw.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Posed {
    /// The robot's id in this run.
    pub id: RobotId,
    /// The pose and speeds at the observation's time.
    pub pose: PoseRecord,
    /// The detections of the observation, in the robot frame.
    pub detections: Vec<Detection>,
}

/// Parameters of the odometry operator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct OdometryParams {
    /// Start pose per robot for command-only sources; robots not listed start at the origin.
    pub initial_poses: BTreeMap<String, Pose2>,
}

/// Integrates a unicycle exactly along its arc.
pub fn integrate(pose: Pose2, cmd: Command, dt_s: f64) -> Pose2 {
    let theta1 = pose.theta + cmd.omega * dt_s;
    let (x, y) = if cmd.omega.abs() < 1e-9 {
        let (s, c) = pose.theta.sin_cos();
        (pose.x + cmd.v * dt_s * c, pose.y + cmd.v * dt_s * s)
    } else {
        let r = cmd.v / cmd.omega;
        (
            pose.x + r * (theta1.sin() - pose.theta.sin()),
            pose.y - r * (theta1.cos() - pose.theta.cos()),
        )
    };
    Pose2::new(x, y, wrap_angle(theta1))
}

/// Wraps an angle into (-π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = a.rem_euclid(two_pi);
    if r > std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

#[derive(Clone, Debug)]
struct RobotOdometry {
    t_ns: i64,
    pose: Pose2,
    command: Command,
}

/// The odometry state machine, one entry per robot.
#[derive(Debug, Default)]
pub struct Odometry {
    params: OdometryParams,
    robots: HashMap<RobotId, RobotOdometry>,
}

impl Odometry {
    /// A new operator state.
    pub fn new(params: OdometryParams) -> Self {
        Self {
            params,
            robots: HashMap::new(),
        }
    }

    /// Computes the pose of one observation (records of one robot in time order).
    pub fn pose_of(&mut self, id: RobotId, obs: &Observation) -> PoseRecord {
        let prev = self.robots.get(&id).cloned();
        let (pose, v, omega) = match (obs.pose, &prev) {
            (Some(p), Some(prev)) => {
                let dt = (obs.t_ns - prev.t_ns) as f64 * 1e-9;
                let (v, w) = match obs.command {
                    Some(c) => (c.v, c.omega),
                    None if dt > 0.0 => {
                        let (s, c) = prev.pose.theta.sin_cos();
                        let dx = p.x - prev.pose.x;
                        let dy = p.y - prev.pose.y;
                        (
                            (c * dx + s * dy) / dt,
                            wrap_angle(p.theta - prev.pose.theta) / dt,
                        )
                    }
                    None => (0.0, 0.0),
                };
                (p, v, w)
            }
            (Some(p), None) => {
                let c = obs.command.unwrap_or_default();
                (p, c.v, c.omega)
            }
            (None, Some(prev)) => {
                let dt = ((obs.t_ns - prev.t_ns) as f64 * 1e-9).max(0.0);
                let p = integrate(prev.pose, prev.command, dt);
                let c = obs.command.unwrap_or(prev.command);
                (p, c.v, c.omega)
            }
            (None, None) => {
                let p = self
                    .params
                    .initial_poses
                    .get(&obs.robot)
                    .copied()
                    .unwrap_or_default();
                let c = obs.command.unwrap_or_default();
                (p, c.v, c.omega)
            }
        };
        self.robots.insert(
            id,
            RobotOdometry {
                t_ns: obs.t_ns,
                pose,
                command: obs.command.unwrap_or(Command { v, omega }),
            },
        );
        PoseRecord {
            robot: obs.robot.clone(),
            t_ns: obs.t_ns,
            x: pose.x,
            y: pose.y,
            theta: pose.theta,
            v,
            omega,
        }
    }
}

impl Step for Odometry {
    type In = (RobotId, Observation);
    type Out = Posed;

    fn step(&mut self, _time: u64, (id, record): (RobotId, Observation), out: &mut Vec<Posed>) {
        let pose = self.pose_of(id, &record);
        out.push(Posed {
            id,
            pose,
            detections: record.detections,
        });
    }

    fn sort(records: &mut [(RobotId, Observation)]) {
        // Robots do not interact here: any fixed order will do.
        records.sort_by_key(|(id, o)| (o.t_ns, *id));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_integration_closes_a_circle() {
        // A full circle at ω = 1 rad/s takes 2π seconds and returns to the start.
        let p = integrate(
            Pose2::new(1.0, 2.0, 0.3),
            Command { v: 0.5, omega: 1.0 },
            std::f64::consts::TAU,
        );
        assert!((p.x - 1.0).abs() < 1e-9 && (p.y - 2.0).abs() < 1e-9);
        assert!(wrap_angle(p.theta - 0.3).abs() < 1e-9);
    }

    #[test]
    fn commands_only_are_integrated_from_the_initial_pose() {
        let mut params = OdometryParams::default();
        params.initial_poses.insert(
            "r1".into(),
            Pose2::new(1.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        let mut odo = Odometry::new(params);
        let mut a = Observation::new("r1", 0);
        a.command = Some(Command { v: 1.0, omega: 0.0 });
        let mut b = Observation::new("r1", 500_000_000);
        b.command = Some(Command { v: 0.0, omega: 0.0 });
        let pa = odo.pose_of(RobotId(0), &a);
        let pb = odo.pose_of(RobotId(0), &b);
        assert_eq!((pa.x, pa.y), (1.0, 0.0));
        assert!((pb.x - 1.0).abs() < 1e-12 && (pb.y - 0.5).abs() < 1e-12);
    }

    #[test]
    fn logged_poses_win_and_speeds_come_from_differences() {
        let mut odo = Odometry::new(OdometryParams::default());
        let mut a = Observation::new("r1", 0);
        a.pose = Some(Pose2::new(0.0, 0.0, 0.0));
        let mut b = Observation::new("r1", 1_000_000_000);
        b.pose = Some(Pose2::new(0.3, 0.0, 0.1));
        odo.pose_of(RobotId(0), &a);
        let pb = odo.pose_of(RobotId(0), &b);
        assert!((pb.v - 0.3).abs() < 1e-12 && (pb.omega - 0.1).abs() < 1e-12);
        assert_eq!(pb.x, 0.3);
    }
}
