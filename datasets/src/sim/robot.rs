//! A Pioneer-like differential-drive robot: unicycle kinematics, rate-limited motor
//! commands, and odometry that drifts.
//!
//! The true wheel motion is the command in force plus a little actuation noise. The
//! logged odometry integrates that true motion through a per-robot systematic bias
//! (scale errors on v and ω, and a heading drift per metre driven) and small random
//! noise, starting from the robot's known start pose, so odometry and truth agree at
//! t = 0 and drift apart afterwards.

use super::world::wrap_angle;
use crate::rng::Rng;
use jointplan_schemas::{Command, Pose2};

/// Top translational speed, m/s.
pub(crate) const V_MAX: f64 = 0.5;
/// Top rotational speed, rad/s.
pub(crate) const OMEGA_MAX: f64 = 1.0;
/// Translational acceleration limit, m/s².
const ACCEL_MAX: f64 = 0.6;
/// Rotational acceleration limit, rad/s².
const ALPHA_MAX: f64 = 2.5;
/// Radius of the robot's footprint, m.
pub(crate) const ROBOT_RADIUS_M: f64 = 0.25;
/// Distance from the robot's centre to its front bumper, m.
pub(crate) const FRONT_M: f64 = 0.25;

/// The pose after driving at `(v, omega)` for `dt` seconds from `p`, exactly.
pub(crate) fn unicycle(p: Pose2, v: f64, omega: f64, dt: f64) -> Pose2 {
    let th1 = p.theta + omega * dt;
    let (x, y) = if omega.abs() < 1e-9 {
        let (s, c) = p.theta.sin_cos();
        (p.x + v * dt * c, p.y + v * dt * s)
    } else {
        let r = v / omega;
        (
            p.x + r * (th1.sin() - p.theta.sin()),
            p.y - r * (th1.cos() - p.theta.cos()),
        )
    };
    let theta = if th1.abs() > std::f64::consts::PI {
        wrap_angle(th1)
    } else {
        th1
    };
    Pose2::new(x, y, theta)
}

/// A robot's odometry error model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct OdoParams {
    /// Relative scale error of translational speed.
    pub v_scale: f64,
    /// Relative scale error of rotational speed.
    pub omega_scale: f64,
    /// Heading drift per metre driven, rad/m.
    pub drift_per_m: f64,
    /// Standard deviation of the noise on v while moving, m/s.
    pub v_sd: f64,
    /// Standard deviation of the noise on ω while moving, rad/s.
    pub omega_sd: f64,
}

impl OdoParams {
    /// A random error model.
    pub(crate) fn random(rng: &mut Rng) -> Self {
        Self {
            v_scale: rng.uniform(-0.01, 0.01),
            omega_scale: rng.uniform(-0.01, 0.01),
            drift_per_m: rng.uniform(-0.0006, 0.0006),
            v_sd: 0.003,
            omega_sd: 0.004,
        }
    }

    /// An error model with scale errors of size `drift` (signs drawn) and heading
    /// drift of `0.1 · drift` rad per metre.
    pub(crate) fn drifting(drift: f64, rng: &mut Rng) -> Self {
        Self {
            v_scale: rng.sign() * drift,
            omega_scale: rng.sign() * drift,
            drift_per_m: rng.sign() * 0.1 * drift,
            v_sd: 0.003,
            omega_sd: 0.004,
        }
    }
}

/// The physical robot: true pose, odometry estimate, command in force.
#[derive(Clone, Debug)]
pub(crate) struct Body {
    /// True pose, world frame.
    pub pose: Pose2,
    /// Odometry pose, world frame (equals `pose` at the start).
    pub odom: Pose2,
    /// Motor command in force.
    pub cmd: Command,
    odo: OdoParams,
    rng: Rng,
}

impl Body {
    /// A robot standing still at `start`.
    pub(crate) fn new(start: Pose2, odo: OdoParams, rng: Rng) -> Self {
        Self {
            pose: start,
            odom: start,
            cmd: Command::default(),
            odo,
            rng,
        }
    }

    /// Position of the true pose.
    pub(crate) fn xy(&self) -> (f64, f64) {
        (self.pose.x, self.pose.y)
    }

    /// The true position of the front bumper's centre.
    pub(crate) fn front(&self) -> (f64, f64) {
        self.pose.transform_point(FRONT_M, 0.0)
    }

    /// Sets the command towards `want`, within speed limits and acceleration limits
    /// for a command period of `dt_cmd` seconds.
    pub(crate) fn set_command(&mut self, want: Command, dt_cmd: f64) {
        let v = want.v.clamp(-V_MAX, V_MAX);
        let w = want.omega.clamp(-OMEGA_MAX, OMEGA_MAX);
        let dv = ACCEL_MAX * dt_cmd;
        let dw = ALPHA_MAX * dt_cmd;
        let v = v.clamp(self.cmd.v - dv, self.cmd.v + dv);
        let w = w.clamp(self.cmd.omega - dw, self.cmd.omega + dw);
        self.cmd = Command {
            v: if v.is_finite() { v } else { 0.0 },
            omega: if w.is_finite() { w } else { 0.0 },
        };
    }

    /// Moves the robot for `dt` seconds under the command in force.
    pub(crate) fn integrate(&mut self, dt: f64) {
        let Command { v, omega } = self.cmd;
        let activity = ((v.abs() + omega.abs()) / 0.05).min(1.0);
        let v_true = v * (1.0 + self.rng.gaussian(0.0, 0.01));
        let w_true = omega + self.rng.gaussian(0.0, 0.003) * activity;
        self.pose = unicycle(self.pose, v_true, w_true, dt);
        let v_odo =
            v_true * (1.0 + self.odo.v_scale) + self.rng.gaussian(0.0, self.odo.v_sd) * activity;
        let w_odo = w_true * (1.0 + self.odo.omega_scale)
            + self.odo.drift_per_m * v_true.abs()
            + self.rng.gaussian(0.0, self.odo.omega_sd) * activity;
        self.odom = unicycle(self.odom, v_odo, w_odo, dt);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;

    #[test]
    fn unicycle_straight_and_arc() {
        let p = unicycle(Pose2::new(0.0, 0.0, 0.0), 1.0, 0.0, 2.0);
        assert!((p.x - 2.0).abs() < 1e-12 && p.y.abs() < 1e-12);
        // A quarter circle of radius 1.
        let q = unicycle(
            Pose2::new(0.0, 0.0, 0.0),
            1.0,
            1.0,
            std::f64::consts::FRAC_PI_2,
        );
        assert!((q.x - 1.0).abs() < 1e-9 && (q.y - 1.0).abs() < 1e-9);
    }

    #[test]
    fn command_is_rate_limited() {
        let mut b = Body::new(
            Pose2::default(),
            OdoParams::random(&mut Rng::seed_from_u64(1)),
            Rng::seed_from_u64(2),
        );
        b.set_command(
            Command {
                v: 5.0,
                omega: -5.0,
            },
            0.1,
        );
        assert!((b.cmd.v - 0.06).abs() < 1e-12);
        assert!((b.cmd.omega + 0.25).abs() < 1e-12);
        for _ in 0..100 {
            b.set_command(
                Command {
                    v: 5.0,
                    omega: -5.0,
                },
                0.1,
            );
        }
        assert_eq!(b.cmd.v, V_MAX);
        assert_eq!(b.cmd.omega, -OMEGA_MAX);
    }

    #[test]
    fn odometry_drifts_from_truth() {
        let mut b = Body::new(
            Pose2::default(),
            OdoParams::random(&mut Rng::seed_from_u64(3)),
            Rng::seed_from_u64(4),
        );
        assert_eq!(b.pose, b.odom);
        b.cmd = Command { v: 0.4, omega: 0.2 };
        for _ in 0..2000 {
            b.integrate(0.05);
        }
        let err = b.pose.distance(&b.odom);
        assert!(err > 1e-3 && err < 3.0, "drift {err}");
    }

    #[test]
    fn still_robot_stays_still() {
        let mut b = Body::new(
            Pose2::new(1.0, 2.0, 0.3),
            OdoParams::random(&mut Rng::seed_from_u64(5)),
            Rng::seed_from_u64(6),
        );
        for _ in 0..100 {
            b.integrate(0.05);
        }
        assert_eq!(b.pose, Pose2::new(1.0, 2.0, 0.3));
    }
}
